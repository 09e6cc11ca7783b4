//! `experiments targets`: the lifting issue's measured targets, on freshly sampled test
//! sequences, written as Markdown + JSON (docs/results.md, docs/results.json).

use super::{command_line, RobotArgs};
use anyhow::Result;
use robokeygen::data::synth::CameraRig;
use robokeygen::data::synth_dream::{write_keypoint_dataset, KeypointSetSpec};
use robokeygen::data::dream::LengthUnit;
use robokeygen::eval::{evaluate, Summary};
use robokeygen::eval::oracle::oracle_adds;
use robokeygen::lift::bench::{bench_lift, bench_table, BenchRow};
use robokeygen::lift::run::{lift_dataset, DatasetRun, RunStats};
use robokeygen::nn::angles::AngleNetConfig;
use robokeygen::nn::score::ScoreNetConfig;
use robokeygen::lift::{builtin_weights_dir, point_mask, LiftModels, LiftOptions, Lifter, Mode, Unrefined};
use serde_json::json;
use std::fmt::Write as _;
use std::path::PathBuf;

#[derive(clap::Subcommand, Debug)]
pub enum Experiments {
    /// Lifting targets: exact and noisy 2D, single-frame and online, with and without
    /// refinement, all keypoints and the 7 DREAM ones, beside the oracle floor.
    Targets(TargetsArgs),
    /// The paper's lifting ablations (regression baseline, NCCS, samplers, candidates,
    /// known joints) on our data, with its figures for reference: docs/results-lift.md.
    Lift(super::experiments_lift::LiftExpArgs),
    /// Which lifter stages earn their time: settings side by side with 20 random starts: docs/results-stages.md.
    Stages(super::experiments_stages::StagesExpArgs),
    /// The CPU and GPU backends on the same test sets: AUC and per-frame differences.
    Backends(super::experiments_backends::BackendsArgs),
    /// The keypoint detector on rendered test sets, single-frame and online: docs/results-detect.md.
    Detect(super::experiments_detect::DetectExpArgs),
    /// Images to pose and joints on rendered test sets, single-frame and online, CPU and GPU: docs/results-estimate.md.
    Estimate(super::experiments_estimate::EstimateExpArgs),
    /// The detector and the whole pipeline on real photographs with ground truth: docs/results-real.md.
    Real(super::experiments_real::RealExpArgs),
    /// Weights before and after `adapt`, on the video's held-out last frames: docs/results-adapt.md.
    Adapt(super::experiments_adapt::AdaptExpArgs),
    /// Both trainers timed before and after, beside PyTorch on the same networks: docs/training.md.
    Training(super::experiments_training::TrainingExpArgs),
    /// The renderer at triangle budgets: images/s, and mask and label changes against the full meshes: docs/render.md.
    Render(super::experiments_render::RenderExpArgs),
}

#[derive(clap::Args, Debug)]
pub struct TargetsArgs {
    #[arg(long, default_value = "docs/results.md")]
    pub out: PathBuf,
    /// Test frames per camera and condition.
    #[arg(long, default_value_t = 400)]
    pub frames: usize,
    #[arg(long, default_value_t = 20)]
    pub seq_len: usize,
    #[arg(long, default_value_t = 30)]
    pub k: usize,
    /// Candidates for the rows that see only the 7 DREAM keypoints (fewer keypoints leave
    /// more ambiguity; more candidates find the right answer more often).
    #[arg(long, default_value_t = 30)]
    pub k_metric: usize,
    /// The regression baseline (regress.*), for its rows without refinement.
    #[arg(long, default_value = "weights/panda-regress")]
    pub regressor: PathBuf,
    /// Candidates for the rows without refinement (the and the paper's K = 10).
    #[arg(long, default_value_t = 10)]
    pub k_norefine: usize,
    #[arg(long, default_value_t = 20)]
    pub steps: usize,
    /// 2D noise of the noisy sets, pixels per 640 px of width.
    #[arg(long, default_value_t = 1.5)]
    pub noise_px: f64,
    /// Cameras (presets).
    #[arg(long, value_delimiter = ',', default_value = "xbox62,rs70,azure93")]
    pub cameras: Vec<String>,
    /// Test sets and prediction files go here.
    #[arg(long, default_value = "runs/experiments")]
    pub work_dir: PathBuf,
    /// Camera i's test sets have seeds SEED_BASE + 1000 i + 1 (exact) and + 2 (noisy). Other
    /// bases give sequences no run has seen (with their own --work-dir).
    #[arg(long, default_value_t = 1000)]
    pub seed_base: u64,
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Leave out the speed section (quick checks of the accuracy rows).
    #[arg(long)]
    pub skip_bench: bool,
    #[command(flatten)]
    pub robot: RobotArgs,
}

