//! `train-robot`: every network a robot of one's own needs, from its robot.json (`robot
//! init`), by one command. Stage by stage, each a child process of this binary so that its
//! weights record its own command (the chain is in OUT/train-robot.json):
//!
//! 1. angles    `train-angles`  the joint-angle network
//! 2. lift      `train-lift`    the score network
//! 3. crops     `synth --crop`  the detector's training crops (meshes simplified to 20,000
//!    triangles, as the Panda's were)
//! 4. detector  `train-detector --backbone` pretrained features (MoveNet Lightning) with the
//!    robot's heatmaps as a new head
//! 5. evaluate  lifting from exact and noisy 2D beside their floors, and images end to end
//!    beside the detector's floor, written to the robot's page (docs/robots/NAME.md)
//!
//! The budget is CPU time: each training stage is sized by a short probe of its own cost on
//! this machine (a few steps, a few frames) to its share of what is left, so a stage that
//! costs more than planned is paid for by the later ones. Each stage's plan is written before
//! it runs: `--resume` skips the finished stages and goes on with the one a killed run left,
//! on the same plan.

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct TrainRobotArgs {
    /// The robot's folder (robot.json beside or naming its URDF), e.g. from `robot init`.
    pub robot: PathBuf,
    /// Resolve package://NAME/... as DIR/... (repeatable); ROS_PACKAGE_PATH is searched too.
    #[arg(long = "package", value_name = "NAME=DIR")]
    pub packages: Vec<String>,
    /// The weights folder: angles.*, lift.*, detector.* and train-robot.json.
    #[arg(long)]
    pub out: PathBuf,
    /// CPU hours for the whole run: probes, renders, training and evaluation.
    #[arg(long)]
    pub budget_cpu_h: f64,
    /// Go on from what an earlier run with the same --work-dir finished or left part-way.
    #[arg(long)]
    pub resume: bool,
    /// Stages' data, checkpoints and logs; default runs/train-robot/NAME.
    #[arg(long)]
    pub work_dir: Option<PathBuf>,
    /// The robot's page with the figures; default docs/robots/NAME.md.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Frames of each evaluation set (exact 2D, noisy 2D, rendered images).
    #[arg(long, default_value_t = 200)]
    pub eval_frames: usize,
    /// The camera of the evaluation sets (`synth --camera`).
    #[arg(long, default_value = "xbox62")]
    pub eval_camera: String,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The pretrained features the detector is trained on (DIR/NAME of a converted network).
    #[arg(long, value_name = "DIR/NAME")]
    pub backbone: Option<PathBuf>,
}

/// A training stage: its share of the training budget and what it runs.
struct Stage {
    name: &'static str,
    share: f64,
}

/// The training stages in order; shares of 90 % of the budget (the rest is for the
/// probes and the evaluation).
const STAGES: [Stage; 4] = [
    Stage { name: "angles", share: 0.10 },
    Stage { name: "lift", share: 0.40 },
    Stage { name: "crops", share: 0.10 },
    Stage { name: "detector", share: 0.40 },
];
const TRAINING_SHARE: f64 = 0.9;
/// Steps of a trainer's probe, and frames of the renderer's.
const PROBE_STEPS: usize = 6;
const PROBE_FRAMES: usize = 8;
const MIN_STEPS: usize = 10;
/// The fixed validation sets the learning curves are measured on (in the work folder):
/// keypoint sequences of random cameras for the score network, rendered frames for the
/// detector; fixed seeds, never trained on.
const VAL_LIFT: &str = "val-lift";
const VAL_FRAMES: &str = "val-frames";
const VAL_LIFT_FRAMES: usize = 100;
const MIN_FRAMES: usize = 32;

/// What the run knows of itself between processes (WORK/train-robot.state.json).
#[derive(serde::Serialize, serde::Deserialize, Default)]
struct State {
    budget_cpu_s: f64,
    /// CPU seconds of the probes and stages so far (every process of the run).
    spent_cpu_s: f64,
    stages: Vec<StageRecord>,
}

#[derive(serde::Serialize, serde::Deserialize, Clone)]
struct StageRecord {
    name: String,
    /// Steps (trainers) or frames (crops) it was sized to.
    size: usize,
    /// The CPU seconds it was given, and the probe's cost per step or frame behind its size.
    planned_cpu_s: f64,
    cost_per_unit_cpu_s: f64,
    command: String,
    cpu_s: f64,
    done: bool,
}

