//! `experiments lift`: the paper's lifting ablations on our own data, written as Markdown
//! tables + JSON + two PNG plots (docs/results-lift.md by default).
//!
//! Tables: A generation vs regression vs optimisation only, B NCCS, C samplers,
//! D candidates, E known joints. Every table carries the paper's figures in labelled rows
//! (measured on their data, not ours).

use super::{command_line, RobotArgs};
use anyhow::{Context, Result};
use robokeygen::data::dream::LengthUnit;
use robokeygen::data::synth::CameraRig;
use robokeygen::data::synth_dream::{write_keypoint_dataset, KeypointSetSpec};
use robokeygen::eval::lift_stages::{lift_stage_errors, StageErrors};
use robokeygen::eval::Summary;
use robokeygen::eval::oracle::oracle_adds;
use robokeygen::lift::run::{lift_dataset, DatasetRun};
use robokeygen::lift::{builtin_weights_dir, point_mask, LiftModels, LiftOptions, Lifter, Mode, Sampler};
use robokeygen::plot::{line_chart_png, Chart, Series};
use robokeygen::robot::RobotModel;
use serde_json::json;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct LiftExpArgs {
    #[arg(long, default_value = "docs/results-lift.md")]
    pub out: PathBuf,
    /// Test frames per camera and condition.
    #[arg(long, default_value_t = 400)]
    pub frames: usize,
    #[arg(long, default_value_t = 20)]
    pub seq_len: usize,
    /// Candidates per frame of the generation rows (Table D varies it).
    #[arg(long, default_value_t = 30)]
    pub k: usize,
    #[arg(long, default_value_t = 20)]
    pub steps: usize,
    /// 2D noise of the noisy sets, pixels per 640 px of width.
    #[arg(long, default_value_t = 1.5)]
    pub noise_px: f64,
    /// Table D's candidate counts.
    #[arg(long, value_delimiter = ',', default_value = "1,3,10,30,100")]
    pub ks: Vec<usize>,
    /// Table A's optimisation-only start counts (the largest is the reference for wrong
    /// local minima).
    #[arg(long, value_delimiter = ',', default_value = "1,5,20,50")]
    pub starts: Vec<usize>,
    /// ODE sampler tolerances (relative, absolute).
    #[arg(long, default_value_t = 1e-3)]
    pub ode_rtol: f64,
    #[arg(long, default_value_t = 1e-3)]
    pub ode_atol: f64,
    /// Shipped lifting weights (lift.*, angles.*).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// The regression baseline (regress.*).
    #[arg(long, default_value = "weights/panda-regress")]
    pub regressor: PathBuf,
    /// Score network trained on the single train65 camera, with NCCS (lift.*).
    #[arg(long, default_value = "weights/panda-train65")]
    pub single_nccs: PathBuf,
    /// The same, on raw pixels (lift.*).
    #[arg(long, default_value = "weights/panda-train65-pixels")]
    pub single_pixels: PathBuf,
    /// Test sets, predictions and per-row results go here.
    #[arg(long, default_value = "runs/experiments-lift")]
    pub work_dir: PathBuf,
    /// Reuse rows already measured in --work-dir (an interrupted run goes on).
    #[arg(long)]
    pub resume: bool,
    #[command(flatten)]
    pub robot: RobotArgs,
}

/// One measured (or quoted) row.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct Row {
    table: String,
    camera: String,
    /// "exact" or "noise 1.5 px"; for paper rows, their 2D source.
    cond: String,
    method: String,
    k: Option<usize>,
    auc: f64,
    median_m: Option<f64>,
    mean_m: Option<f64>,
    misses: usize,
    frames: usize,
    ms_per_frame: Option<f64>,
    nfe_per_frame: Option<f64>,
    /// Quoted from the paper (their data), not measured here.
    paper: bool,
    #[serde(skip_serializing_if = "Vec::is_empty", default)]
    adds: Vec<f64>,
}

