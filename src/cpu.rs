//! Process settings for the CPU (candle) path, measured to matter on these machines.
//!
//! - **Thread count.** candle asks `num_cpus::get_physical()` for its thread count on every
//!   matmul unless `RAYON_NUM_THREADS` is set, and that call reads `/proc/cpuinfo` each
//!   time (about 1700 reads per detector training step). [`tune_process`] sets the variable
//!   once, to the count candle would have chosen, so the behaviour is the same without the
//!   reads.
//! - **Allocator.** glibc serves blocks above its mmap threshold (128 KiB at first) with
//!   fresh mappings and returns them at free, so every large temporary tensor costs page
//!   faults and zeroing. Raising the threshold and the trim threshold keeps them in the
//!   heap for reuse.
//!
//! Measured on this 2-core machine, quiet: 30 steps of `robokeygen train-detector`
//! (batch 16, the shipped detector's settings) took 27 s before and 23 s after, with the
//! same loss to the last digit (system time 9.0 -> 2.3 s); online lifting with K = 3 and
//! 2 steps (`robokeygen lift --mode online --k 3 --online-steps 2 --timings`) went from
//! 5.1 to 3.4 ms of sampler per frame.

use std::sync::OnceLock;

/// Threads for the CPU kernels: `RAYON_NUM_THREADS` when set (as candle reads it), else
/// the machine's available parallelism; read once.
pub fn threads() -> usize {
    static N: OnceLock<usize> = OnceLock::new();
    *N.get_or_init(|| {
        std::env::var("RAYON_NUM_THREADS")
            .ok()
            .and_then(|s| s.parse::<usize>().ok())
            .filter(|n| *n > 0)
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
    })
}

/// Applies the settings above. Call it first thing in `main`, before any other thread
/// exists (it sets an environment variable); the `robokeygen` binary does. A user's
/// `RAYON_NUM_THREADS` is left as it is.
pub fn tune_process() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // the count candle would have picked itself (one read of /proc/cpuinfo)
        let n = candle_core::utils::get_num_threads();
        std::env::set_var("RAYON_NUM_THREADS", n.to_string());
    }
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // 32 MiB is glibc's largest mmap threshold on 64-bit; the trim threshold keeps
        // freed memory in the heap instead of handing it back after each op.
        // SAFETY: mallopt only changes allocator parameters; it is called before other
        // threads start allocating.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
            libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
        }
    }
}