pub fn train_robot(a: TrainRobotArgs) -> Result<()> {
    if !(a.budget_cpu_h > 0.0 && a.budget_cpu_h.is_finite()) {
        bail!("train-robot: --budget-cpu-h {}: expected a positive number of CPU hours", a.budget_cpu_h);
    }
    if a.eval_frames < 2 {
        bail!("train-robot: --eval-frames {}: expected at least 2", a.eval_frames);
    }
    let robot_args = super::RobotArgs { robot: Some(a.robot.clone()), packages: a.packages.clone() };
    let robot = robot_args.load().with_context(|| format!("train-robot: the robot in {}", a.robot.display()))?;
    let name = a.robot.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "robot".into());
    let work = a.work_dir.clone().unwrap_or_else(|| PathBuf::from("runs/train-robot").join(&name));
    let state_path = work.join("train-robot.state.json");
    let mut state = if state_path.exists() {
        if !a.resume {
            bail!("{}: an earlier run is here; pass --resume to go on from it, or remove {} to start again", state_path.display(), work.display());
        }
        read_state(&state_path)?
    } else {
        State { budget_cpu_s: a.budget_cpu_h * 3600.0, ..State::default() }
    };
    std::fs::create_dir_all(&work).with_context(|| format!("cannot create {}", work.display()))?;
    let backbone = a.backbone.clone().unwrap_or_else(|| robokeygen::util::data_root().join("weights/movenet/movenet-lightning-features"));
    let bar = whole_run_bar(&state);
    let ctx = Ctx { a: &a, work: &work, backbone: &backbone };
    if !state.stages.iter().any(|s| s.name == "angles") {
        // the validation sets (cheap; rendered again only when missing), their CPU counted
        let cpu = bar.suspend(|| ctx.validation_sets())?;
        state.spent_cpu_s += cpu;
        write_state(&state_path, &state)?;
    }
    for (i, stage) in STAGES.iter().enumerate() {
        if state.stages.iter().any(|s| s.name == stage.name && s.done) {
            continue;
        }
        let planned = match state.stages.iter().find(|s| s.name == stage.name) {
            Some(rec) => rec.clone(),
            None => {
                let left: f64 = STAGES[i..].iter().map(|s| s.share).sum();
                let give = (TRAINING_SHARE * state.budget_cpu_s - state.spent_cpu_s).max(0.0) * stage.share / left;
                bar.println(format!("train-robot: {}: probing its cost", stage.name));
                let (cost, probe_cpu) = bar.suspend(|| ctx.probe(stage.name))?;
                state.spent_cpu_s += probe_cpu;
                let min = if stage.name == "crops" { MIN_FRAMES } else { MIN_STEPS };
                let size = ((give / cost.max(1e-6)) as usize).max(min);
                let size = if stage.name == "crops" { size.next_multiple_of(2) } else { size };
                let rec = StageRecord { name: stage.name.into(), size, planned_cpu_s: give, cost_per_unit_cpu_s: cost, command: format!("robokeygen {}", ctx.words(stage.name, size, false).join(" ")), cpu_s: 0.0, done: false };
                state.stages.push(rec.clone());
                write_state(&state_path, &state)?;
                rec
            }
        };
        // a stage a killed run began goes on from its checkpoints
        let resuming = trainer_cpu_s(&work, stage.name).is_some();
        bar.println(format!("train-robot: stage {}/{} {}: {} {} (planned {:.3} CPU h)", i + 1, STAGES.len(), stage.name, planned.size, unit(stage.name), planned.planned_cpu_s / 3600.0));
        let cpu = bar.suspend(|| run_child(&ctx.words(stage.name, planned.size, resuming)))?;
        let cpu = trainer_cpu_s(&work, stage.name).map_or(cpu, |t| t.max(cpu));
        // a stage is counted once, when it finishes (finished stages are skipped above)
        let rec = state.stages.iter_mut().find(|s| s.name == stage.name).expect("planned above");
        state.spent_cpu_s += cpu;
        rec.cpu_s = cpu;
        rec.done = true;
        write_state(&state_path, &state)?;
        bar.set_position(state.spent_cpu_s as u64);
    }
    bar.println("train-robot: evaluating");
    let c0 = robokeygen::cpu::process_cpu_seconds().unwrap_or(0.0);
    collect_weights(&work, &a.out, &state)?;
    let figures = bar.suspend(|| super::train_robot_eval::evaluate_weights(robot, &robot_args, &a.out, &work.join("eval"), &a.eval_camera, a.eval_frames, a.seed))?;
    let eval_cpu = robokeygen::cpu::process_cpu_seconds().unwrap_or(0.0) - c0;
    bar.finish_and_clear();
    let total = state.spent_cpu_s + eval_cpu;
    let report = a.report.clone().unwrap_or_else(|| PathBuf::from("docs/robots").join(format!("{name}.md")));
    let report_dir = report.parent().filter(|d| !d.as_os_str().is_empty()).map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from("."));
    std::fs::create_dir_all(&report_dir).with_context(|| format!("cannot create {}", report_dir.display()))?;
    let curves = bar.suspend(|| learning_curves(&work, &report_dir, &name))?;
    let md = super::train_robot_eval::page(&name, &super::command_line(), &state_rows(&state), state.budget_cpu_s, total, &figures, &curves);
    robokeygen::util::write_atomic(&report, md.as_bytes())?;
    let record = serde_json::json!({
        "kind": "train-robot",
        "robot": a.robot.display().to_string(),
        "command": super::command_line(),
        "budget_cpu_s": state.budget_cpu_s,
        "cpu_s": total,
        "stages": state.stages.iter().map(|s| serde_json::json!({"stage": s.name, "command": s.command, "size": s.size, "planned_cpu_s": s.planned_cpu_s, "cost_per_unit_cpu_s": s.cost_per_unit_cpu_s, "cpu_s": s.cpu_s})).collect::<Vec<_>>(),
        "evaluation": figures.json(),
        "report": report.display().to_string(),
    });
    robokeygen::util::write_atomic(&a.out.join("train-robot.json"), serde_json::to_string_pretty(&record)?.as_bytes())?;
    outln!("train-robot: {:.3} of {:.3} CPU hours -> {} (figures: {})", total / 3600.0, state.budget_cpu_s / 3600.0, a.out.display(), report.display());
    Ok(())
}

