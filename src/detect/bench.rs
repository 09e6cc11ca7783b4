//! Detector speed: network crops per second at several batch sizes, and whole frames per
//! second (crop sampling, network, decoding) online (one pass) and on a first frame (two
//! passes). Figures only; nothing here asserts a speed.

use super::Detector;
use anyhow::Result;
use glam::DVec2;
use rand::{Rng, SeedableRng};
use std::time::Instant;

#[derive(Debug, Clone, PartialEq)]
pub struct DetectBenchRow {
    pub what: String,
    /// Crops per network call (1 for the frame rows).
    pub batch: usize,
    /// Crops or frames per second.
    pub per_s: f64,
    /// Achieved GFLOP/s of the network against its FLOP count.
    pub gflops: f64,
}

fn time_it(reps: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    f()?; // warm-up: pipelines, buffers
    let t = Instant::now();
    for _ in 0..reps.max(1) {
        f()?;
    }
    Ok(t.elapsed().as_secs_f64() / reps.max(1) as f64)
}

/// Runs the rows on a 640 x 480 noise image (speed does not depend on the content).
pub fn bench_detect(det: &Detector, batches: &[usize], reps: usize) -> Result<Vec<DetectBenchRow>> {
    let s = det.arch().input;
    let flops = det.flops() as f64;
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    let mut rows = Vec::new();
    for &b in batches {
        let x: Vec<f32> = (0..b * 4 * s * s).map(|_| rng.random_range(-0.5..0.5)).collect();
        let dt = time_it(reps, || det.peaks(&x, b).map(|_| ()))?;
        rows.push(DetectBenchRow { what: "network".into(), batch: b, per_s: b as f64 / dt, gflops: flops * b as f64 / dt / 1e9 });
    }
    let img = image::RgbImage::from_fn(640, 480, |_, _| image::Rgb([rng.random(), rng.random(), rng.random()]));
    let prior: Vec<DVec2> = (0..det.arch().keypoints).map(|i| DVec2::new(250.0 + 10.0 * i as f64, 150.0 + 8.0 * i as f64)).collect();
    let dt = time_it(reps, || det.detect(&img, Some(&prior)).map(|_| ()))?;
    rows.push(DetectBenchRow { what: "frame, online (1 pass)".into(), batch: 1, per_s: 1.0 / dt, gflops: flops / dt / 1e9 });
    let dt = time_it(reps, || det.detect(&img, None).map(|_| ()))?;
    rows.push(DetectBenchRow { what: "frame, first (2 passes)".into(), batch: 1, per_s: 1.0 / dt, gflops: 2.0 * flops / dt / 1e9 });
    Ok(rows)
}

pub fn bench_table(rows: &[DetectBenchRow]) -> String {
    let mut s = String::from("| what | batch | per second | GFLOP/s |\n|---|---|---|---|\n");
    for r in rows {
        s += &format!("| {} | {} | {:.1} | {:.2} |\n", r.what, r.batch, r.per_s, r.gflops);
    }
    s
}
