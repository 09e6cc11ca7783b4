//! `adapt`: the detector and the segmentation stage fine-tuned on a user's own video, with
//! the joints known while it was filmed. Each round: detect the video's first frames
//! online and fit one camera pose to them (`calibrate --static`), label those frames by
//! forward kinematics through that pose (`data::pseudo`), and fine-tune both networks on
//! the labels; the next round detects with the new weights, so the pose and the labels
//! improve together. The held-out last share of the video is never read.

use super::calibrate::{calibrate, CalibrateArgs, VideoArgs};
use super::RobotArgs;
use anyhow::{bail, Context, Result};
use clap::{Args, FromArgMatches};
use robokeygen::data::pseudo::{write_pseudo_sets, Labels, PseudoSpec};
use robokeygen::render::dataset::CropSpec;
use std::path::{Path, PathBuf};

/// CPU seconds one batch-16 step takes at 192 px on this project's 2-core AVX2 machines
/// (runs d2 and s6 of docs/design-detect.md and docs/design-segment.md): what turns
/// `--budget-cpu-min` into steps in the first round; later rounds use the cost measured in
/// the rounds before. The CPU time actually spent is recorded.
const DETECTOR_CPU_S_PER_STEP: f64 = 3.4;
const SEGMENTER_CPU_S_PER_STEP: f64 = 1.3;

#[derive(clap::Args, Debug)]
pub struct AdaptArgs {
    /// The video: a DREAM folder in time order whose frames hold the joints (`sim_state`).
    pub video: PathBuf,
    /// The adapted weights folder (every network of --weights, the detector and the
    /// segmentation stage replaced, and adapt.json).
    #[arg(long)]
    pub out: PathBuf,
    /// The weights to start from; default: the shipped Panda's.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    #[command(flatten)]
    pub frames: VideoArgs,
    /// CPU minutes of training over all rounds (the networks' steps are sized by it).
    #[arg(long, default_value_t = 60.0)]
    pub budget_cpu_min: f64,
    /// Rounds of calibrate, label, fine-tune.
    #[arg(long, default_value_t = 2)]
    pub rounds: usize,
    /// Share of each round's budget that goes to the segmentation stage.
    #[arg(long, default_value_t = 0.3)]
    pub segmenter_share: f64,
    /// Crops of each labelled frame per round (each a new random box).
    #[arg(long, default_value_t = 16)]
    pub variants: usize,
    #[arg(long, default_value_t = 1e-4)]
    pub lr: f64,
    /// Rendered crop folders (`synth --crop 160`) the detector also trains on, so that it
    /// keeps what renders taught it (poses, distances and cuts the video's first frames do
    /// not show) instead of learning the labelled frames by heart.
    #[arg(long)]
    pub mix_crops: Vec<PathBuf>,
    /// Rendered whole-frame folders with masks (`synth`) the segmentation stage also trains on.
    #[arg(long)]
    pub mix_frames: Vec<PathBuf>,
    /// With --mix-crops / --mix-frames: the share of training samples drawn from the video's
    /// labelled frames (their folder is repeated to reach it).
    #[arg(long, default_value_t = 0.5)]
    pub real_share: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Rounds' calibrations, labels, checkpoints and weights; default: OUT with `.work` added.
    #[arg(long)]
    pub work_dir: Option<PathBuf>,
    /// Go on from what the work folder holds (a finished round is not run again, a round's
    /// training goes on from its checkpoint).
    #[arg(long)]
    pub resume: bool,
    /// Without joints (`--joints none`): frames whose answer reprojects within this (RMS,
    /// pixels per 640 px of width) are labelled by it...
    #[arg(long, default_value_t = 3.0)]
    pub max_residual_px: f64,
    /// ...and whose lifted samples agree within this (metres).
    #[arg(long, default_value_t = 0.05)]
    pub max_spread_m: f64,
    #[arg(long, value_enum, default_value = "auto")]
    pub backend: robokeygen::lift::Backend,
    #[command(flatten)]
    pub robot: RobotArgs,
}

