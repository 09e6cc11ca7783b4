//! Process settings for the CPU (candle) path, measured to matter on these machines.
//!
//! - **Thread count.** candle asks `num_cpus::get_physical()` for its thread count on every
//!   matmul unless `RAYON_NUM_THREADS` is set, and that call reads `/proc/cpuinfo` each
//!   time (about 1700 reads per detector training step). [`tune_process`] sets the variable
//!   once, to the count candle would have chosen, so the behaviour is the same without the
//!   reads.
//! - **candle's element-wise pool.** candle runs its element-wise and broadcast ops on a
//!   pool of its own (sized by `CANDLE_NUM_THREADS`, else the thread count above) whose
//!   workers and caller spin at a barrier after every op. Any other busy process (a build,
//!   a second run) turns those spins into most of the time: a detector training step spent
//!   38 % of its samples in the barrier's wait. [`tune_process`] sets
//!   `CANDLE_NUM_THREADS=1`, so those ops run on the calling thread; matrix products keep
//!   every thread (gemm's rayon pool). Measured side by side on this 2-core machine while
//!   another build ran (load 4-6): a detector training step (batch 16) 2263 -> 840 ms,
//!   the detector network at batch 1 38 -> 100 crops/s, single-frame lifting of 16 frames
//!   5.2 -> 54 frames/s (`robokeygen bench train --net detector`, `bench detect --backend
//!   cpu`, `bench lift --backend cpu`), and nothing slower. On a quiet machine (load 0.3)
//!   the two settings are within run-to-run noise, alternated twice each: an online
//!   detector frame 61-68 against 52-53 frames/s, single-frame lifting (K 10, batch 1)
//!   24-30 against 23-30 frames/s.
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
/// exists (it sets environment variables); the `robokeygen` binary does. A user's
/// `RAYON_NUM_THREADS` and `CANDLE_NUM_THREADS` are left as they are.
pub fn tune_process() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // the count candle would have picked itself (one read of /proc/cpuinfo)
        let n = candle_core::utils::get_num_threads();
        std::env::set_var("RAYON_NUM_THREADS", n.to_string());
    }
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        std::env::set_var("CANDLE_NUM_THREADS", "1");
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

/// CPU seconds this process has used (all threads), for learning curves against CPU
/// time; None where the platform does not say.
pub fn process_cpu_seconds() -> Option<f64> {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
        // SAFETY: clock_gettime writes one timespec, which lives on this stack frame.
        let ok = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) } == 0;
        ok.then(|| ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9)
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        None
    }
}

/// CPU seconds of this process's finished children (all their threads, those waited for),
/// for a command that runs others (`train-robot`); None where the platform does not say.
pub fn children_cpu_seconds() -> Option<f64> {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: getrusage writes one rusage, which lives on this stack frame.
        let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
        let ok = unsafe { libc::getrusage(libc::RUSAGE_CHILDREN, &mut ru) } == 0;
        let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
        ok.then(|| secs(ru.ru_utime) + secs(ru.ru_stime))
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        None
    }
}
