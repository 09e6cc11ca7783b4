//! `experiments estimate`: the paper's main table on our rendered test sets: images in,
//! pose and joints out, single-frame and online, AUC@0.1, median and mean ADD, and frames
//! per second per stage and in all, on the CPU path and on the GPU path.

use super::experiments_detect::RgbTestSets;
use super::{command_line, RobotArgs};
use anyhow::{Context, Result};
use robokeygen::data::dream::LengthUnit;
use robokeygen::detect::run::{detect_dataset, DetectMode, DetectRun};
use robokeygen::estimate::run::{estimate_dataset, EstimateMode, EstimateRun};
use robokeygen::estimate::Estimator;
use robokeygen::eval::evaluate;
use robokeygen::eval::Summary;
use robokeygen::eval::oracle::oracle_adds;
use robokeygen::eval::spread::{auc_spread, AucSpread};
use robokeygen::lift::{builtin_weights_dir, Backend};
use robokeygen::robot::RobotModel;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct EstimateExpArgs {
    #[arg(long, default_value = "docs/results-estimate.md")]
    pub out: PathBuf,
    #[command(flatten)]
    pub sets: RgbTestSets,
    /// Sequences of each set that the GPU backend also runs (lavapipe is slow; 0: none).
    #[arg(long, default_value_t = 2)]
    pub gpu_seqs: usize,
    #[arg(long)]
    pub weights: Option<PathBuf>,
    #[command(flatten)]
    pub robot: RobotArgs,
}

/// The first `n` sequence folders of `src`, copied under `dst` (a subset to time).
fn first_sequences(src: &Path, dst: &Path, n: usize) -> Result<()> {
    let mut seqs: Vec<PathBuf> = std::fs::read_dir(src).with_context(|| format!("{}: cannot list", src.display()))?.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.is_dir()).collect();
    seqs.sort();
    for s in seqs.iter().take(n) {
        let to = dst.join(s.file_name().context("sequence folder name")?);
        std::fs::create_dir_all(&to)?;
        for f in std::fs::read_dir(s)? {
            let f = f?.path();
            if f.is_file() {
                std::fs::copy(&f, to.join(f.file_name().context("file name")?))?;
            }
        }
    }
    Ok(())
}

/// One measured row: a set, a mode, a backend.
pub struct Row {
    pub camera: String,
    pub mode: &'static str,
    pub backend: String,
    pub frames: usize,
    /// Frames the pipeline gave no answer (each counts as an infinite ADD).
    pub failed: usize,
    pub auc: f64,
    /// The AUC's bootstrap over sequences (None for the floor rows).
    pub spread: Option<AucSpread>,
    pub median_mm: f64,
    pub mean_mm: f64,
    pub fps: f64,
    pub ms: Vec<(String, f64)>,
    /// The same by camera-to-base distance ([`robokeygen::eval::DISTANCE_BANDS`]): each
    /// non-empty band's edges (metres) and summary.
    pub bands: Vec<(f64, f64, Summary)>,
}

/// Frames' ADDs (dataset order) summarised per camera-to-base distance band.
fn bands_of(data: &Path, adds: &[f64]) -> Result<Vec<(f64, f64, Summary)>> {
    Ok(robokeygen::eval::band_summaries(adds, &robokeygen::eval::base_distances(data, LengthUnit::M)?, &robokeygen::eval::DISTANCE_BANDS))
}

/// The floor the detector leaves: its online keypoints (written into a copy of the set),
/// refined from the ground-truth pose and joints, each frame on its own. A single-frame
/// fit of those keypoints does no better on average; the online pipeline can, a little,
/// because its pull toward the previous frame averages the detector's noise.
pub fn detector_floor(est: &Estimator, data: &Path, work: &Path, camera: &str) -> Result<Row> {
    let copy = work.join(format!("floor-{camera}-online"));
    let lines = work.join(format!("floor-{camera}-online.jsonl"));
    let run = DetectRun { dataset: data, out: &lines, mode: DetectMode::Online, dream_out: Some(&copy), units: LengthUnit::M, output: Default::default() };
    detect_dataset(&est.robot, &est.detector, &run, || {})?;
    let all = vec![true; est.robot.keypoints.points.len()];
    let adds: Vec<f64> = oracle_adds(&est.robot, &copy, LengthUnit::M, &all)?;
    let s = Summary::from_adds(&adds);
    eprintln!("experiments estimate: {camera} floor of the online detections: AUC {:.2}", s.auc);
    Ok(Row { camera: camera.into(), mode: "online, floor: detected 2D refined from the truth", backend: "cpu".into(), frames: s.frames, failed: s.misses, auc: s.auc, spread: None, median_mm: s.median * 1e3, mean_mm: s.mean * 1e3, fps: f64::NAN, ms: Vec::new(), bands: bands_of(data, &adds)? })
}