/// A trainer's own arguments from a command line, so that each round's training is exactly
/// what `robokeygen train-detector` / `train-segmenter` with those words would do.
fn parse_args<T: Args + FromArgMatches>(name: &'static str, words: &[String]) -> Result<T> {
    let cmd = T::augment_args(clap::Command::new(name));
    let m = cmd.try_get_matches_from(std::iter::once(name.to_string()).chain(words.iter().cloned())).with_context(|| format!("adapt: the {name} arguments"))?;
    Ok(T::from_arg_matches(&m)?)
}

fn words(items: &[&dyn std::fmt::Display]) -> Vec<String> {
    items.iter().map(|w| w.to_string()).collect()
}

fn path_str(p: &Path) -> String {
    p.display().to_string()
}

pub fn adapt(a: AdaptArgs) -> Result<()> {
    a.frames.check("adapt")?;
    if a.rounds == 0 || a.budget_cpu_min <= 0.0 || !(0.0..=1.0).contains(&a.segmenter_share) {
        bail!("adapt: --rounds must be at least 1, --budget-cpu-min above 0 and --segmenter-share in [0, 1]");
    }
    if a.out.join("adapt.json").exists() && !a.resume {
        bail!("{}: already holds adapted weights (adapt.json); choose another --out", a.out.display());
    }
    let robot = a.robot.load()?;
    // `none`: no joint readings; the pipeline's own well-fitted answers label the frames
    let joints = if a.frames.joints == "none" { None } else { Some(robokeygen::data::joint_log::JointSource::parse(&a.frames.joints, &robot)?) };
    let start = a.weights.clone().unwrap_or_else(robokeygen::lift::builtin_weights_dir);
    let work = a.work_dir.clone().unwrap_or_else(|| PathBuf::from(format!("{}.work", a.out.display())));
    if work.exists() && !a.resume {
        bail!("{}: a work folder is here; pass --resume to go on from it, or remove it", work.display());
    }
    let total = robokeygen::data::dream::scan_dataset(&a.video)?.len();
    let used = ((total as f64) * (1.0 - a.frames.holdout)).round() as usize;
    if used < 2 {
        bail!("{}: {total} frame(s), {used} to adapt on after --holdout {}; adapt needs at least 2", a.video.display(), a.frames.holdout);
    }
    // the video cut to the frames adaptation may see: the held-out ones are never read
    let seen = work.join("video");
    link_frames(&a.video, 0..used, &seen)?;
    let renderer = robokeygen::render::Renderer::new(&robot)?;
    let cpu0 = robokeygen::cpu::process_cpu_seconds().unwrap_or(0.0);
    let t0 = std::time::Instant::now();
    // The budget counts the whole run's CPU time (calibrations and labels too). Each round's
    // training gets an equal share of what is left, less a tenth kept for the rounds' labels
    // and the last calibration; steps are sized by each network's CPU time per step, as
    // measured in the rounds before (the constants above until then).
    let budget_s = a.budget_cpu_min * 60.0;
    let mut cost = [SEGMENTER_CPU_S_PER_STEP, DETECTOR_CPU_S_PER_STEP];
    // this process's CPU seconds, and those of the run's earlier processes (--resume), read
    // from the last round they finished
    let here = || robokeygen::cpu::process_cpu_seconds().map_or(0.0, |c| c - cpu0);
    let mut before = 0.0;
    // training CPU time of killed processes that this one resumed (their trainers count it)
    let mut unseen = 0.0;
    let mut current = start.clone();
    let mut rounds = Vec::new();
    for r in 0..a.rounds {
        let dir = work.join(format!("round{r}"));
        let weights = dir.join("weights");
        let calib = dir.join("calib.json");
        let labels = dir.join("labels");
        if !labels.join("done").exists() {
            let source = match &joints {
                Some(j) => {
                    if !calib.exists() {
                        calibrate_with(&a, &seen, &current, &calib, 0)?;
                    }
                    Labels::Static { pose: read_pose(&calib)?, joints: j.clone() }
                }
                None => Labels::PerFrame(own_answers(&a, &seen, &current, &dir.join("estimate.jsonl"))?),
            };
            let spec = PseudoSpec { labels: source, frames: used, crop: CropSpec::detector_default(), variants: a.variants, clip: 4, seed: a.seed.wrapping_add(r as u64) };
            let rep = write_pseudo_sets(&robot, &renderer, &seen, &spec, &labels)?;
            for (name, e) in &rep.failed {
                outln!("adapt: {name}: left out: {e}");
            }
            outln!("adapt: round {r}: {} frames labelled, {} crops -> {}", rep.frames.len(), rep.crops, labels.display());
            robokeygen::util::write_atomic(&labels.join("done"), serde_json::to_string_pretty(&serde_json::json!({"frames": rep.frames, "crops": rep.crops, "failed": rep.failed}))?.as_bytes())?;
        }
        let trained = dir.join("trained.json");
        let resumed = trained.exists();
        if !resumed {
            copy_weights(&current, &weights)?;
            let has_segmenter = a.segmenter_share > 0.0 && current.join("segmenter.json").exists();
            // the round's plan is kept before it trains, so that a round killed part-way
            // resumes on the same schedule rather than one resized from what is left
            let plan = dir.join("plan.json");
            let steps: [usize; 2] = if plan.exists() {
                serde_json::from_value(read_json(&plan)?["steps"].clone()).with_context(|| format!("{}: field \"steps\": expected two step counts", plan.display()))?
            } else {
                let share = 0.9 * (budget_s - before - here()).max(0.0) / (a.rounds - r) as f64;
                let seg_share = if has_segmenter { a.segmenter_share } else { 0.0 };
                let steps = [((share * seg_share / cost[0]) as usize).max(1), ((share * (1.0 - seg_share) / cost[1]) as usize).max(1)];
                robokeygen::util::write_atomic(&plan, serde_json::to_string_pretty(&serde_json::json!({"steps": steps, "share_cpu_s": share}))?.as_bytes())?;
                steps
            };
            // the commands this round ran and what each cost, kept beside its weights
            let mut ran = Vec::new();
            for (i, net) in ["segmenter", "detector"].into_iter().enumerate() {
                if i == 0 && !has_segmenter {
                    continue;
                }
                let w = if i == 0 { segmenter_words(&current, &labels, &dir, &weights, steps[0], &a)? } else { detector_words(&current, &labels, &dir, &weights, steps[1], &a)? };
                outln!("adapt: round {r}: robokeygen train-{net} {}", w.join(" "));
                let c0 = here();
                if i == 0 {
                    super::segment::train_segmenter(parse_args("train-segmenter", &w)?)?;
                } else {
                    super::detect::train_detector(parse_args("train-detector", &w)?)?;
                }
                // the trainer's own count covers the part a killed process ran before --resume
                let here_s = here() - c0;
                let cpu_s = trainer_cpu_s(&dir, net).unwrap_or(here_s).max(here_s);
                unseen += cpu_s - here_s;
                cost[i] = (cpu_s / steps[i] as f64).max(1e-3);
                ran.push(serde_json::json!({"network": net, "command": format!("robokeygen train-{net} {}", w.join(" ")), "steps": steps[i], "cpu_s": cpu_s, "cpu_s_per_step": cost[i]}));
            }
            let rec = serde_json::json!({"training": ran, "run_cpu_s": before + unseen + here()});
            robokeygen::util::write_atomic(&trained, serde_json::to_string_pretty(&rec)?.as_bytes())?;
        }
        let rec = read_json(&trained)?;
        if resumed {
            // a round an earlier process finished: its costs, and the run's CPU time then
            let mut added = 0.0;
            for t in rec["training"].as_array().into_iter().flatten() {
                let net = t["network"].as_str().unwrap_or("");
                let i = (net == "detector") as usize;
                cost[i] = t["cpu_s_per_step"].as_f64().unwrap_or(cost[i]);
                // a record from before the trainers' own counts were read: take them now
                if let (Some(total), Some(recorded), Some(n)) = (trainer_cpu_s(&dir, net), t["cpu_s"].as_f64(), t["steps"].as_f64()) {
                    if total > recorded {
                        added += total - recorded;
                        cost[i] = total / n.max(1.0);
                    }
                }
            }
            before = (rec["run_cpu_s"].as_f64().unwrap_or(0.0) + added - unseen - here()).max(0.0);
        }
        let calibration = if calib.exists() { read_json(&calib)? } else { serde_json::Value::Null };
        rounds.push(serde_json::json!({"round": r, "calibration": calibration, "weights": path_str(&weights), "training": rec["training"]}));
        current = weights;
    }
    // the last calibration, with the adapted weights and its uncertainty
    let final_calib = work.join("calib.json");
    if joints.is_some() && !final_calib.exists() {
        calibrate_with(&a, &seen, &current, &final_calib, 50)?;
    }
    let fin = if final_calib.exists() { read_json(&final_calib)? } else { serde_json::Value::Null };
    copy_weights(&current, &a.out)?;
    let frames: Vec<String> = robokeygen::data::dream::scan_dataset(&seen)?.frames().map(|(_, f)| f.name.clone()).collect();
    let record = serde_json::json!({
        "kind": "adapted weights",
        "video": path_str(&a.video),
        "video_name": a.video.file_name().map(|n| n.to_string_lossy().into_owned()),
        "frames_used": frames,
        "frames_held_out": total - used,
        "started_from": path_str(&start),
        "command": super::command_line(),
        "rounds": rounds,
        "calibration": fin,
        "budget_cpu_s": budget_s,
        "cpu_s": before + here(),
        "wall_s": t0.elapsed().as_secs_f64(),
        "note": "cpu_s: the whole run's CPU time, earlier processes of a resumed run included; wall_s: this process only",
    });
    robokeygen::util::write_atomic(&a.out.join("adapt.json"), serde_json::to_string_pretty(&record)?.as_bytes())?;
    outln!("adapt: {} rounds, {} frames of {total} used -> {}", a.rounds, used, a.out.display());
    if let Some(v) = fin.get("vs_dataset_pose").filter(|v| !v.is_null()) {
        outln!("adapt: the last calibration against the dataset's own pose: {:.4} m, {:.3} deg", v["translation_m"].as_f64().unwrap_or(f64::NAN), v["rotation_deg"].as_f64().unwrap_or(f64::NAN));
    }
    Ok(())
}

