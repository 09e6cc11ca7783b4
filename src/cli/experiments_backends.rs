//! `experiments backends`: the same test sets lifted on the CPU (candle) and the GPU (WGSL)
//! backends, same weights and seeds; AUC and per-frame differences, and time per frame.
//! On lavapipe this is slow (the CPU runs the shaders): use `--frames` to take the first
//! frames of each set; on a real GPU run the full sets.

use super::experiments_lift::ensure_test_set;
use super::{command_line, RobotArgs};
use anyhow::{Context, Result};
use robokeygen::data::dream::LengthUnit;
use robokeygen::eval::evaluate;
use robokeygen::lift::run::{lift_dataset, DatasetRun};
use robokeygen::lift::{builtin_weights_dir, point_mask, Backend, LiftModels, LiftOptions, Lifter, Mode};
use std::fmt::Write as _;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct BackendsArgs {
    #[arg(long, default_value = "docs/results-gpu.md")]
    pub out: PathBuf,
    /// Frames per camera and condition (the lifting test sets have 400).
    #[arg(long, default_value_t = 400)]
    pub frames: usize,
    #[arg(long, default_value_t = 20)]
    pub seq_len: usize,
    #[arg(long, value_delimiter = ',', default_value = "xbox62,rs70,azure93")]
    pub cameras: Vec<String>,
    #[arg(long, default_value_t = 30)]
    pub k: usize,
    #[arg(long, default_value_t = 20)]
    pub steps: usize,
    #[arg(long, default_value_t = 1.5)]
    pub noise_px: f64,
    #[arg(long, default_value = "runs/experiments-backends")]
    pub work_dir: PathBuf,
    #[arg(long)]
    pub weights: Option<PathBuf>,
    #[command(flatten)]
    pub robot: RobotArgs,
}

pub fn run(a: BackendsArgs) -> Result<()> {
    let robot = a.robot.load()?;
    let weights = a.weights.clone().unwrap_or_else(builtin_weights_dir);
    let cpu = LiftModels::load_on(&weights, &robot, Backend::Cpu)?;
    let gpu = LiftModels::load_on(&weights, &robot, Backend::Gpu)?;
    let device = gpu.gpu.as_ref().map(|g| g.net.context().describe()).unwrap_or_default();
    let mask = point_mask(&robot, "all")?;
    let mut md = String::new();
    writeln!(md, "# CPU and GPU backends: same weights, same seeds\n")?;
    writeln!(md, "Measured by `{}` (release build); do not edit by hand. GPU: {device}. CPU: {} threads. \
        Test sets as in docs/results.md (`synth-keypoints`, same seeds), first {} frames of each; K = {}, {} DDIM steps; all keypoints, refinement on.\n",
        command_line(), std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1), a.frames, a.k, a.steps)?;
    writeln!(md, "| camera | 2D | mode | AUC cpu | AUC gpu | difference | largest per-frame ADD difference (mm) | ms/frame cpu | ms/frame gpu | within 0.5 |\n|---|---|---|---|---|---|---|---|---|---|")?;
    let mut all_ok = true;
    for cam in &a.cameras {
        for noisy in [false, true] {
            let noise_px = if noisy { a.noise_px } else { 0.0 };
            let dir = a.work_dir.join(format!("{cam}-{}-{}", if noisy { format!("noise{noise_px}") } else { "exact".into() }, a.frames));
            ensure_test_set(&robot, &dir, cam, noisy, noise_px, a.frames, a.seq_len)?;
            for mode in [Mode::Single, Mode::Online] {
                let mut res = Vec::new();
                for (name, models) in [("cpu", &cpu), ("gpu", &gpu)] {
                    let lifter = Lifter::new(&robot, models, LiftOptions { mode, k: a.k, steps: a.steps, max_residual_px: 0.0, ..LiftOptions::per_frame() })?;
                    let out = a.work_dir.join(format!("{}-{:?}-{name}.jsonl", dir.file_name().context("dir name")?.to_string_lossy(), mode));
                    let run = DatasetRun { dataset: &dir, out: &out, units: LengthUnit::M, mask: &mask, batch: 64, known_joints: false, output: Default::default() };
                    let stats = lift_dataset(&lifter, &run, || {})?;
                    let (s, adds) = evaluate(&dir, &out, LengthUnit::M, &robot.keypoints.metric_names)?;
                    let ms = stats.mean_ms.iter().find(|(n, _)| n == "total").map(|x| x.1).unwrap_or(f64::NAN);
                    eprintln!("{cam} noisy={noisy} {mode:?} {name}: AUC {:.2}, {ms:.1} ms/frame", s.auc);
                    res.push((s, adds, ms));
                }
                let (c, g) = (&res[0], &res[1]);
                let d_add = c.1.iter().zip(&g.1).map(|(x, y)| if x.1.is_finite() && y.1.is_finite() { (x.1 - y.1).abs() } else if x.1 == y.1 { 0.0 } else { f64::INFINITY }).fold(0.0, f64::max);
                let diff = g.0.auc - c.0.auc;
                let ok = diff.abs() <= 0.5;
                all_ok &= ok;
                writeln!(md, "| {cam} | {} | {mode:?} | {:.2} | {:.2} | {diff:+.2} | {:.3} | {:.1} | {:.1} | {} |", if noisy { format!("noise {noise_px} px") } else { "exact".into() }, c.0.auc, g.0.auc, d_add * 1e3, c.2, g.2, if ok { "yes" } else { "**no**" })?;
            }
        }
    }
    writeln!(md, "\nAll rows within 0.5 AUC: {}.", if all_ok { "yes" } else { "**no**" })?;
    robokeygen::util::write_atomic(&a.out, md.as_bytes())?;
    eprintln!("wrote {}", a.out.display());
    Ok(())
}
