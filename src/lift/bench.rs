//! Timing the lifting stages: frames per second, network evaluations per frame and the
//! sampler's achieved GFLOP/s, single-frame and online, at given batch sizes. A figure for
//! `robokeygen bench lift` and docs/results.md, never a test assertion.

use super::{FrameInput, LiftModels, LiftOptions, Lifter, Mode, StageTimes, TrackState};
use crate::data::synth::{sample_view, CameraRig};
use crate::robot::RobotModel;
use anyhow::Result;
use rand::SeedableRng;
use std::time::Instant;

#[derive(Debug, Clone)]
pub struct BenchRow {
    pub mode: Mode,
    pub k: usize,
    pub batch: usize,
    pub fps: f64,
    pub nfe_per_frame: f64,
    /// Mean milliseconds per frame per stage.
    pub ms: StageTimes,
    pub sampler_gflops: f64,
    /// Frames that got an answer (untrained weights may leave some without one; their
    /// time counts in FPS, not in the per-stage figures).
    pub answered: usize,
    pub frames: usize,
}

/// Runs each (mode, batch) setting `reps` times after one warm-up, on exact 2D keypoints
/// of views sampled at the xbox62 camera.
pub fn bench_lift(robot: &RobotModel, models: &LiftModels, base: &LiftOptions, batches: &[usize], reps: usize) -> Result<Vec<BenchRow>> {
    let macs = models.lift_cfg.arch.macs();
    let rig = CameraRig::from_camera_arg("xbox62")?;
    let mut rows = Vec::new();
    for mode in [Mode::Single, Mode::Online] {
        for &bsz in batches {
            let mut rng = rand::rngs::StdRng::seed_from_u64(99);
            let views = (0..bsz).map(|_| sample_view(robot, &rig, &mut rng)).collect::<Result<Vec<_>>>()?;
            let frames: Vec<FrameInput> =
                views.iter().enumerate().map(|(i, v)| FrameInput { alt: Vec::new(), confidence: Vec::new(), intrinsics: v.intrinsics, uv: v.uv.iter().map(|p| Some(*p)).collect(), id: i as u64, joints: None }).collect();
            // The online lifting path itself: no re-lifting from noise (which untrained
            // benchmark weights, such as `--arch paper`'s, would trigger on every frame), and
            // no tracking, which would keep every repeated frame's own answer without lifting.
            let lifter = Lifter::new(robot, models, LiftOptions { mode, relock_px: 0.0, track_px: 0.0, ..base.clone() })?;
            // Online frames start from a previous estimate: take it from a first pass.
            let none: Vec<Option<TrackState>> = vec![None; bsz];
            let warm = lifter.lift(&frames, &none);
            let prev: Vec<Option<TrackState>> = match mode {
                Mode::Single => none,
                Mode::Online => warm.iter().map(|r| r.as_ref().ok().map(|l| l.state())).collect(),
            };
            let (mut wall, mut st, mut nfe, mut n) = (0.0, StageTimes::default(), 0usize, 0usize);
            for _ in 0..reps.max(1) {
                let t = Instant::now();
                let out = lifter.lift(&frames, &prev);
                wall += t.elapsed().as_secs_f64();
                for l in out.into_iter().flatten() {
                    st += l.ms;
                    nfe += l.nfe;
                    n += 1;
                }
            }
            let nf = n.max(1) as f64;
            let ms = StageTimes { sampler: st.sampler / nf, angles: st.angles / nf, fit: st.fit / nf, refine: st.refine / nf };
            let nfe_per_frame = nfe as f64 / nf;
            rows.push(BenchRow {
                mode,
                k: base.k,
                batch: bsz,
                fps: (bsz * reps.max(1)) as f64 / wall,
                nfe_per_frame,
                ms,
                sampler_gflops: nfe_per_frame * 2.0 * macs as f64 / (ms.sampler * 1e-3) / 1e9,
                answered: n,
                frames: bsz * reps.max(1),
            });
        }
    }
    Ok(rows)
}

/// The rows as a Markdown table.
pub fn bench_table(rows: &[BenchRow]) -> String {
    let mut s = String::from("| mode | K | frames/batch | FPS | NFE/frame | sampler ms | angles ms | fit ms | refine ms | total ms/frame | sampler GFLOP/s |\n|---|---|---|---|---|---|---|---|---|---|---|\n");
    for r in rows {
        if r.answered == 0 {
            s += &format!("| {:?} | {} | {} | {:.1} | no frame answered: no per-stage figures | | | | | {:.3} | |\n", r.mode, r.k, r.batch, r.fps, 1e3 / r.fps);
            continue;
        }
        s += &format!(
            "| {:?} | {} | {} | {:.1} | {:.0} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.1} |\n",
            r.mode, r.k, r.batch, r.fps, r.nfe_per_frame, r.ms.sampler, r.ms.angles, r.ms.fit, r.ms.refine, 1e3 / r.fps, r.sampler_gflops
        );
    }
    s
}