/// Without joints: the online pipeline's answers for the video's frames (`estimate`, into
/// `out`), kept where they reproject within --max-residual-px and their samples agree
/// within --max-spread-m; the rest are not labelled.
fn own_answers(a: &AdaptArgs, video: &Path, weights: &Path, out: &Path) -> Result<std::collections::HashMap<String, (glam::DAffine3, Vec<f64>)>> {
    use robokeygen::estimate::run::{estimate_dataset, EstimateMode, EstimateRun};
    let robot_dir = a.robot.robot.clone().unwrap_or_else(robokeygen::robot::RobotModel::builtin_panda_dir);
    let est = robokeygen::estimate::Estimator::load(weights, &robot_dir, a.backend)?;
    let run = EstimateRun { input: video, camera: None, out, mode: EstimateMode::Online, overlay: None, units: robokeygen::data::dream::LengthUnit::M, output: Default::default() };
    estimate_dataset(&est, &run, || {})?;
    let width = robokeygen::data::dream::scan_dataset(video)?.sequences.first().map_or(640, |s| s.intrinsics.width);
    let limit = a.max_residual_px * width as f64 / 640.0;
    let mut kept = std::collections::HashMap::new();
    let lines = robokeygen::data::preds::read_predictions(out)?;
    for p in &lines {
        let good = p.residual_px.is_some_and(|r| r <= limit) && p.spread_m.is_none_or(|s| s <= a.max_spread_m);
        if let (true, Some(st)) = (good, robokeygen::lift::TrackState::from_line(&est.robot, p)) {
            kept.insert(p.frame.clone(), (st.pose, st.q));
        }
    }
    outln!("adapt: {} of {} frames fitted within {} px per 640 and {} m of spread: their answers are the labels", kept.len(), lines.len(), a.max_residual_px, a.max_spread_m);
    if kept.is_empty() {
        bail!("{}: the pipeline fitted no frame within --max-residual-px {} and --max-spread-m {}; nothing to adapt on without joints", video.display(), a.max_residual_px, a.max_spread_m);
    }
    Ok(kept)
}