impl Row {
    fn paper(table: &str, camera: &str, cond: &str, method: &str, auc: f64, median: f64, mean: f64) -> Row {
        Row { table: table.into(), camera: camera.into(), cond: cond.into(), method: method.into(), k: None, auc, median_m: Some(median), mean_m: Some(mean), misses: 0, frames: 0, ms_per_frame: None, nfe_per_frame: None, paper: true, adds: vec![] }
    }
    fn fps(&self) -> Option<f64> {
        self.ms_per_frame.filter(|m| *m > 0.0).map(|m| 1e3 / m)
    }
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// A test set: camera preset and 2D condition, with a fixed seed per camera.
struct TestSet {
    camera: String,
    noisy: bool,
    dir: PathBuf,
}

fn camera_seed(cam: &str) -> u64 {
    // The same seeds as `experiments targets` (its default camera order), so both
    // reports measure the same frames; train65 is only tested here.
    match cam {
        "xbox62" => 1001,
        "rs70" => 2001,
        "azure93" => 3001,
        _ => 5001,
    }
}

/// Samples the test set of `camera` (noisy or exact, with its fixed seed) into `dir`,
/// unless a complete one is already there; a partial one is cleared first.
pub(super) fn ensure_test_set(robot: &RobotModel, dir: &Path, camera: &str, noisy: bool, noise_px: f64, frames: usize, seq_len: usize) -> Result<()> {
    if dir.join(".complete").is_file() {
        return Ok(());
    }
    if dir.exists() {
        std::fs::remove_dir_all(dir).with_context(|| format!("{}: cannot clear a partial test set", dir.display()))?;
    }
    let rig = CameraRig::from_camera_arg(camera)?;
    let spec = KeypointSetSpec { rig: &rig, camera_name: camera, frames, seq_len, seed: camera_seed(camera) + noisy as u64, noise_px };
    write_keypoint_dataset(robot, &spec, dir, || {})?;
    robokeygen::util::write_atomic(&dir.join(".complete"), b"")
}

struct Ctx<'a> {
    a: &'a LiftExpArgs,
    robot: &'a RobotModel,
    all: Vec<bool>,
    rows: Vec<Row>,
    /// Table F: the paper pipeline's stage errors, per 2D condition.
    stages: Vec<(String, StageErrors)>,
}

impl Ctx<'_> {
    fn cond_name(&self, noisy: bool) -> String {
        if noisy { format!("noise {} px", self.a.noise_px) } else { "exact".into() }
    }

    fn test_set(&self, camera: &str, noisy: bool) -> Result<TestSet> {
        let noise_px = if noisy { self.a.noise_px } else { 0.0 };
        let dir = self.a.work_dir.join(format!("{camera}-{}", if noisy { format!("noise{noise_px}") } else { "exact".into() }));
        ensure_test_set(self.robot, &dir, camera, noisy, noise_px, self.a.frames, self.a.seq_len)?;
        Ok(TestSet { camera: camera.into(), noisy, dir })
    }

    fn slug(s: &str) -> String {
        s.chars().map(|c| if c.is_ascii_alphanumeric() { c.to_ascii_lowercase() } else { '-' }).collect()
    }

    /// Lifts a test set with the given models and options (or reuses the stored row).
    fn run(&mut self, table: &str, ts: &TestSet, method: &str, models: &LiftModels, opts: LiftOptions, known_joints: bool) -> Result<()> {
        let name = format!("{table}-{}-{}-{}", ts.camera, if ts.noisy { "noisy" } else { "exact" }, Self::slug(method));
        let row_path = self.a.work_dir.join(format!("{name}.row.json"));
        if self.a.resume {
            if let Ok(text) = std::fs::read_to_string(&row_path) {
                if let Ok(row) = serde_json::from_str::<Row>(&text) {
                    eprintln!("{name}: reused");
                    self.rows.push(row);
                    return Ok(());
                }
            }
        }
        let k = (opts.opt_starts == 0 && models.regress.is_none()).then_some(opts.k);
        let lifter = Lifter::new(self.robot, models, opts)?;
        let out = self.a.work_dir.join(format!("{name}.jsonl"));
        let run = DatasetRun { dataset: &ts.dir, out: &out, units: LengthUnit::M, mask: &self.all, batch: 64, known_joints, output: Default::default() };
        let stats = lift_dataset(&lifter, &run, || {})?;
        let (s, per_frame) = robokeygen::eval::evaluate(&ts.dir, &out, LengthUnit::M, &self.robot.keypoints.metric_names)?;
        let total = stats.mean_ms.iter().find(|(n, _)| n == "total").map(|x| x.1);
        let row = Row {
            k,
            ms_per_frame: total,
            nfe_per_frame: Some(stats.nfe_per_frame),
            ..self.measured(table, ts, method, &s, per_frame.into_iter().map(|(_, v)| v).collect())
        };
        eprintln!("{name}: AUC {:.2}, {:.2} ms/frame", row.auc, total.unwrap_or(f64::NAN));
        robokeygen::util::write_atomic(&row_path, serde_json::to_string(&row)?.as_bytes())?;
        self.rows.push(row);
        Ok(())
    }

    /// A row of accuracy figures measured on a test set (no timing).
    fn measured(&self, table: &str, ts: &TestSet, method: &str, s: &Summary, adds: Vec<f64>) -> Row {
        Row {
            table: table.into(),
            camera: ts.camera.clone(),
            cond: self.cond_name(ts.noisy),
            method: method.into(),
            k: None,
            auc: s.auc,
            median_m: finite(s.median),
            mean_m: finite(s.mean),
            misses: s.misses,
            frames: s.frames,
            ms_per_frame: None,
            nfe_per_frame: None,
            paper: false,
            adds,
        }
    }

    fn oracle(&mut self, table: &str, ts: &TestSet) -> Result<()> {
        let adds: Vec<f64> = oracle_adds(self.robot, &ts.dir, LengthUnit::M, &self.all)?;
        let s = Summary::from_adds(&adds);
        let row = self.measured(table, ts, "oracle floor (refine from ground truth)", &s, adds);
        self.rows.push(row);
        Ok(())
    }

    fn find(&self, table: &str, camera: &str, noisy: bool, method: &str) -> Option<&Row> {
        let cond = self.cond_name(noisy);
        self.rows.iter().find(|r| r.table == table && r.camera == camera && r.cond == cond && r.method == method)
    }
}

