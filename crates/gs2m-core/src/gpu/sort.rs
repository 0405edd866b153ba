//! Stable radix sort of u32 keys carrying u32 values.
