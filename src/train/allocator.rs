//! What a training process tells mimalloc, the binaries' allocator
//! (`src/main.rs`, behind the `mimalloc` feature): keep freed pages.
//!
//! A training step allocates and frees the same few hundred MB of tensors
//! (a [32 · 256, 256] activation is 8 MB; the Chamfer table [32, 256, 512]
//! is 16 MB) over and over. By default mimalloc purges memory that has been
//! free for a while (`purge_delay`, 1 s in mimalloc 3), that is, hands it
//! back to the kernel, which must then fault it in again and zero it (as
//! transparent huge pages here) the next time burn asks for it: 18,000 page
//! faults in ten seconds of the AE step bench against 600 without purging.
//! Turning purging off took the step's median from 158 to 149 ms over six
//! alternated rounds (BENCHMARKS.md, "Beside PyTorch"). The price is
//! that the process keeps its high-water mark of committed memory until it
//! exits, which a training run reaches in its first step anyway.
//!
//! Only training asks for this: the tagging paths (and the board build,
//! which keeps glibc's allocator) keep mimalloc's defaults, where purging
//! keeps a long-running daemon's RSS near what it uses.
//!
//! One of two modules allowed `unsafe` (the workspace denies it elsewhere;
//! the other is the vector kernels of `src/preprocess/knn_kernel.rs`):
//! mimalloc's options have no safe Rust API, and an environment variable
//! (`MIMALLOC_PURGE_DELAY`) would have to be set before the process starts.
#![allow(unsafe_code)]

/// `mi_option_purge_delay` in mimalloc 3's `mi_option_e` (include/mimalloc.h
/// of the libmimalloc-sys 0.1.49 sources): the crate leaves the options
/// without constants ("for stability reasons") and takes the index.
/// `tests/allocator.rs` checks that this index is the purge delay by its
/// effect, so an upstream renumbering fails a test rather than setting some
/// other option.
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Never hand freed memory back to the kernel (purge delay −1) for the
/// rest of the process. Harmless where mimalloc is not the global
/// allocator (it only configures mimalloc's own heap).
pub fn keep_freed_pages() {
    set_purge_delay_ms(-1)
}

/// Purge freed memory after `ms` milliseconds (0: at once, −1: never).
pub fn set_purge_delay_ms(ms: i64) {
    // SAFETY: mi_option_set takes an option index and a value; it has no
    // pointer arguments, and mimalloc reads options atomically.
    unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, ms as _) }
}

/// mimalloc's current purge delay in milliseconds (−1: never).
// `c_long` is `i64` here but `i32` on 32-bit boards.
#[allow(clippy::useless_conversion)]
pub fn purge_delay_ms() -> i64 {
    // SAFETY: as in `set_purge_delay_ms`; a read of one option.
    i64::from(unsafe { libmimalloc_sys::mi_option_get(MI_OPTION_PURGE_DELAY) })
}