const GEN: &str = "generation (ours: DDIM + refine)";
const GEN_RESCUE: &str = "generation + rescue (R = 50 random starts on every frame, lower residual kept)";
/// The rescue's starts: as many as the largest baseline, on every frame (its wrong minima
/// reproject within 1-3 px, below any threshold that would leave noisy frames alone).
const RESCUE: usize = 50;
const GEN_PAPER: &str = "generation, paper pipeline (no refine)";
const REG: &str = "regression + refine";
const DDIM_ONLINE_2: &str = "DDIM, online, 2 steps";
const REG_PAPER: &str = "regression, paper pipeline (no refine)";

fn opt_name(r: usize) -> String {
    format!("optimisation only, R = {r}")
}

pub fn run(a: LiftExpArgs) -> Result<()> {
    let robot = a.robot.load()?;
    std::fs::create_dir_all(&a.work_dir).with_context(|| format!("{}: cannot create", a.work_dir.display()))?;
    let weights = a.weights.clone().unwrap_or_else(builtin_weights_dir);
    let shipped = LiftModels::load(&weights, &robot)?;
    // kept out of the tracked tree like the train65 networks: trained from its recorded command when missing
    super::regenerate::ensure_weights(&a.regressor, "regress")?;
    let regress = LiftModels::load(&weights, &robot)?.with_regressor(&a.regressor, &robot)?;
    let mut cx = Ctx { a: &a, robot: &robot, all: point_mask(&robot, "all")?, rows: Vec::new(), stages: Vec::new() };
    // the paper's tables answer every frame (a failure is a miss): no residual gate
    let base = LiftOptions { k: a.k, steps: a.steps, max_residual_px: 0.0, ..LiftOptions::per_frame() };
    let no_refine = LiftOptions { refine: false, ..base.clone() };

    // --- Table A: generation vs regression vs optimisation only
    for cam in ["rs70", "azure93"] {
        for noisy in [false, true] {
            let ts = cx.test_set(cam, noisy)?;
            cx.oracle("A", &ts)?;
            cx.run("A", &ts, GEN, &shipped, base.clone(), false)?;
            cx.run("A", &ts, GEN_RESCUE, &shipped, LiftOptions { rescue_starts: RESCUE, rescue_px: 0.0, ..base.clone() }, false)?;
            cx.run("A", &ts, GEN_PAPER, &shipped, no_refine.clone(), false)?;
            cx.run("A", &ts, REG, &regress, base.clone(), false)?;
            cx.run("A", &ts, REG_PAPER, &regress, no_refine.clone(), false)?;
            for &r in &a.starts {
                cx.run("A", &ts, &opt_name(r), &shipped, LiftOptions { opt_starts: r, ..base.clone() }, false)?;
            }
        }
    }
    for (cam, rg, rp, gg, gp) in [("RealSense-Franka", (37.48, 0.060, 0.067), (30.84, 0.064, 0.084), (83.51, 0.015, 0.016), (72.93, 0.022, 0.028)), ("AzureKinect-Franka", (43.28, 0.049, 0.067), (37.66, 0.058, 0.076), (82.33, 0.016, 0.018), (63.33, 0.028, 0.046))] {
        for (cond, method, v) in [("GT 2D", "regression", rg), ("their detector's 2D", "regression", rp), ("GT 2D", "generation", gg), ("their detector's 2D", "generation (online)", gp)] {
            cx.rows.push(Row::paper("A", cam, cond, method, v.0, v.1, v.2));
        }
    }

    // --- Table B: NCCS, single-camera training
    // kept out of the tracked tree: trained here from their recorded commands when missing
    super::regenerate::ensure_weights(&a.single_nccs, "lift")?;
    super::regenerate::ensure_weights(&a.single_pixels, "lift")?;
    let nccs = LiftModels::load_mixed(&a.single_nccs, &weights, &robot)?;
    let pixels = LiftModels::load_mixed(&a.single_pixels, &weights, &robot)?;
    for cam in ["train65", "xbox62", "rs70", "azure93"] {
        let ts = cx.test_set(cam, false)?;
        for (label, m) in [("NCCS", &nccs), ("w/o NCCS (raw pixels)", &pixels)] {
            cx.run("B", &ts, &format!("{label} + refine"), m, base.clone(), false)?;
            cx.run("B", &ts, &format!("{label}, paper pipeline (no refine)"), m, no_refine.clone(), false)?;
        }
    }
    for (cam, wo, ours) in [("RealSense-Franka", (0.0, 0.413, 0.434), (72.93, 0.022, 0.028)), ("AzureKinect-Franka", (0.0, 0.397, 0.412), (63.33, 0.028, 0.046))] {
        cx.rows.push(Row::paper("B", cam, "their detector's 2D", "w/o NCCS (online)", wo.0, wo.1, wo.2));
        cx.rows.push(Row::paper("B", cam, "their detector's 2D", "NCCS (online)", ours.0, ours.1, ours.2));
    }

    // --- Table C: samplers (rs70, noisy 2D)
    let ts = cx.test_set("rs70", true)?;
    let ode = Sampler::Ode { rtol: a.ode_rtol, atol: a.ode_atol };
    for (sampler, sname) in [(Sampler::Ddim, "DDIM"), (ode, "ODE (Dormand-Prince)")] {
        for mode in [Mode::Single, Mode::Online] {
            let m = format!("{sname}, {}", if mode == Mode::Single { "single-frame" } else { "online" });
            cx.run("C", &ts, &m, &shipped, LiftOptions { sampler, mode, ..base.clone() }, false)?;
        }
    }
    cx.run("C", &ts, DDIM_ONLINE_2, &shipped, LiftOptions { mode: Mode::Online, online_steps: 2, ..base.clone() }, false)?;
    for (cam, rows) in [("RealSense-Franka", [(64.85, 0.032, 0.037, 1.0), (67.00, 0.027, 0.035, 12.0), (73.94, 0.021, 0.027, 14.0), (72.93, 0.022, 0.028, 18.0)]), ("AzureKinect-Franka", [(62.61, 0.029, 0.047, 1.0), (60.72, 0.030, 0.049, 12.0), (62.90, 0.029, 0.044, 14.0), (63.33, 0.028, 0.045, 18.0)])] {
        for (v, m) in rows.iter().zip(["ODE, single-frame", "DDIM, single-frame", "ODE, online", "DDIM, online"]) {
            let mut r = Row::paper("C", cam, "their detector's 2D", m, v.0, v.1, v.2);
            r.ms_per_frame = Some(1e3 / v.3);
            cx.rows.push(r);
        }
    }

    // --- Table D: candidates (rs70, noisy 2D, single-frame + refine)
    for &k in &a.ks {
        cx.run("D", &ts, &format!("K = {k}"), &shipped, LiftOptions { k, ..base.clone() }, false)?;
    }

    // --- Table E: known joint angles (noisy 2D)
    for cam in ["xbox62", "rs70", "azure93"] {
        let ts = cx.test_set(cam, true)?;
        cx.run("E", &ts, "estimated joints, single-frame", &shipped, base.clone(), false)?;
        cx.run("E", &ts, "known joints, single-frame", &shipped, base.clone(), true)?;
        cx.run("E", &ts, "known joints, online", &shipped, LiftOptions { mode: Mode::Online, ..base.clone() }, true)?;
    }
    for (cam, s, o) in [("RealSense-Franka", (68.34, 0.025, 0.033), (74.76, 0.020, 0.026)), ("AzureKinect-Franka", (63.74, 0.027, 0.045), (66.84, 0.025, 0.041))] {
        cx.rows.push(Row::paper("E", cam, "their detector's 2D", "known joints, single-frame", s.0, s.1, s.2));
        cx.rows.push(Row::paper("E", cam, "their detector's 2D", "known joints, online", o.0, o.1, o.2));
    }

    // --- Table F: where the paper pipeline loses (rs70, the first frames of each set)
    for noisy in [false, true] {
        let ts = cx.test_set("rs70", noisy)?;
        let s = lift_stage_errors(&robot, &shipped, &ts.dir, STAGE_FRAMES, a.k, a.steps)?;
        cx.stages.push((cx.cond_name(noisy), s));
    }

    let plots = draw_plots(&cx)?;
    write_report(&cx, &shipped, &plots)
}

