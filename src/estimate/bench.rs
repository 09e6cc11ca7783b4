//! The pipeline's time per frame through the Rust API (`Estimator::estimate` on decoded
//! frames), the figure the Python package's bench (`python/bench_estimate.py`) sets its own
//! against. A figure, not a test: nothing here asserts a speed.

use super::{Estimator, Frame};
use crate::data::dream::{image_path, scan_dataset};
use anyhow::{Context, Result};
use std::path::Path;
use std::time::Instant;

/// Every frame of a DREAM folder, decoded, with its position in the folder (from 1) as its
/// id, as `robokeygen estimate` numbers them.
pub fn load_frames(dataset: &Path) -> Result<Vec<(String, Frame)>> {
    let ds = scan_dataset(dataset)?;
    let mut out = Vec::with_capacity(ds.len());
    for (i, (seq, fr)) in ds.frames().enumerate() {
        let path = image_path(fr).with_context(|| format!("{}: no image beside the frame", fr.path.display()))?;
        out.push((fr.name.clone(), Frame { rgb: crate::util::read_rgb(&path)?, intrinsics: seq.intrinsics, id: i as u64 + 1 }));
    }
    Ok(out)
}

/// Mean milliseconds per `Estimator::estimate` call over the frames, one figure per round,
/// after one untimed call (first-use costs: allocator, pipelines). A frame the engine
/// refuses counts as any other: its time is spent as well.
pub fn time_frames(est: &Estimator, frames: &[Frame], rounds: usize) -> Vec<f64> {
    if let Some(f) = frames.first() {
        let _ = est.estimate(f);
    }
    let mut out = Vec::with_capacity(rounds);
    for _ in 0..rounds {
        let t = Instant::now();
        for f in frames {
            let _ = std::hint::black_box(est.estimate(f));
        }
        out.push(t.elapsed().as_secs_f64() * 1e3 / frames.len().max(1) as f64);
    }
    out
}
