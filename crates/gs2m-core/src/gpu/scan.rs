//! Exclusive prefix sums over u32 buffers.