/// Frames of Table F per condition.
const STAGE_FRAMES: usize = 100;

/// Table F: one row per stage figure, one column per 2D condition.
fn stage_table(md: &mut String, cx: &Ctx) -> Result<()> {
    write!(md, "| stage (median over frames) |")?;
    for (c, _) in &cx.stages {
        write!(md, " {c} |")?;
    }
    writeln!(md, "\n|---|{}", "---|".repeat(cx.stages.len()))?;
    let rows: [(&str, fn(&StageErrors) -> f64, f64, &str); 16] = [
        ("a candidate's distance to the true points", |s| s.candidate, 1e3, "mm"),
        ("the same, each candidate scaled to the true depth", |s| s.candidate_true_depth, 1e3, "mm"),
        ("the same, each candidate scaled to the robot's rigid distances (no truth)", |s| s.candidate_rigid_scale, 1e3, "mm"),
        ("the best of the K candidates", |s| s.best_candidate, 1e3, "mm"),
        ("the candidates' mean (the paper's lifted answer)", |s| s.mean, 1e3, "mm"),
        ("the mean's depth error", |s| s.mean_depth, 1e3, "mm"),
        ("angle network on the true points: joint error", |s| s.angles_on_truth_rad, 1.0, "rad"),
        ("ADD, true points, angle network + rigid fit", |s| s.add_net_truth, 1e3, "mm"),
        ("ADD, true points, closed-form IK + rigid fit", |s| s.add_ik_truth, 1e3, "mm"),
        ("ADD, mean, angle network + rigid fit (the paper's pipeline)", |s| s.add_net_mean, 1e3, "mm"),
        ("ADD, mean, closed-form IK + rigid fit", |s| s.add_ik_mean, 1e3, "mm"),
        ("ADD, best candidate, angle network + rigid fit", |s| s.add_net_best, 1e3, "mm"),
        ("ADD, best candidate, closed-form IK + rigid fit", |s| s.add_ik_best, 1e3, "mm"),
        ("the mean of the candidates scaled to the rigid distances", |s| s.rigid_mean, 1e3, "mm"),
        ("ADD, that mean, angle network + rigid fit", |s| s.add_net_rigid_mean, 1e3, "mm"),
        ("ADD, that mean, closed-form IK + rigid fit", |s| s.add_ik_rigid_mean, 1e3, "mm"),
    ];
    for (name, get, scale, unit) in rows {
        write!(md, "| {name} ({unit}) |")?;
        for (_, s) in &cx.stages {
            write!(md, " {:.*} |", if unit == "rad" { 3 } else { 1 }, get(s) * scale)?;
        }
        writeln!(md)?;
    }
    writeln!(md)?;
    Ok(())
}