/// `calibrate VIDEO --weights W --static --out OUT` on the frames adaptation may see.
fn calibrate_with(a: &AdaptArgs, video: &Path, weights: &Path, out: &Path, bootstrap: usize) -> Result<()> {
    std::fs::create_dir_all(out.parent().unwrap_or(Path::new("."))).with_context(|| format!("{}: cannot create its folder", out.display()))?;
    let detections = PathBuf::from(format!("{}.detections", out.display()));
    if detections.exists() {
        // an interrupted round's detections: made again
        std::fs::remove_dir_all(&detections).with_context(|| format!("{}: cannot remove", detections.display()))?;
    }
    calibrate(CalibrateArgs {
        dataset: video.to_path_buf(),
        weights: Some(weights.to_path_buf()),
        backend: a.backend,
        video: VideoArgs { holdout: 0.0, ..a.frames.clone() },
        starts: 20,
        bootstrap,
        seed: a.seed,
        out: out.to_path_buf(),
        camera_frame: "camera_color_optical_frame".into(),
        robot: RobotArgs { robot: a.robot.robot.clone(), packages: a.robot.packages.clone() },
    })
}

fn read_json(p: &Path) -> Result<serde_json::Value> {
    serde_json::from_str(&std::fs::read_to_string(p).with_context(|| format!("{}: cannot read", p.display()))?).with_context(|| format!("{}: not JSON", p.display()))
}

