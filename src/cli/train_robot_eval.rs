//! The figures `train-robot` ends with, and the robot's page: lifting from exact and from
//! noisy 2D (1.5 px per 640) beside the oracle floor of that noise, single-frame and online
//! with refinement, and images end to end beside the floor the detector leaves.

use super::experiments_estimate::{detector_floor, measure};
use super::RobotArgs;
use anyhow::Result;
use robokeygen::data::dream::LengthUnit;
use robokeygen::data::synth::CameraRig;
use robokeygen::data::synth_dream::{write_keypoint_dataset, KeypointSetSpec};
use robokeygen::estimate::run::EstimateMode;
use robokeygen::estimate::Estimator;
use robokeygen::eval::oracle::oracle_adds;
use robokeygen::eval::{evaluate, Summary};
use robokeygen::lift::run::{lift_dataset, DatasetRun};
use robokeygen::lift::{Backend, LiftModels, LiftOptions, Lifter, Mode};
use std::fmt::Write as _;
use std::path::Path;

/// One row of the page: what was measured and its AUC@0.1, median ADD (mm), frames and
/// frames without an answer.
pub struct Figure {
    pub set: String,
    pub method: String,
    pub auc: f64,
    pub median_mm: f64,
    pub frames: usize,
    pub failed: usize,
}

pub struct Figures {
    pub lifting: Vec<Figure>,
    pub images: Vec<Figure>,
    /// The camera and frames of every set, and the sets' seeds, for the page's header.
    pub sets: String,
}

impl Figures {
    pub fn json(&self) -> serde_json::Value {
        let rows = |v: &[Figure]| v.iter().map(|f| serde_json::json!({"set": f.set, "method": f.method, "auc": f.auc, "median_mm": f.median_mm, "frames": f.frames, "failed": f.failed})).collect::<Vec<_>>();
        serde_json::json!({"lifting": rows(&self.lifting), "images": rows(&self.images), "sets": self.sets})
    }
}

fn figure(set: &str, method: &str, s: &Summary) -> Figure {
    Figure { set: set.into(), method: method.into(), auc: s.auc, median_mm: s.median * 1e3, frames: s.frames, failed: s.misses }
}

/// The sampling seed of the exact or noisy lifting set of a run with `seed`.
fn lift_set_seed(seed: u64, noisy: bool) -> u64 {
    9100 + seed * 10 + noisy as u64
}