/// AUC against K (Table D) and the ADD cumulative curves of Table A's noisy rs70 rows.
fn draw_plots(cx: &Ctx) -> Result<[PathBuf; 2]> {
    let stem = cx.a.out.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_else(|| "results-lift".into());
    let dir = cx.a.out.parent().map(Path::to_path_buf).unwrap_or_default();
    let p_k = dir.join(format!("{stem}-k.png"));
    let p_add = dir.join(format!("{stem}-add.png"));
    let d: Vec<(f64, f64)> = cx.rows.iter().filter(|r| r.table == "D" && !r.paper).filter_map(|r| Some((r.k? as f64, r.auc))).collect();
    line_chart_png(&p_k, &Chart { title: "AUC@0.1 m against candidates K (rs70, noisy 2D)", x_label: "K", y_label: "AUC@0.1 m", x_log: true, y_range: None }, &[Series { name: "single-frame + refine".into(), points: d }])?;
    let mut series = Vec::new();
    let mut methods = vec!["oracle floor (refine from ground truth)".to_string(), GEN.into(), GEN_PAPER.into(), REG.into(), REG_PAPER.into()];
    methods.extend(cx.a.starts.iter().map(|&r| opt_name(r)));
    for m in methods {
        if let Some(r) = cx.find("A", "rs70", true, &m) {
            let n = r.adds.len().max(1) as f64;
            let pts = (0..=100).map(|i| {
                let t = i as f64 * 1e-3;
                (t * 100.0, 100.0 * r.adds.iter().filter(|&&a| a <= t).count() as f64 / n)
            });
            series.push(Series { name: m, points: pts.collect() });
        }
    }
    line_chart_png(&p_add, &Chart { title: "Frames with ADD <= threshold (rs70, noisy 2D)", x_label: "ADD threshold (cm)", y_label: "frames (%)", x_log: false, y_range: Some((0.0, 100.0)) }, &series)?;
    Ok([p_k, p_add])
}