/// What the stages' words are made of.
struct Ctx<'a> {
    a: &'a TrainRobotArgs,
    work: &'a Path,
    backbone: &'a Path,
}

impl Ctx<'_> {
    fn robot_words(&self) -> Vec<String> {
        let mut w = vec!["--robot".to_string(), path_str(&self.a.robot)];
        for p in &self.a.packages {
            w.extend(["--package".to_string(), p.clone()]);
        }
        w
    }

    /// The stage's command line (without the binary) at `size` steps or frames, into the
    /// stage's folders under the work folder.
    fn words(&self, stage: &str, size: usize, resume: bool) -> Vec<String> {
        self.words_into(stage, size, resume, &self.work.join(stage), &self.work.join(format!("{stage}-run")), true)
    }

    /// The stage's words into `out` (weights or frames) and `run` (checkpoints and logs);
    /// `validate`: with the learning curve's validation (a probe goes without).
    fn words_into(&self, stage: &str, size: usize, resume: bool, out: &Path, run: &Path, validate: bool) -> Vec<String> {
        let seed = self.a.seed;
        let s = |v: &dyn std::fmt::Display| v.to_string();
        let mut w: Vec<String> = match stage {
            "angles" => vec![s(&"train-angles"), s(&"--steps"), s(&size), s(&"--seed"), s(&seed)],
            "lift" => {
                let mut w = vec![s(&"train-lift"), s(&"--steps"), s(&size), s(&"--seed"), s(&seed)];
                if validate {
                    w.extend([s(&"--val-data"), path_str(&self.work.join(VAL_LIFT)), s(&"--val-angles"), path_str(&self.work.join("angles")), s(&"--val-every"), s(&(size / 5).max(1))]);
                }
                w
            }
            "crops" => {
                let mut w = vec![s(&"synth"), s(&"--camera"), s(&"random"), s(&"--crop"), s(&192), s(&"--frames"), s(&size), s(&"--seq-len"), s(&2), s(&"--scene"), s(&"frame"), s(&"--triangles"), s(&20000)];
                w.extend([s(&"--seed"), s(&(500 + seed)), s(&"--out"), path_str(out), s(&"--resume")]);
                w.extend(self.robot_words());
                return w;
            }
            "detector" => {
                let mut w = vec![
                    s(&"train-detector"), s(&"--data"), path_str(&self.work.join("crops")), s(&"--backbone"), path_str(self.backbone), s(&"--input"), s(&192),
                    s(&"--heat-sigma"), s(&1.0), s(&"--peak-weight"), s(&10), s(&"--coord-weight"), s(&0.5), s(&"--zoom-out"), s(&0.25),
                    s(&"--steps"), s(&size), s(&"--batch"), s(&16), s(&"--lr"), s(&5e-4), s(&"--seed"), s(&seed),
                ];
                if validate {
                    w.extend([s(&"--val-data"), path_str(&self.work.join(VAL_FRAMES)), s(&"--val-every"), s(&(size / 4).max(1))]);
                }
                w
            }
            other => unreachable!("no stage {other}"),
        };
        w.extend([s(&"--out"), path_str(out), s(&"--work-dir"), path_str(run), s(&"--ckpt-every"), s(&(size / 10).max(1))]);
        if resume {
            w.push(s(&"--resume"));
        }
        w.extend(self.robot_words());
        w
    }

    /// Renders the fixed validation sets where they are missing; their CPU seconds.
    fn validation_sets(&self) -> Result<f64> {
        let mut cpu = 0.0;
        let lift = self.work.join(VAL_LIFT);
        if !lift.is_dir() {
            let mut w: Vec<String> = ["synth-keypoints", "--camera", "random", "--frames"].map(String::from).to_vec();
            w.extend([VAL_LIFT_FRAMES.to_string(), "--seq-len".into(), "20".into(), "--seed".into(), (8400 + self.a.seed).to_string(), "--out".into(), path_str(&lift)]);
            w.extend(self.robot_words());
            cpu += run_child(&w)?;
        }
        let frames = self.a.eval_frames.min(40);
        let mut w: Vec<String> = ["synth", "--camera", "random", "--frames"].map(String::from).to_vec();
        w.extend([frames.to_string(), "--seq-len".into(), frames.min(10).to_string(), "--scene".into(), "frame".into(), "--triangles".into(), "20000".into()]);
        w.extend(["--seed".into(), (8500 + self.a.seed).to_string(), "--out".into(), path_str(&self.work.join(VAL_FRAMES)), "--resume".into()]);
        w.extend(self.robot_words());
        cpu += run_child(&w)?;
        Ok(cpu)
    }

    /// CPU seconds one step (or one rendered frame) of `stage` costs here, and the probe's
    /// own CPU seconds. A trainer's step cost is its log's wall time per step after the
    /// first, times the probe's CPU over wall time; a frame's is the probe's CPU per frame.
    fn probe(&self, stage: &str) -> Result<(f64, f64)> {
        let dir = self.work.join(format!("probe-{stage}"));
        if dir.exists() {
            std::fs::remove_dir_all(&dir).with_context(|| format!("cannot clear {}", dir.display()))?;
        }
        let size = if stage == "crops" { PROBE_FRAMES } else { PROBE_STEPS };
        let t0 = std::time::Instant::now();
        let cpu = run_child(&self.words_into(stage, size, false, &dir.join("out"), &dir, false))?;
        if stage == "crops" {
            return Ok((cpu / size as f64, cpu));
        }
        let wall = t0.elapsed().as_secs_f64().max(1e-9);
        let walls = log_walls(&dir.join(format!("{stage}.log.jsonl")))?;
        let per_step = match (walls.get(1), walls.last()) {
            (Some(first), Some(last)) if walls.len() > 2 => (last - first) / (walls.len() - 2) as f64,
            _ => wall / size as f64,
        };
        Ok((per_step * (cpu / wall).max(1.0), cpu))
    }
}

