//! Allocator tuning for the paths that churn through frame-sized buffers
//! (the exchanges between ranks). glibc serves every allocation above its
//! mmap threshold with a fresh mapping and unmaps it on free, so each
//! image piece's pages fault in again (kernel page clearing was a fifth of
//! an exchange's time, memcpy into fresh pages most of the rest). Raising
//! the thresholds keeps freed buffers in the heap for the next frame:
//! measured on 4 ranks, 512² RGBA f32, about 3× faster exchanges. Not
//! applied to `prep` and `render` alone, whose peak memory is budgeted.

/// Keeps buffers up to 32 MiB (glibc's ceiling) in the heap and the heap
/// untrimmed up to 1 GiB. No effect off glibc.
pub fn keep_large_buffers() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        extern "C" {
            fn mallopt(param: i32, value: i32) -> i32;
        }
        const M_TRIM_THRESHOLD: i32 = -1;
        const M_MMAP_THRESHOLD: i32 = -3;
        // SAFETY: mallopt only sets allocator parameters; it is called
        // before this process allocates frame buffers, and a value it
        // refuses leaves the default.
        unsafe {
            mallopt(M_MMAP_THRESHOLD, 32 << 20);
            mallopt(M_TRIM_THRESHOLD, 1 << 30);
        }
    }
}