fn opt(v: Option<f64>, scale: f64, digits: usize) -> String {
    v.map(|x| format!("{:.*}", digits, x * scale)).unwrap_or_default()
}

fn table(md: &mut String, cx: &Ctx, t: &str, with_speed: bool) -> Result<()> {
    if with_speed {
        writeln!(md, "| camera | 2D | method | K | AUC@0.1 | median (mm) | mean (mm) | misses | ms/frame | FPS | NFE/frame |\n|---|---|---|---|---|---|---|---|---|---|---|")?;
    } else {
        writeln!(md, "| camera | 2D | method | K | AUC@0.1 | median (mm) | mean (mm) | misses | ms/frame |\n|---|---|---|---|---|---|---|---|---|")?;
    }
    for r in cx.rows.iter().filter(|r| r.table == t) {
        let method = if r.paper { format!("*paper: {}*", r.method) } else { r.method.clone() };
        let camera = if r.paper { format!("*{} (their data)*", r.camera) } else { r.camera.clone() };
        let misses = if r.paper { String::new() } else { r.misses.to_string() };
        write!(md, "| {camera} | {} | {method} | {} | {:.2} | {} | {} | {misses} | {} |", r.cond, r.k.map(|k| k.to_string()).unwrap_or_default(), r.auc, opt(r.median_m, 1e3, 1), opt(r.mean_m, 1e3, 1), opt(r.ms_per_frame, 1.0, 2))?;
        if with_speed {
            write!(md, " {} | {} |", opt(r.fps(), 1.0, 1), opt(r.nfe_per_frame.filter(|_| !r.paper), 1.0, 0))?;
        }
        writeln!(md)?;
    }
    writeln!(md)?;
    Ok(())
}

/// Frames where the pipeline's ADD is beyond 5 cm while the largest-R optimisation-only
/// baseline lands within 2 cm: the pipeline fell into a wrong minimum the baseline avoided.
fn wrong_minima(ours: &Row, base: &Row) -> usize {
    ours.adds.iter().zip(&base.adds).filter(|(o, b)| **b <= 0.02 && !(**o <= 0.05)).count()
}