/// The validation curves of the score network (no-refine AUC on the keypoint set) and of
/// the detector (single-frame median px on the rendered frames) against CPU hours, drawn
/// beside the page as NAME-lift.png and NAME-detector.png by `plot-curve`; the page's text
/// for them (each image and plot-curve's table of its first, best and last points).
fn learning_curves(work: &Path, report_dir: &Path, name: &str) -> Result<String> {
    let mut md = String::new();
    for (net, y, what) in [("lift", "auc_norefine", "score network: AUC@0.1 without refinement on the validation keypoints"), ("detector", "median_px", "detector: single-frame median px per 640 on the validation frames")] {
        let log = work.join(format!("{net}-run")).join(format!("{net}.val.jsonl"));
        if !log.is_file() {
            continue;
        }
        let png = format!("{name}-{net}.png");
        let summary = work.join(format!("{net}-curve.md"));
        run_child(&["plot-curve".into(), path_str(&log), "--y".into(), y.into(), "--label".into(), net.into(), "--title".into(), what.into(), "--out".into(), path_str(&report_dir.join(&png)), "--summary".into(), path_str(&summary)])?;
        let table = std::fs::read_to_string(&summary).with_context(|| format!("cannot read {}", summary.display()))?;
        // the table without plot-curve's own first line (the page names the command once)
        let table: String = table.lines().skip_while(|l| !l.starts_with('|')).map(|l| format!("{l}\n")).collect();
        md.push_str(&format!("{what}:\n\n![{net}]({png})\n\n{table}\n"));
    }
    Ok(md)
}

