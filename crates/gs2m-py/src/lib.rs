//! gs2m._core