/// Lifting sets (exact, then noisy) and one rendered set, sampled into `dir` (kept, so a
/// resumed run scores the same frames), scored with the weights in `weights`. `robot` is the
/// robot `robot_args` load (the renderer is handed the arguments).
pub fn evaluate_weights(robot: robokeygen::robot::RobotModel, robot_args: &RobotArgs, weights: &Path, dir: &Path, camera: &str, frames: usize, seed: u64) -> Result<Figures> {
    let rig = CameraRig::from_camera_arg(camera)?;
    let models = LiftModels::load(weights, &robot)?;
    let all = vec![true; robot.keypoints.len()];
    let seq_len = frames.min(20);
    let mut lifting = Vec::new();
    for (noise_px, tag) in [(0.0, "exact 2D"), (1.5, "2D with 1.5 px of noise")] {
        let set_seed = lift_set_seed(seed, noise_px > 0.0);
        let set = dir.join(format!("{camera}-noise{noise_px}"));
        if !set.is_dir() {
            write_keypoint_dataset(&robot, &KeypointSetSpec { rig: &rig, camera_name: camera, frames, seq_len, seed: set_seed, noise_px }, &set, || {})?;
        }
        let floor = Summary::from_adds(&oracle_adds(&robot, &set, LengthUnit::M, &all)?);
        lifting.push(figure(tag, "oracle floor (refined from the truth)", &floor));
        for mode in [Mode::Single, Mode::Online] {
            let name = if mode == Mode::Single { "single-frame" } else { "online" };
            let lifter = Lifter::new(&robot, &models, LiftOptions { mode, ..LiftOptions::per_frame() })?;
            let out = dir.join(format!("{camera}-noise{noise_px}-{name}.jsonl"));
            let run = DatasetRun { dataset: &set, out: &out, units: LengthUnit::M, mask: &all, batch: 64, known_joints: false, output: Default::default() };
            lift_dataset(&lifter, &run, || {})?;
            let (s, _) = evaluate(&set, &out, LengthUnit::M, &robot.keypoints.metric_names)?;
            lifting.push(figure(tag, &format!("{name} + refine"), &s));
        }
    }
    let images_set = super::experiments_detect::ensure_rgb_test_set(dir, camera, 0, frames, frames.min(10), robokeygen::render::randomise::SceneMode::Frame, robot_args)?;
    let est = Estimator::for_robot(weights, robot, Backend::Cpu)?;
    let mut images = Vec::new();
    for (mode, name) in [(EstimateMode::Single, "single"), (EstimateMode::Online, "online")] {
        let r = measure(&est, &images_set, &dir.join(format!("estimate-{camera}-{name}.jsonl")), mode, camera, "cpu", None)?;
        images.push(Figure { set: "rendered images".into(), method: r.mode.into(), auc: r.auc, median_mm: r.median_mm, frames: r.frames, failed: r.failed });
    }
    let f = detector_floor(&est, &images_set, dir, camera)?;
    images.push(Figure { set: "rendered images".into(), method: "floor: online detections refined from the truth".into(), auc: f.auc, median_mm: f.median_mm, frames: f.frames, failed: f.failed });
    let sets = format!(
        "camera {camera}; lifting: `synth-keypoints --camera {camera} --frames {frames} --seq-len {seq_len} --seed S [--noise-px 1.5]` (seeds {} and {}); images: `synth --camera {camera} --frames {frames} --seq-len {} --scene frame --seed {}`",
        lift_set_seed(seed, false),
        lift_set_seed(seed, true),
        frames.min(10),
        super::experiments_detect::test_seed(0)
    );
    Ok(Figures { lifting, images, sets })
}

/// The robot's page. `stages`: (stage, size, planned CPU h, spent CPU h, command).
pub fn page(name: &str, command: &str, stages: &[[String; 5]], budget_cpu_s: f64, cpu_s: f64, f: &Figures, curves: &str) -> String {
    let mut md = String::new();
    let _ = writeln!(md, "# {name}: trained by `train-robot`\n");
    let _ = writeln!(md, "Written by `{command}`; do not edit by hand. {:.3} of a budget of {:.3} CPU hours, evaluation included.\n", cpu_s / 3600.0, budget_cpu_s / 3600.0);
    let _ = writeln!(md, "## Stages\n\nEach stage is sized by a probe of its cost here to its share of what was left; the commands are those its weights record.\n");
    let _ = writeln!(md, "| stage | size | planned CPU h | spent CPU h | command |\n|---|---|---|---|---|");
    for s in stages {
        let _ = writeln!(md, "| {} | {} | {} | {} | `{}` |", s[0], s[1], s[2], s[3], s[4]);
    }
    if !curves.is_empty() {
        let _ = writeln!(md, "\n## Learning curves\n\nValidation on fixed sets never trained on (the work folder's val-lift and val-frames), logged as the stages trained, drawn by `robokeygen plot-curve`.\n\n{curves}");
    }
    let _ = writeln!(md, "\n## Figures\n\nSets, never trained on: {}. AUC@0.1 m of ADD over the robot's metric keypoints; a frame without an answer counts as an infinite ADD.\n", f.sets);
    let _ = writeln!(md, "| input | method | frames | failed | AUC@0.1 | median mm |\n|---|---|---|---|---|---|");
    for r in f.lifting.iter().chain(&f.images) {
        let _ = writeln!(md, "| {} | {} | {} | {} | {:.2} | {:.1} |", r.set, r.method, r.frames, r.failed, r.auc, r.median_mm);
    }
    let _ = writeln!(md, "\nTargets (issue 38): from exact 2D with refinement AUC@0.1 >= 97; from noisy 2D within 2 of its own floor; from images reported with its floor.");
    md
}