/// The wall_s of a trainer's log lines, in step order.
fn log_walls(log: &Path) -> Result<Vec<f64>> {
    let text = std::fs::read_to_string(log).with_context(|| format!("cannot read the probe's log {}", log.display()))?;
    Ok(text.lines().filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok()?["wall_s"].as_f64()).collect())
}

/// Runs this binary with `words`, its output shown as it comes; the child's CPU seconds.
fn run_child(words: &[String]) -> Result<f64> {
    let exe = std::env::current_exe().context("train-robot: cannot find its own binary")?;
    let c0 = robokeygen::cpu::children_cpu_seconds().unwrap_or(0.0);
    let status = std::process::Command::new(&exe).args(words).status().with_context(|| format!("cannot run {}", exe.display()))?;
    if !status.success() {
        bail!("train-robot: `robokeygen {}` failed ({status})", words.join(" "));
    }
    Ok(robokeygen::cpu::children_cpu_seconds().unwrap_or(0.0) - c0)
}

/// A trainer stage's own count of its CPU seconds (its checkpoint's), which covers the part
/// a killed run did before it was resumed; None for the renderer or before a checkpoint.
fn trainer_cpu_s(work: &Path, stage: &str) -> Option<f64> {
    robokeygen::train::checkpoint_cpu_s(&work.join(format!("{stage}-run")), stage)
}

/// What a stage's size counts.
fn unit(stage: &str) -> &'static str {
    if stage == "crops" { "frames" } else { "steps" }
}

/// The three networks into `out`, each with its own record (the stage's command).
fn collect_weights(work: &Path, out: &Path, state: &State) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    for net in ["angles", "lift", "detector"] {
        if !state.stages.iter().any(|s| s.name == net && s.done) {
            bail!("train-robot: stage {net} has not finished (run again with --resume)");
        }
        for ext in ["json", "safetensors"] {
            let from = work.join(net).join(format!("{net}.{ext}"));
            let to = out.join(format!("{net}.{ext}"));
            let bytes = std::fs::read(&from).with_context(|| format!("cannot read {}", from.display()))?;
            robokeygen::util::write_atomic(&to, &bytes)?;
        }
    }
    Ok(())
}

fn whole_run_bar(state: &State) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(state.budget_cpu_s.max(1.0) as u64);
    bar.set_style(indicatif::ProgressStyle::with_template("train-robot [{elapsed_precise}] {wide_bar} {percent}% of the CPU budget (eta {eta})").expect("template"));
    bar.set_position(state.spent_cpu_s as u64);
    bar
}

/// (stage, size, unit, planned CPU h, spent CPU h, command) for the page.
fn state_rows(state: &State) -> Vec<[String; 5]> {
    state
        .stages
        .iter()
        .map(|s| [s.name.clone(), format!("{} {}", s.size, unit(&s.name)), format!("{:.3}", s.planned_cpu_s / 3600.0), format!("{:.3}", s.cpu_s / 3600.0), s.command.clone()])
        .collect()
}

fn read_state(p: &Path) -> Result<State> {
    let text = std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: not a train-robot state (fields budget_cpu_s, spent_cpu_s, stages)", p.display()))
}

fn write_state(p: &Path, s: &State) -> Result<()> {
    robokeygen::util::write_atomic(p, serde_json::to_string_pretty(s)?.as_bytes())
}

fn path_str(p: &Path) -> String {
    p.display().to_string()
}