pub fn run(e: Experiments) -> Result<()> {
    match e {
        Experiments::Targets(a) => targets(a),
        Experiments::Lift(a) => super::experiments_lift::run(a),
        Experiments::Stages(a) => super::experiments_stages::run(a),
        Experiments::Backends(a) => super::experiments_backends::run(a),
        Experiments::Detect(a) => super::experiments_detect::run(a),
        Experiments::Estimate(a) => super::experiments_estimate::run(a),
        Experiments::Real(a) => super::experiments_real::run(a),
        Experiments::Adapt(a) => super::experiments_adapt::run(a),
        Experiments::Training(a) => super::experiments_training::run(a),
        Experiments::Render(a) => super::experiments_render::run(a),
    }
}

struct Row {
    camera: String,
    noisy: bool,
    keypoints: &'static str,
    method: String,
    k: usize,
    s: Summary,
    stats: Option<RunStats>,
}

fn targets(a: TargetsArgs) -> Result<()> {
    let robot = a.robot.load()?;
    let weights = a.weights.clone().unwrap_or_else(builtin_weights_dir);
    let models = LiftModels::load(&weights, &robot)?;
    // kept out of the tracked tree like the train65 networks: trained from its recorded command when missing
    super::regenerate::ensure_weights(&a.regressor, "regress")?;
    let regress = LiftModels::load(&weights, &robot)?.with_regressor(&a.regressor, &robot)?;
    let mut rows: Vec<Row> = Vec::new();
    for (ci, cam) in a.cameras.iter().enumerate() {
        let rig = CameraRig::from_camera_arg(cam)?;
        for noisy in [false, true] {
            let seed = a.seed_base + 1000 * ci as u64 + 1 + noisy as u64;
            let noise_px = if noisy { a.noise_px } else { 0.0 };
            let dir = a.work_dir.join(format!("{cam}-{}", if noisy { format!("noise{noise_px}") } else { "exact".into() }));
            if !dir.is_dir() {
                let spec = KeypointSetSpec { rig: &rig, camera_name: cam, frames: a.frames, seq_len: a.seq_len, seed, noise_px };
                write_keypoint_dataset(&robot, &spec, &dir, || {})?;
            }
            for kp in ["all", "metric"] {
                let mask = point_mask(&robot, kp)?;
                let adds: Vec<f64> = oracle_adds(&robot, &dir, LengthUnit::M, &mask)?;
                rows.push(Row { camera: cam.clone(), noisy, keypoints: kp, method: "oracle floor (refine from ground truth)".into(), k: 0, s: Summary::from_adds(&adds), stats: None });
                for mode in [Mode::Single, Mode::Online] {
                    for v in Variant::ALL {
                        // The regression baseline is a single-frame comparison on all keypoints.
                        if v == Variant::Regression && (mode == Mode::Online || kp == "metric") {
                            continue;
                        }
                        // Without refinement, the setting of K (the paper's 10).
                        let k = match (v, kp) {
                            (Variant::Refined, "metric") => a.k_metric,
                            (Variant::Refined, _) => a.k,
                            _ => a.k_norefine,
                        };
                        let (refine, unrefined) = match v {
                            Variant::Refined => (true, Unrefined::Mean),
                            Variant::Chosen => (false, Unrefined::Chosen),
                            Variant::Mean | Variant::Regression => (false, Unrefined::Mean),
                        };
                        // Without refinement, every frame at that K: the thorough settings for
                        // sparse frames (LiftOptions::thorough_below) would lift them at 30.
                        let thorough_below = if refine { LiftOptions::per_frame().thorough_below } else { 0 };
                        let opts = LiftOptions { mode, k, steps: a.steps, refine, unrefined, max_residual_px: 0.0, thorough_below, ..LiftOptions::per_frame() };
                        let lifter = Lifter::new(&robot, if v == Variant::Regression { &regress } else { &models }, opts)?;
                        let name = format!("{}-{kp}-{}{}", dir.file_name().unwrap().to_string_lossy(), if mode == Mode::Single { "single" } else { "online" }, v.file_suffix());
                        let out = a.work_dir.join(format!("{name}.jsonl"));
                        let run = DatasetRun { dataset: &dir, out: &out, units: LengthUnit::M, mask: &mask, batch: 64, known_joints: false, output: Default::default() };
                        let stats = lift_dataset(&lifter, &run, || {})?;
                        let (s, _) = evaluate(&dir, &out, LengthUnit::M, &robot.keypoints.metric_names)?;
                        let method = format!("{} {}", if mode == Mode::Single { "single-frame" } else { "online" }, v.method());
                        eprintln!("{cam} noisy={noisy} {kp} {method}: {s}");
                        let k = if v == Variant::Regression { 0 } else { k };
                        rows.push(Row { camera: cam.clone(), noisy, keypoints: kp, method, k, s, stats: Some(stats) });
                    }
                }
            }
        }
    }
    if a.skip_bench {
        return write_report(&a, &models, &rows, &[], &[]);
    }
    let mut bench_shipped = Vec::new();
    for k in [10, a.k] {
        let shipped = LiftOptions { k, steps: a.steps, max_residual_px: 0.0, ..LiftOptions::per_frame() };
        bench_shipped.extend(bench_lift(&robot, &models, &shipped, &[1, 64], 2)?);
    }
    let paper_models = LiftModels::random(
        &robot,
        ScoreNetConfig::paper(robot.keypoints.len()),
        AngleNetConfig { points: robot.keypoints.len(), dof: robot.dof(), hidden: vec![1024, 512, 128] },
    )?;
    let paper = LiftOptions { k: 10, steps: 50, max_residual_px: 0.0, ..LiftOptions::per_frame() };
    let bench_paper = bench_lift(&robot, &paper_models, &paper, &[1, 64], 1)?;
    write_report(&a, &models, &rows, &bench_shipped, &bench_paper)
}