/// The base pose `calibrate` wrote (its `translation` and `quaternion_xyzw`, as `lift`
/// writes a pose).
fn read_pose(calib: &Path) -> Result<glam::DAffine3> {
    let v = read_json(calib)?;
    let pose: robokeygen::data::preds::PosePred = serde_json::from_value(serde_json::json!({"translation": v["translation"], "quaternion_xyzw": v["quaternion_xyzw"]}))
        .with_context(|| format!("{}: expected `translation` (3 numbers) and `quaternion_xyzw` (4)", calib.display()))?;
    Ok(pose.affine())
}

/// Every file of a weights folder copied into `to` (the networks a round does not train
/// travel on unchanged).
fn copy_weights(from: &Path, to: &Path) -> Result<()> {
    std::fs::create_dir_all(to).with_context(|| format!("{}: cannot create", to.display()))?;
    for e in std::fs::read_dir(from).with_context(|| format!("{}: cannot read the weights folder", from.display()))? {
        let p = e?.path();
        let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        if p.is_file() && (name.ends_with(".json") || name.ends_with(".safetensors")) && name != "adapt.json" {
            std::fs::copy(&p, to.join(&name)).with_context(|| format!("{}: cannot copy into {}", p.display(), to.display()))?;
        }
    }
    Ok(())
}

/// `link` holds the frames `range` of `video` (time order), each frame's files
/// symbolically linked, with its camera settings.
pub(super) fn link_frames(video: &Path, range: std::ops::Range<usize>, link: &Path) -> Result<()> {
    let ds = robokeygen::data::dream::scan_dataset(video)?;
    if ds.sequences.len() != 1 {
        bail!("{}: {} sequence folders; adapt reads one video (one folder of frames)", video.display(), ds.sequences.len());
    }
    std::fs::create_dir_all(link).with_context(|| format!("{}: cannot create", link.display()))?;
    let seq = &ds.sequences[0];
    let settings = seq.dir.join(robokeygen::data::dream::CAMERA_SETTINGS);
    // each frame's files (NNNNNN.json, its image, its mask) share its stem
    let stems: std::collections::HashSet<String> = seq.frames.iter().skip(range.start).take(range.len()).filter_map(|fr| fr.path.file_stem().map(|s| s.to_string_lossy().into_owned())).collect();
    let mut files = vec![settings];
    for e in std::fs::read_dir(&seq.dir).with_context(|| format!("{}: cannot list", seq.dir.display()))? {
        let p = e?.path();
        let name = p.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        if name.split('.').next().is_some_and(|stem| stems.contains(stem)) {
            files.push(p);
        }
    }
    for f in files {
        let to = link.join(f.file_name().context("a file without a name")?);
        if !to.exists() {
            let abs = std::fs::canonicalize(&f).with_context(|| format!("{}: cannot resolve", f.display()))?;
            std::os::unix::fs::symlink(&abs, &to).with_context(|| format!("{}: cannot link", to.display()))?;
        }
    }
    Ok(())
}