/// The whole pipeline over `data` into `out` (overlays into `overlay` when given), scored.
pub fn measure(est: &Estimator, data: &Path, out: &Path, mode: EstimateMode, camera: &str, backend: &str, overlay: Option<&Path>) -> Result<Row> {
    let run = EstimateRun { input: data, camera: None, out, mode, overlay, units: LengthUnit::M, output: Default::default() };
    let st = estimate_dataset(est, &run, || {})?;
    let (s, per_frame) = evaluate(data, out, LengthUnit::M, &est.robot.keypoints.metric_names)?;
    let mode = if mode == EstimateMode::Online { "online" } else { "single-frame" };
    eprintln!("experiments estimate: {camera} {mode} {backend}: AUC {:.2}", s.auc);
    let adds: Vec<f64> = per_frame.iter().map(|(_, a)| *a).collect();
    Ok(Row { camera: camera.into(), mode, backend: backend.into(), frames: st.frames, failed: st.failed, auc: s.auc, spread: auc_spread(&per_frame), median_mm: s.median * 1e3, mean_mm: s.mean * 1e3, fps: st.frames as f64 / st.wall_s.max(1e-9), ms: st.mean_ms, bands: bands_of(data, &adds)? })
}

pub fn run(a: EstimateExpArgs) -> Result<()> {
    let weights = a.weights.clone().unwrap_or_else(builtin_weights_dir);
    let robot_dir = a.robot.robot.clone().unwrap_or_else(RobotModel::builtin_panda_dir);
    let cpu = Estimator::load(&weights, &robot_dir, Backend::Cpu)?;
    let gpu = if a.gpu_seqs > 0 { Some(Estimator::load(&weights, &robot_dir, Backend::Gpu)?) } else { None };
    let mut rows = Vec::new();
    for (cam, data) in a.sets.each(&a.robot)? {
        let cam = cam.as_str();
        for mode in [EstimateMode::Single, EstimateMode::Online] {
            let tag = if mode == EstimateMode::Online { "online" } else { "single" };
            rows.push(measure(&cpu, &data, &a.sets.work_dir.join(format!("estimate-{cam}-{tag}-cpu.jsonl")), mode, cam, "cpu", None)?);
            if let Some(g) = &gpu {
                let sub = a.sets.work_dir.join(format!("test-{cam}-first{}", a.gpu_seqs));
                if !sub.is_dir() {
                    first_sequences(&data, &sub, a.gpu_seqs)?;
                }
                rows.push(measure(g, &sub, &a.sets.work_dir.join(format!("estimate-{cam}-{tag}-gpu.jsonl")), mode, cam, &format!("gpu, first {} sequences", a.gpu_seqs), None)?);
            }
        }
        rows.push(detector_floor(&cpu, &data, &a.sets.work_dir, cam)?);
    }
    let gpu_name = gpu.as_ref().map(|g| g.detector.backend_name()).unwrap_or_else(|| "none".into());
    let mut md = String::new();
    writeln!(md, "# Images to pose and joints: the main table on rendered test sets\n")?;
    writeln!(
        md,
        "Measured by `{}` (release build); do not edit by hand. Test sets: {}, never trained on. CPU rows: candle on {} threads; GPU rows: {gpu_name}, on the first sequences only. \
         AUC@0.1 m of ADD over the 7 DREAM keypoints; misses count as infinite ADD. The whole pipeline runs: detector, lifting (K = {}), angles, fit, refinement.\n",
        command_line(),
        a.sets.describe(),
        std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
        cpu.opts.k
    )?;
    let stages: Vec<String> = rows.first().map(|r| r.ms.iter().map(|(n, _)| n.clone()).collect()).unwrap_or_default();
    writeln!(md, "| camera | mode | backend | frames | AUC@0.1 | AUC 90% interval | median mm | mean mm | FPS | {} |", stages.iter().map(|s| format!("{s} ms")).collect::<Vec<_>>().join(" | "))?;
    writeln!(md, "|{}", "---|".repeat(9 + stages.len()))?;
    for r in &rows {
        let ms: Vec<String> = stages.iter().map(|s| r.ms.iter().find(|(n, _)| n == s).map_or("-".into(), |(_, v)| format!("{v:.1}"))).collect();
        let fps = if r.fps.is_finite() { format!("{:.1}", r.fps) } else { "-".into() };
        let interval = r.spread.map_or("-".into(), |s| format!("{:.1} - {:.1}", s.lo, s.hi));
        writeln!(md, "| {} | {} | {} | {} | {:.2} | {interval} | {:.1} | {:.1} | {fps} | {} |", r.camera, r.mode, r.backend, r.frames, r.auc, r.median_mm, r.mean_mm, ms.join(" | "))?;
    }
    writeln!(md, "| *paper (sim cross-camera, FOV 62.7 / 70.2 / 93.0), online* | | *V100* | | *77.47 / 76.53 / 69.01* | | | | *18 (12 single-frame)* | |")?;
    writeln!(md, "\n## By camera-to-base distance\n\nThe same frames split by the distance from the camera to the robot base (the frame's true pose): where the pipeline holds. CPU rows only.\n")?;
    writeln!(md, "| camera | mode | distance m | frames | AUC@0.1 | median mm |\n|---|---|---|---|---|---|")?;
    for r in rows.iter().filter(|r| r.backend == "cpu") {
        for (lo, hi, s) in &r.bands {
            let band = if hi.is_finite() { format!("{lo:.1} - {hi:.1}") } else { format!("> {lo:.1}") };
            writeln!(md, "| {} | {} | {band} | {} | {:.2} | {:.1} |", r.camera, r.mode, s.frames, s.auc, s.median * 1e3)?;
        }
    }
    writeln!(
        md,
        "\nThe interval is a bootstrap over whole sequences ({} resamples of the set's sequences, `robokeygen::eval::spread`): online, a sequence's frames stand or fall together, \
         so two pipelines whose AUCs differ by less than about the interval's half-width were not told apart by these sets.",
        robokeygen::eval::spread::RESAMPLES
    )?;
    writeln!(
        md,
        "\nThe *floor* rows refine the online detections (with their second peaks, as every fit of the pipeline) from the ground-truth pose and joints, each frame on its own: a single-frame fit of those keypoints \
         does no better on average (the online pipeline can, a little: its pull toward the previous frame averages the detector's noise). So the gap \
         from the floor to 99.99 is what the detector loses, and the gap from the online row to the floor what the lifting loses. \
         How much 2D noise the lifting tolerates is in [docs/results-lift.md](results-lift.md) (Table A's oracle rows, noise 1.5 px per 640 px).\n"
    )?;
    writeln!(md, "Target (issue 7): online AUC@0.1 >= 80 on each of the three sets; every input frame has one output line.")?;
    robokeygen::util::write_atomic(&a.out, md.as_bytes())?;
    let json: Vec<_> = rows.iter().map(|r| serde_json::json!({"camera": r.camera, "mode": r.mode, "backend": r.backend, "frames": r.frames, "auc": r.auc, "auc_interval_90": r.spread.map(|s| [s.lo, s.hi]), "auc_sd": r.spread.map(|s| s.sd), "median_mm": r.median_mm, "mean_mm": r.mean_mm, "fps": if r.fps.is_finite() { serde_json::json!(r.fps) } else { serde_json::Value::Null }, "ms": r.ms.iter().map(|(n, v)| (n.clone(), serde_json::json!(v))).collect::<serde_json::Map<_, _>>(), "bands": r.bands.iter().map(|(lo, hi, s)| serde_json::json!({"from_m": lo, "to_m": if hi.is_finite() { serde_json::json!(hi) } else { serde_json::Value::Null }, "frames": s.frames, "auc": s.auc, "median_mm": s.median * 1e3})).collect::<Vec<_>>()})).collect();
    let mut text = serde_json::to_string(&serde_json::json!({"command": command_line(), "rows": json}))?;
    text.push('\n');
    robokeygen::util::write_atomic(&a.out.with_extension("json"), text.as_bytes())?;
    outln!("experiments estimate -> {}", a.out.display());
    Ok(())
}