/// The methods of the targets table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Variant {
    /// The lifter's default: refinement against the 2D.
    Refined,
    /// The paper's pipeline: the candidates' mean, no refinement.
    Mean,
    /// No refinement; the candidate whose own fit reprojects best (`Unrefined::Chosen`).
    Chosen,
    /// The regression baseline (one answer per frame) through the paper's pipeline.
    Regression,
}

impl Variant {
    const ALL: [Variant; 4] = [Variant::Refined, Variant::Mean, Variant::Chosen, Variant::Regression];

    fn method(self) -> &'static str {
        match self {
            Variant::Refined => "+ refine",
            Variant::Mean => NOREFINE_MEAN,
            Variant::Chosen => NOREFINE_CHOSEN,
            Variant::Regression => NOREFINE_REGRESSION,
        }
    }

    /// The prediction file's suffix (the refined rows keep their former names).
    fn file_suffix(self) -> &'static str {
        match self {
            Variant::Refined => "",
            Variant::Mean => "-norefine",
            Variant::Chosen => "-norefine-chosen",
            Variant::Regression => "-regression",
        }
    }
}

const NOREFINE_MEAN: &str = "(paper pipeline, no refine)";
const NOREFINE_CHOSEN: &str = "(no refine, best-reprojecting candidate)";
const NOREFINE_REGRESSION: &str = "regression baseline (paper pipeline, no refine)";

fn mm(v: f64) -> String {
    if v.is_finite() { format!("{:.2}", v * 1e3) } else { "inf".into() }
}