fn write_report(cx: &Ctx, shipped: &LiftModels, plots: &[PathBuf; 2]) -> Result<()> {
    let a = cx.a;
    let mut md = String::new();
    writeln!(md, "# Lifting experiments: the paper's ablations on our data\n")?;
    writeln!(md, "Measured by `{}` (release build) on this machine ({} CPU threads); do not edit by hand. \
        Rows in *italics* quote the paper: they were measured on the paper's own real and simulated test sets with its own detector, not on ours, and are there for reference only.\n",
        command_line(), std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1))?;
    writeln!(md, "Test sets: `robokeygen synth-keypoints --camera CAM --frames {} --seq-len {} --seed SEED [--noise-px {}]` (seeds: xbox62 1001, rs70 2001, azure93 3001, train65 5001; +1 for the noisy sets; never used in training). \
        Unless a table varies it: single-frame, K = {}, {} DDIM steps, refinement on, all keypoints. ADD over the 7 DREAM keypoints, AUC@0.1 m as DREAM computes it (a perfect score is 99.99). \
        ms/frame: CPU wall time inside the lifter per frame (batches of 64 frames single-frame, one frame at a time online).\n",
        a.frames, a.seq_len, a.noise_px, a.k, a.steps)?;
    writeln!(md, "Weights:\n")?;
    let tl = &shipped.lift_cfg.training;
    writeln!(md, "- generation (shipped, random cameras): `{}` ({} steps, {:.0} s)", tl.command, tl.steps, tl.wall_s)?;
    for (label, dir, file) in [("regression", &a.regressor, "regress.json"), ("single camera, NCCS", &a.single_nccs, "lift.json"), ("single camera, raw pixels", &a.single_pixels, "lift.json")] {
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join(file)).with_context(|| format!("{}: cannot read", dir.join(file).display()))?)?;
        let t = &v["training"];
        writeln!(md, "- {label}: `{}` ({} steps, {:.0} s, final loss {:.4})", t["command"].as_str().unwrap_or("?"), t["steps"], t["wall_s"].as_f64().unwrap_or(f64::NAN), t["final_loss"].as_f64().unwrap_or(f64::NAN))?;
    }
    writeln!(md, "\nPlots: [AUC against K]({}), [ADD cumulative curves of Table A, rs70 noisy]({}).\n", plots[0].file_name().unwrap().to_string_lossy(), plots[1].file_name().unwrap().to_string_lossy())?;

    writeln!(md, "## A. Generation vs regression vs optimisation only\n")?;
    writeln!(md, "Regression: the Martinez et al. (2017) lifter (two residual blocks of 1024, batch norm, ReLU, dropout 0.5), trained on the same sampled data and corruption, same steps and batch as the shipped score network; the same angle network and fitting behind it. \
        Optimisation only: the refinement solver alone from R random starts (joints uniform in the limits, uniform random rotation, depth from the keypoints' image extent), lowest reprojection error kept.\n")?;
    table(&mut md, cx, "A", false)?;
    writeln!(md, "## B. NCCS: single-camera training (train65), exact 2D\n")?;
    table(&mut md, cx, "B", false)?;
    writeln!(md, "## C. Samplers (rs70, noisy 2D)\n")?;
    writeln!(md, "ODE: probability-flow ODE, Dormand-Prince 5(4), rtol {}, atol {}. NFE/frame counts network evaluations per candidate times K (online: including the frames re-lifted from noise). FPS: on this CPU.\n", a.ode_rtol, a.ode_atol)?;
    table(&mut md, cx, "C", true)?;
    writeln!(md, "## D. Candidates (rs70, noisy 2D)\n")?;
    table(&mut md, cx, "D", true)?;
    writeln!(md, "## E. Known joint angles (`robokeygen lift --joints-from-dataset`), noisy 2D\n")?;
    table(&mut md, cx, "E", false)?;

    writeln!(md, "## F. Where the paper's pipeline (no refinement) loses, rs70\n")?;
    writeln!(md, "The first {STAGE_FRAMES} frames of each rs70 set, single-frame DDIM, K = {}, {} steps; distances are means over all model points, ADD over the 7 DREAM keypoints. \
        The best candidate is chosen with the truth (an upper bound on any selection).\n", a.k, a.steps)?;
    stage_table(&mut md, cx)?;
    writeln!(md, "## Targets\n\n| target | measured | met |\n|---|---|---|")?;
    let check = |md: &mut String, t: String, m: String, ok: bool| writeln!(md, "| {t} | {m} | {} |", if ok { "yes" } else { "**no**" });
    let r_max = a.starts.iter().copied().max().unwrap_or(0);
    let r20 = if a.starts.contains(&20) { 20 } else { r_max };
    for cam in ["rs70", "azure93"] {
        if let (Some(g), Some(r)) = (cx.find("A", cam, true, GEN), cx.find("A", cam, true, REG)) {
            check(&mut md, format!("{cam}, noisy 2D: generation beats regression (+ refine) by >= 20 AUC"), format!("{:.2} vs {:.2}", g.auc, r.auc), g.auc >= r.auc + 20.0)?;
        }
        if let (Some(g), Some(r)) = (cx.find("A", cam, true, GEN_PAPER), cx.find("A", cam, true, REG_PAPER)) {
            check(&mut md, format!("{cam}, noisy 2D, paper pipeline: generation beats regression by >= 20 AUC"), format!("{:.2} vs {:.2}", g.auc, r.auc), g.auc >= r.auc + 20.0)?;
        }
        for noisy in [false, true] {
            let c = cx.cond_name(noisy);
            for ours in [GEN, GEN_RESCUE] {
                if let (Some(g), Some(o)) = (cx.find("A", cam, noisy, ours), cx.find("A", cam, noisy, &opt_name(r20))) {
                    let (gm, om) = (g.ms_per_frame.unwrap_or(f64::NAN), o.ms_per_frame.unwrap_or(f64::NAN));
                    check(&mut md, format!("{cam}, {c}, {ours}: AUC within 1 point of optimisation only (R = {r20}) or better"), format!("{:.2} vs {:.2}", g.auc, o.auc), g.auc >= o.auc - 1.0)?;
                    check(&mut md, format!("{cam}, {c}, {ours}: time <= 1/10 of optimisation only (R = {r20})"), format!("{gm:.2} vs {om:.2} ms/frame"), gm <= om / 10.0)?;
                }
                if let (Some(g), Some(o)) = (cx.find("A", cam, noisy, ours), cx.find("A", cam, noisy, &opt_name(r_max))) {
                    let w = wrong_minima(g, o);
                    check(&mut md, format!("{cam}, {c}, {ours}: no frame where it misses (> 5 cm) and R = {r_max} finds it (<= 2 cm)"), format!("{w} frames"), w == 0)?;
                }
            }
        }
    }
    for cam in ["xbox62", "rs70", "azure93"] {
        if let Some(r) = cx.find("B", cam, false, "NCCS + refine") {
            check(&mut md, format!("{cam}: NCCS single-camera model AUC >= 85"), format!("{:.2}", r.auc), r.auc >= 85.0)?;
        }
        if let Some(r) = cx.find("B", cam, false, "w/o NCCS (raw pixels), paper pipeline (no refine)") {
            writeln!(md, "| {cam}: without NCCS (report) | {:.2} (paper pipeline), {:.2} (+ refine) | report |", r.auc, cx.find("B", cam, false, "w/o NCCS (raw pixels) + refine").map(|r| r.auc).unwrap_or(f64::NAN))?;
        }
    }
    for online in ["DDIM, online", DDIM_ONLINE_2] {
        if let (Some(s), Some(o)) = (cx.find("C", "rs70", true, "DDIM, single-frame"), cx.find("C", "rs70", true, online)) {
            let (ns, no) = (s.nfe_per_frame.unwrap_or(f64::NAN), o.nfe_per_frame.unwrap_or(f64::NAN));
            check(&mut md, format!("{online}: AUC >= single-frame DDIM at NFE/frame <= 1/5 of it"), format!("AUC {:.2} vs {:.2}, NFE {no:.1} vs {ns:.1}", o.auc, s.auc), o.auc >= s.auc && no <= ns / 5.0)?;
        }
    }
    robokeygen::util::write_atomic(&a.out, md.as_bytes())?;
    let doc = json!({"command": command_line(), "frames": a.frames, "k": a.k, "steps": a.steps, "noise_px": a.noise_px, "rows": cx.rows.iter().map(|r| { let mut r = r.clone(); r.adds.clear(); r }).collect::<Vec<_>>(), "stages": cx.stages.iter().map(|(c, s)| json!({"cond": c, "errors": s})).collect::<Vec<_>>()});
    robokeygen::util::write_atomic(&a.out.with_extension("json"), (serde_json::to_string(&doc)? + "\n").as_bytes())?;
    eprintln!("wrote {}, its .json and {} plots", a.out.display(), plots.len());
    Ok(())
}
