//! `bench lift`: frames per second per stage, both modes, at several batch sizes.
//! A figure, not a test: nothing here asserts a speed.

use super::RobotArgs;
use anyhow::{bail, Result};
use robokeygen::lift::bench::{bench_lift, bench_table};
use robokeygen::lift::{builtin_weights_dir, Backend, LiftModels, LiftOptions};
use robokeygen::nn::angles::AngleNetConfig;
use robokeygen::nn::score::ScoreNetConfig;
use std::path::PathBuf;

#[derive(clap::Subcommand, Debug)]
pub enum Bench {
    /// The lifting stages (sampler, angles, fit, refine).
    Lift(BenchLiftArgs),
    /// The keypoint detector: network crops/s per batch size, frames/s online and first-frame.
    Detect(BenchDetectArgs),
    /// A trainer: steps/s, samples/s, GFLOP/s and the time of each phase of a step.
    Train(super::bench_train::BenchTrainArgs),
    /// The renderer: images/s at 640x480 with the full robot (MSAA, one pass, culled).
    Render(super::bench_render::BenchRenderArgs),
    /// The whole pipeline through the Rust API: ms per `Estimator::estimate` on the decoded
    /// frames of a DREAM folder (what `python/bench_estimate.py` compares the Python package with).
    Estimate(BenchEstimateArgs),
}

#[derive(clap::Args, Debug)]
pub struct BenchEstimateArgs {
    /// DREAM folder with images.
    pub dataset: PathBuf,
    /// Timed passes over the frames (after one untimed call).
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    #[arg(long, value_enum, default_value = "auto")]
    pub backend: Backend,
    /// Weights folder (detector.*, lift.*, angles.*); default: the shipped Panda's.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Print one JSON object (frames, backend, ms per frame of each round).
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub robot: RobotArgs,
}

fn run_estimate_bench(a: BenchEstimateArgs) -> Result<()> {
    let dir = a.robot.robot.clone().unwrap_or_else(robokeygen::robot::RobotModel::builtin_panda_dir);
    let est = robokeygen::estimate::Estimator::load(&a.weights.clone().unwrap_or_else(builtin_weights_dir), &dir, a.backend)?;
    let frames: Vec<_> = robokeygen::estimate::bench::load_frames(&a.dataset)?.into_iter().map(|(_, f)| f).collect();
    let ms = robokeygen::estimate::bench::time_frames(&est, &frames, a.rounds.max(1));
    if a.json {
        outln!("{}", serde_json::json!({"frames": frames.len(), "backend": est.detector.backend_name(), "ms_per_frame": ms}));
    } else {
        let each: Vec<String> = ms.iter().map(|v| format!("{v:.1}")).collect();
        outln!("bench estimate: {} frames on {}: ms per frame, round by round: {}", frames.len(), est.detector.backend_name(), each.join(", "));
    }
    Ok(())
}

#[derive(clap::Args, Debug)]
pub struct BenchDetectArgs {
    /// Where the network runs: cpu (candle), gpu (WGSL kernels), auto.
    #[arg(long, value_enum, default_value = "auto")]
    pub backend: Backend,
    #[arg(long, value_delimiter = ',', default_value = "1,16")]
    pub batches: Vec<usize>,
    #[arg(long, default_value_t = 5)]
    pub reps: usize,
    /// Weights folder with detector.*; default: the shipped Panda's.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    #[command(flatten)]
    pub robot: RobotArgs,
}

fn run_detect_bench(a: BenchDetectArgs) -> Result<()> {
    let robot = a.robot.load()?;
    let det = robokeygen::detect::Detector::load(&a.weights.clone().unwrap_or_else(builtin_weights_dir), &robot, a.backend)?;
    let arch = det.arch();
    outln!(
        "bench detect: {} ({} CPU threads), input {} px, {:.3} GFLOP per pass",
        det.backend_name(),
        std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
        arch.input,
        det.flops() as f64 / 1e9
    );
    let rows = robokeygen::detect::bench::bench_detect(&det, &a.batches, a.reps)?;
    outln!("{}", robokeygen::detect::bench::bench_table(&rows));
    Ok(())
}

#[derive(clap::Args, Debug)]
pub struct BenchLiftArgs {
    /// Where the sampler and the angle network run (fit and refinement stay on the CPU).
    #[arg(long, value_enum, default_value = "auto")]
    pub backend: Backend,
    /// `shipped` (weights/panda) or `paper` (hidden 1024, embedding 512, 2 blocks, 50 DDIM steps, random weights).
    #[arg(long, default_value = "shipped")]
    pub arch: String,
    #[arg(long, default_value_t = 10)]
    pub k: usize,
    /// DDIM steps single-frame (default: 20 shipped, 50 paper).
    #[arg(long)]
    pub steps: Option<usize>,
    #[arg(long, value_delimiter = ',', default_value = "1,16,256")]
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
        Bench::Lift(a) => run_lift_bench(a),
        Bench::Detect(a) => run_detect_bench(a),
        Bench::Train(a) => super::bench_train::run(a),
        Bench::Render(a) => super::bench_render::run(a),
        Bench::Estimate(a) => run_estimate_bench(a),
    }
}

fn run_lift_bench(a: BenchLiftArgs) -> Result<()> {
    let robot = a.robot.load()?;
    let (models, steps) = match a.arch.as_str() {
        "shipped" => (LiftModels::load_on(&a.weights.clone().unwrap_or_else(builtin_weights_dir), &robot, a.backend)?, a.steps.unwrap_or(20)),
        "paper" => {
            let arch = ScoreNetConfig::paper(robot.keypoints.len());
            let angles = AngleNetConfig { points: robot.keypoints.len(), dof: robot.dof(), hidden: vec![1024, 512, 128] };
            (LiftModels::random_on(&robot, arch, angles, a.backend)?, a.steps.unwrap_or(50))
        }
        other => bail!("--arch {other:?}: expected shipped or paper"),
    };
    let macs = models.lift_cfg.arch.macs();
    outln!(
        "bench lift: backend {} ({} CPU threads), arch {} (hidden {}, time {}, blocks {}; {:.2} MFLOP per evaluation), K = {}, {} steps single / {} online",
        if models.gpu.is_some() { "gpu" } else { "cpu" },
        std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
        a.arch, models.lift_cfg.arch.hidden, models.lift_cfg.arch.time_dim, models.lift_cfg.arch.blocks, 2.0 * macs as f64 / 1e6, a.k, steps, LiftOptions::default().online_steps
    );
    let opts = LiftOptions { k: a.k, steps, ..Default::default() };
    let rows = bench_lift(&robot, &models, &opts, &a.batches, a.reps)?;
    outln!("{}", bench_table(&rows));
    Ok(())
}