/// `--data` words: the labelled folder, repeated so that it makes `real_share` of the
/// samples beside the rendered folders `mix` (each sample is drawn uniformly over all
/// frames of all folders).
fn data_words(labelled: &Path, mix: &[PathBuf], real_share: f64) -> Result<Vec<String>> {
    let mut w = vec!["--data".to_string(), path_str(labelled)];
    if mix.is_empty() {
        return Ok(w);
    }
    let real = robokeygen::data::dream::scan_dataset(labelled)?.len().max(1) as f64;
    let rendered: usize = mix.iter().map(|d| robokeygen::data::dream::scan_dataset(d).map(|s| s.len())).sum::<Result<usize>>()?;
    let share = real_share.clamp(0.01, 0.99);
    let repeats = ((share / (1.0 - share)) * rendered as f64 / real).round().max(1.0) as usize;
    for _ in 1..repeats {
        w.extend(["--data".to_string(), path_str(labelled)]);
    }
    for d in mix {
        w.extend(["--data".to_string(), path_str(d)]);
    }
    Ok(w)
}

/// CPU seconds a round's trainer counted over all its processes, None before it wrote a
/// checkpoint.
fn trainer_cpu_s(round: &Path, net: &str) -> Option<f64> {
    robokeygen::train::checkpoint_cpu_s(&round.join(format!("train-{net}")), net)
}

fn segmenter_words(current: &Path, labels: &Path, dir: &Path, out: &Path, steps: usize, a: &AdaptArgs) -> Result<Vec<String>> {
    let input = robokeygen::weights::read_config::<robokeygen::nn::segmenter::SegmenterConfig>(&current.join("segmenter.json")).map_or(192, |c| c.arch.input);
    let work = dir.join("train-segmenter");
    let mut w = data_words(&labels.join("frames"), &a.mix_frames, a.real_share)?;
    w.extend(words(&[
        &"--init", &path_str(&current.join("segmenter.safetensors")), &"--input", &input,
        &"--wash", &0.3, &"--gamma", &"0.6,1.6", &"--steps", &steps, &"--batch", &16, &"--lr", &(2.0 * a.lr), &"--seed", &a.seed,
        &"--out", &path_str(out), &"--work-dir", &path_str(&work), &"--ckpt-every", &50,
    ]));
    if a.resume {
        // a checkpoint there is gone on from; none: the round's training starts
        w.push("--resume".into());
    }
    Ok(w)
}

fn detector_words(current: &Path, labels: &Path, dir: &Path, out: &Path, steps: usize, a: &AdaptArgs) -> Result<Vec<String>> {
    let cfg: robokeygen::nn::detector::DetectorConfig = robokeygen::weights::read_config(&current.join("detector.json"))?;
    let work = dir.join("train-detector");
    let mut w = data_words(&labels.join("crops"), &a.mix_crops, a.real_share)?;
    w.extend(words(&[
        &"--init", &path_str(&current.join("detector.safetensors")), &"--input", &cfg.arch.input,
        &"--heat-sigma", &cfg.heat_sigma, &"--peak-weight", &10, &"--coord-weight", &0.5, &"--zoom-out", &0.25, &"--steps", &steps,
        &"--batch", &16, &"--lr", &a.lr, &"--seed", &a.seed, &"--out", &path_str(out), &"--work-dir", &path_str(&work), &"--ckpt-every", &50,
    ]));
    if let Some(grow) = cfg.mask_input {
        w.extend(words(&[&"--mask-input", &0.5, &"--mask-grow", &grow]));
    }
    if a.resume {
        w.push("--resume".into());
    }
    Ok(w)
}
