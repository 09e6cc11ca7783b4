//! `bench lift`: frames per second per stage, both modes, at several batch sizes.
//! A figure, not a test: nothing here asserts a speed.

use super::RobotArgs;
use anyhow::{bail, Result};
use rand::SeedableRng;
use robokeygen::data::synth::{sample_view, CameraRig};
use robokeygen::lift::{builtin_weights_dir, FrameInput, LiftModels, LiftOptions, Lifter, Mode, StageTimes, TrackState};
use robokeygen::nn::angles::AngleNetConfig;
use robokeygen::nn::score::ScoreNetConfig;
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Subcommand, Debug)]
pub enum Bench {
    /// The lifting stages (sampler, angles, fit, refine).
    Lift(BenchLiftArgs),
}

#[derive(clap::Args, Debug)]
pub struct BenchLiftArgs {
    /// cpu (candle reference). The GPU backend arrives with the WGSL kernels.
    #[arg(long, default_value = "cpu")]
    pub backend: String,
    /// `shipped` (weights/panda) or `paper` (hidden 1024, embedding 512, 2 blocks, 50 DDIM steps, random weights).
    #[arg(long, default_value = "shipped")]
    pub arch: String,
    #[arg(long, default_value_t = 10)]
    pub k: usize,
    /// DDIM steps single-frame (default: 20 shipped, 50 paper).
    #[arg(long)]
    pub steps: Option<usize>,
    #[arg(long, value_delimiter = ',', default_value = "1,64")]
    pub batches: Vec<usize>,
    /// Timed repetitions per setting (after one warm-up).
    #[arg(long, default_value_t = 3)]
    pub reps: usize,
    #[arg(long)]
    pub weights: Option<PathBuf>,
    #[command(flatten)]
    pub robot: RobotArgs,
}

pub fn run(b: Bench) -> Result<()> {
    match b {
        Bench::Lift(a) => bench_lift(a),
    }
}

fn bench_lift(a: BenchLiftArgs) -> Result<()> {
    if a.backend != "cpu" {
        bail!("--backend {}: only cpu exists so far (the WGSL backend is the next issue)", a.backend);
    }
    let robot = a.robot.load()?;
    let (models, steps) = match a.arch.as_str() {
        "shipped" => (LiftModels::load(&a.weights.clone().unwrap_or_else(builtin_weights_dir), &robot)?, a.steps.unwrap_or(20)),
        "paper" => {
            let arch = ScoreNetConfig::paper(robot.keypoints.len());
            let angles = AngleNetConfig { points: robot.keypoints.len(), dof: robot.dof(), hidden: vec![1024, 512, 128] };
            (LiftModels::random(&robot, arch, angles)?, a.steps.unwrap_or(50))
        }
        other => bail!("--arch {other:?}: expected shipped or paper"),
    };
    let macs = models.lift_cfg.arch.macs();
    outln!(
        "bench lift: backend cpu ({} threads), arch {} (hidden {}, time {}, blocks {}; {:.2} MFLOP per evaluation), K = {}, {} steps single / {} online",
        std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
        a.arch, models.lift_cfg.arch.hidden, models.lift_cfg.arch.time_dim, models.lift_cfg.arch.blocks, 2.0 * macs as f64 / 1e6, a.k, steps, LiftOptions::default().online_steps
    );
    outln!("| mode | frames/batch | FPS | NFE/frame | sampler ms | angles ms | fit ms | refine ms | total ms/frame | sampler GFLOP/s |");
    outln!("|---|---|---|---|---|---|---|---|---|---|");
    let rig = CameraRig::from_camera_arg("xbox62")?;
    for mode in [Mode::Single, Mode::Online] {
        for &bsz in &a.batches {
            let mut rng = rand::rngs::StdRng::seed_from_u64(99);
            let views = (0..bsz).map(|_| sample_view(&robot, &rig, &mut rng)).collect::<Result<Vec<_>>>()?;
            let frames: Vec<FrameInput> = views.iter().enumerate().map(|(i, v)| FrameInput { intrinsics: v.intrinsics, uv: v.uv.iter().map(|p| Some(*p)).collect(), id: i as u64 }).collect();
            let opts = LiftOptions { mode, k: a.k, steps, ..Default::default() };
            let lifter = Lifter::new(&robot, &models, opts)?;
            // Online frames start from a previous estimate: take it from a single-frame pass.
            let none: Vec<Option<TrackState>> = vec![None; bsz];
            let warm = lifter.lift(&frames, &none);
            let prev: Vec<Option<TrackState>> = match mode {
                Mode::Single => none,
                Mode::Online => warm.iter().map(|r| r.as_ref().ok().map(|l| l.state())).collect(),
            };
            let (mut wall, mut st, mut nfe, mut n) = (0.0, StageTimes::default(), 0usize, 0usize);
            for _ in 0..a.reps {
                let t = Instant::now();
                let out = lifter.lift(&frames, &prev);
                wall += t.elapsed().as_secs_f64();
                for l in out.into_iter().flatten() {
                    st.sampler += l.ms.sampler;
                    st.angles += l.ms.angles;
                    st.fit += l.ms.fit;
                    st.refine += l.ms.refine;
                    nfe += l.nfe;
                    n += 1;
                }
            }
            let n = n.max(1) as f64;
            let fps = (bsz * a.reps) as f64 / wall;
            let gflops = (nfe as f64 / n) * 2.0 * macs as f64 / (st.sampler / n * 1e-3) / 1e9;
            outln!(
                "| {:?} | {bsz} | {fps:.1} | {:.0} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {gflops:.1} |",
                mode, nfe as f64 / n, st.sampler / n, st.angles / n, st.fit / n, st.refine / n, 1e3 / fps
            );
        }
    }
    Ok(())
}