fn write_report(a: &TargetsArgs, models: &LiftModels, rows: &[Row], bench_shipped: &[BenchRow], bench_paper: &[BenchRow]) -> Result<()> {
    let mut md = String::new();
    let cmd = command_line();
    writeln!(md, "# Lifting results (CPU reference)\n")?;
    writeln!(md, "Measured by `{cmd}` (release build) on this machine ({} CPU threads); do not edit by hand.\n", std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1))?;
    writeln!(md, "Test sets: `robokeygen synth-keypoints --camera CAM --frames {} --seq-len {} --seed SEED [--noise-px {}]`, seeds {} + 1000*(camera index)+1 (exact) / +2 (noisy), never used in training. \
        2D noise: Gaussian, {} px per 640 px of image width. K = {} (rows with the 7 DREAM keypoints only: K = {}; rows without refinement: K = {}), DDIM steps = {} (online: the previous estimate noised to t = {} and {} steps). ADD over the 7 DREAM keypoints; AUC@0.1 m as DREAM computes it (thresholds 0 .. 0.1 step 1e-5, so a perfect score is 99.99).\n",
        a.frames, a.seq_len, a.noise_px, a.seed_base, a.noise_px, a.k, a.k_metric, a.k_norefine, a.steps, LiftOptions::default().online_t, LiftOptions::default().online_steps)?;
    let tl = &models.lift_cfg.training;
    let ta = &models.angle_cfg.training;
    writeln!(md, "Weights: score network `{}` ({} steps, {:.0} s, final loss {:.4}); angle network `{}` ({} steps, {:.0} s, final L1 {:.4} rad).\n", tl.command, tl.steps, tl.wall_s, tl.final_loss, ta.command, ta.steps, ta.wall_s, ta.final_loss)?;
    writeln!(md, "| camera | 2D | keypoints | method | K | AUC@0.1 | median (mm) | mean (mm) | misses | ms/frame | NFE/frame |")?;
    writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|")?;
    for r in rows {
        let (ms, nfe) = match &r.stats {
            Some(s) => (format!("{:.2}", s.mean_ms.iter().find(|(n, _)| n == "total").map(|x| x.1).unwrap_or(0.0)), format!("{:.0}", s.nfe_per_frame)),
            None => ("".into(), "".into()),
        };
        let k = if r.k > 0 { r.k.to_string() } else { String::new() };
        writeln!(md, "| {} | {} | {} | {} | {k} | {:.2} | {} | {} | {} | {} | {} |", r.camera, if r.noisy { format!("noise {} px", a.noise_px) } else { "exact".into() }, r.keypoints, r.method, r.s.auc, mm(r.s.median), mm(r.s.mean), r.s.misses, ms, nfe)?;
    }
    writeln!(md, "\n## Targets of the lifting issue, checked against the rows above\n")?;
    writeln!(md, "| camera | target | measured | met |")?;
    writeln!(md, "|---|---|---|---|")?;
    for cam in &a.cameras {
        let find = |noisy: bool, kp: &str, method: &str| rows.iter().find(|r| &r.camera == cam && r.noisy == noisy && r.keypoints == kp && r.method.starts_with(method)).map(|r| &r.s);
        let mut check = |target: String, measured: String, ok: bool| writeln!(md, "| {cam} | {target} | {measured} | {} |", if ok { "yes" } else { "**no**" });
        for mode in ["single-frame +", "online +"] {
            if let Some(s) = find(false, "all", mode) {
                check(format!("exact 2D, {} refine: AUC >= 97, median <= 3 mm", mode.trim_end_matches(" +")), format!("{:.2}, {} mm", s.auc, mm(s.median)), s.auc >= 97.0 && s.median <= 0.003)?;
            }
            if let Some(s) = find(false, "metric", mode) {
                check(format!("7 DREAM keypoints, exact 2D, {}: AUC >= 90", mode.trim_end_matches(" +")), format!("{:.2}", s.auc), s.auc >= 90.0)?;
            }
        }
        for noisy in [false, true] {
            let unrefined = |method: &str| find(noisy, "all", &format!("single-frame {method}"));
            let (mean, chosen) = (unrefined(NOREFINE_MEAN), unrefined(NOREFINE_CHOSEN));
            let best = [mean, chosen].into_iter().flatten().map(|s| s.auc).fold(f64::NEG_INFINITY, f64::max);
            if let (false, Some(p), Some(c)) = (noisy, mean, chosen) {
                check(format!("exact 2D, single-frame, K = {}, no refinement: AUC >= 83.5 (the paper's mean / the best-reprojecting candidate)", a.k_norefine), format!("{:.2} / {:.2}", p.auc, c.auc), best >= 83.5)?;
            }
            if let Some(r) = unrefined(NOREFINE_REGRESSION) {
                let cond = if noisy { "noisy" } else { "exact" };
                check(format!("{cond} 2D, single-frame, no refinement: generation (the better of the two rows) >= regression + 20"), format!("{best:.2} vs {:.2}", r.auc), best >= r.auc + 20.0)?;
            }
        }
        if let (Some(o), Some(sf), Some(on)) = (find(true, "all", "oracle"), find(true, "all", "single-frame +"), find(true, "all", "online +")) {
            check("noisy 2D: single-frame within 2 points of the oracle floor".into(), format!("{:.2} vs {:.2}", sf.auc, o.auc), sf.auc >= o.auc - 2.0)?;
            check("noisy 2D: online >= single-frame + 3".into(), format!("{:.2} vs {:.2}", on.auc, sf.auc), on.auc >= sf.auc + 3.0)?;
            check("noisy 2D: online >= the oracle floor + 1".into(), format!("{:.2} vs {:.2}", on.auc, o.auc), on.auc >= o.auc + 1.0)?;
        }
        let misses: usize = rows.iter().filter(|r| &r.camera == cam && r.stats.is_some()).map(|r| r.s.misses).sum();
        check("no misses (all rows)".into(), misses.to_string(), misses == 0)?;
    }
    writeln!(md, "\nms/frame: CPU wall time per frame inside the lifter (sampler + angles + fit + refine), batches of 64 frames single-frame, one frame at a time online.")?;
    if bench_shipped.is_empty() {
        return finish_report(a, &md, rows);
    }
    writeln!(md, "\n## Speed on this CPU (`robokeygen bench lift`)\n")?;
    writeln!(md, "Shipped model ({:.2} MFLOP per evaluation), K = 10 (first four rows) and K = {} (last four), {} DDIM steps single-frame, {} online; exact 2D at xbox62:\n", 2.0 * models.lift_cfg.arch.macs() as f64 / 1e6, a.k, a.steps, LiftOptions::default().online_steps)?;
    writeln!(md, "{}", bench_table(bench_shipped))?;
    writeln!(md, "The paper's network size (`robokeygen bench lift --arch paper`: hidden 1024, embedding 512, 2 blocks, {:.2} MFLOP per evaluation, random weights), K = 10, 50 DDIM steps single-frame:\n", 2.0 * ScoreNetConfig::paper(models.lift_cfg.arch.points).macs() as f64 / 1e6)?;
    writeln!(md, "{}", bench_table(bench_paper))?;
    finish_report(a, &md, rows)
}

fn finish_report(a: &TargetsArgs, md: &str, rows: &[Row]) -> Result<()> {
    let js: Vec<_> = rows
        .iter()
        .map(|r| json!({"camera": r.camera, "noisy": r.noisy, "keypoints": r.keypoints, "method": r.method, "k": r.k, "summary": r.s.to_json(),
            "ms": r.stats.as_ref().map(|s| s.mean_ms.iter().map(|(n, v)| (n.clone(), json!(v))).collect::<serde_json::Map<_, _>>()),
            "nfe_per_frame": r.stats.as_ref().map(|s| s.nfe_per_frame)}))
        .collect();
    let doc = json!({"command": command_line(), "frames": a.frames, "k": a.k, "k_metric": a.k_metric, "k_norefine": a.k_norefine, "steps": a.steps, "noise_px": a.noise_px, "rows": js});
    robokeygen::util::write_atomic(&a.out, md.as_bytes())?;
    robokeygen::util::write_atomic(&a.out.with_extension("json"), (serde_json::to_string(&doc)? + "\n").as_bytes())?;
    eprintln!("wrote {} and its .json", a.out.display());
    Ok(())
}
