//! Host-side settings that the tensor code's speed depends on.
//!
//! glibc's malloc returns every freed block above its mmap threshold (128 KiB at first,
//! raised dynamically) to the kernel, and trims the heap top above 128 KiB. A training update
//! allocates and frees hundreds of activation tensors of 0.1-50 MiB, so each update paid for
//! fresh zeroed pages again: a `perf` profile of a `tiny` update spent ~25% of its time in
//! the kernel's page-fault path (`clear_page_erms`, `exc_page_fault`). Keeping freed memory
//! in the process (as PyTorch's own caching allocators do on a GPU) removes most of that:
//! no block is mapped on its own (`M_MMAP_MAX = 0`; glibc still maps a block that no heap can
//! hold, e.g. one above 64 MiB on a thread other than the main one), and the heap top is
//! trimmed only above 1 GiB of free memory. The price: the process keeps its peak heap.
//! Measured on `tiny` (`train_step`, 16 x 64, same binary, interleaved): 1.15-1.2x from the
//! thresholds, another ~1.15x from `M_MMAP_MAX = 0`.

use std::sync::Once;

/// The mmap threshold (glibc's largest allowed value; fixing it also stops glibc moving it).
pub const MMAP_THRESHOLD: usize = 32 << 20;
/// Free memory at the heap top kept before trimming.
pub const TRIM_THRESHOLD: usize = 1 << 30;
/// Extra memory asked for whenever the heap grows.
pub const TOP_PAD: usize = 64 << 20;

static TUNE: Once = Once::new();

/// Sets the process's malloc thresholds (above) once; a no-op when `HRL_MALLOC_TUNING=0`
/// or on a C library other than glibc. Called when an agent is built.
pub fn tune_allocator() {
    TUNE.call_once(|| {
        if std::env::var("HRL_MALLOC_TUNING").is_ok_and(|v| v == "0") {
            return;
        }
        #[cfg(all(target_os = "linux", target_env = "gnu"))]
        // SAFETY: mallopt only changes allocator parameters; it is called once, before
        // training, and glibc serialises it with allocation.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD as libc::c_int);
            libc::mallopt(libc::M_MMAP_MAX, 0);
            libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD as libc::c_int);
            libc::mallopt(libc::M_TOP_PAD, TOP_PAD as libc::c_int);
        }
    });
}
