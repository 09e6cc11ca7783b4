//! `experiments adapt`: weights before and after `robokeygen adapt`, scored on the video's
//! held-out last frames (time order), which adaptation never read, with unknown joints:
//! the segmentation stage's mask IoU, the detector's error, AUC@0.1 online and single-frame,
//! and each round's calibration against the dataset's own. Written as docs/results-adapt.md.

use super::adapt::link_frames;
use super::experiments_estimate::{measure, Row};
use super::{command_line, RobotArgs};
use anyhow::{bail, Context, Result};
use robokeygen::data::dream::{scan_dataset, LengthUnit};
use robokeygen::detect::run::{detect_dataset, DetectMode, DetectRun};
use robokeygen::estimate::run::EstimateMode;
use robokeygen::estimate::Estimator;
use robokeygen::eval::keypoints2d::evaluate_2d;
use robokeygen::lift::Backend;
use robokeygen::robot::RobotModel;
use std::fmt::Write as _;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct AdaptExpArgs {
    /// The video adaptation ran on (a labelled DREAM folder: the truth to score against).
    #[arg(long, default_value = "runs/real/panda_1_unique")]
    pub video: PathBuf,
    /// The share of the video `adapt --holdout` left out; the last frames scored here.
    #[arg(long, default_value_t = 0.4)]
    pub holdout: f64,
    /// The weights adaptation started from.
    #[arg(long)]
    pub before: PathBuf,
    /// The adapted weights (`adapt --out`, with its adapt.json).
    #[arg(long)]
    pub after: PathBuf,
    #[arg(long, default_value = "docs/results-adapt.md")]
    pub out: PathBuf,
    #[arg(long, default_value = "runs/adapt-exp")]
    pub work_dir: PathBuf,
    #[command(flatten)]
    pub robot: RobotArgs,
}

fn num(v: &serde_json::Value, key: &str) -> f64 {
    v.get(key).and_then(|x| x.as_f64()).unwrap_or(f64::NAN)
}

pub fn run(a: AdaptExpArgs) -> Result<()> {
    let robot_dir = a.robot.robot.clone().unwrap_or_else(RobotModel::builtin_panda_dir);
    let record_path = a.after.join("adapt.json");
    let record: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&record_path).with_context(|| format!("{}: cannot read; expected the record `robokeygen adapt` writes", record_path.display()))?)
        .with_context(|| format!("{}: not JSON", record_path.display()))?;
    let total = scan_dataset(&a.video)?.len();
    let used = ((total as f64) * (1.0 - a.holdout)).round() as usize;
    let adapted_on = record["frames_used"].as_array().map_or(0, |f| f.len());
    if used >= total || adapted_on > used {
        bail!("{}: --holdout {} leaves frames {used}..{total} to score, but {} says adaptation used {adapted_on} frames", a.video.display(), a.holdout, record_path.display());
    }
    let held = a.work_dir.join("held-out");
    if held.exists() {
        std::fs::remove_dir_all(&held).with_context(|| format!("{}: cannot remove", held.display()))?;
    }
    link_frames(&a.video, used..total, &held)?;
    let mut det_rows = String::new();
    let mut seg_rows = String::new();
    let mut rows: Vec<Row> = Vec::new();
    for (tag, w) in [("before", &a.before), ("after", &a.after)] {
        let est = Estimator::load(w, &robot_dir, Backend::Cpu)?;
        if let Some(seg) = &est.detector.segmenter {
            let masker = robokeygen::segment::eval::Masker { mask: &|img| seg.mask(img), margin: seg.margin, write_to: None };
            let e = robokeygen::segment::eval::evaluate_masks(&est.robot, &masker, &held, LengthUnit::M, || {})?;
            writeln!(seg_rows, "| {tag} | {} | {:.3} | {:.3} | {:.1} |", e.frames, e.mean_iou, e.median_iou, e.holds_arm_pct)?;
        }
        for (mode, mtag) in [(DetectMode::Single, "single"), (DetectMode::Online, "online")] {
            let out = a.work_dir.join(format!("detect-{tag}-{mtag}.jsonl"));
            let run = DetectRun { dataset: &held, out: &out, mode, dream_out: None, units: LengthUnit::M, output: Default::default() };
            detect_dataset(&est.robot, &est.detector, &run, || {})?;
            let r = evaluate_2d(&est.robot, &held, &out, LengthUnit::M)?.all;
            writeln!(det_rows, "| {tag} | {mtag} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} |", r.median_px, r.mean_px, r.pck[0], r.pck[1], r.pck[2])?;
            eprintln!("experiments adapt: {tag} detect {mtag}: median {:.1} px", r.median_px);
        }
        for (mode, mtag) in [(EstimateMode::Single, "single"), (EstimateMode::Online, "online")] {
            rows.push(measure(&est, &held, &a.work_dir.join(format!("estimate-{tag}-{mtag}.jsonl")), mode, tag, "cpu", None)?);
        }
    }
    let mut md = String::new();
    writeln!(md, "# Adapting to a video of one's own camera\n")?;
    writeln!(
        md,
        "Measured by `{}` (release build, CPU); do not edit by hand. The adapted weights `{}` came from `{}`: \n\n```sh\n{}\n```\n\n\
         They were adapted on the first {adapted_on} of the video's {total} frames (time order) with their joint readings; the {} frames after them, never read by `adapt`, \
         are scored here, with unknown joints. The truth: the dataset's encoder joints through its own camera calibration (`robokeygen label`), so every figure carries that calibration's error. \
         Pixel errors per 640 px of width over all {} keypoints; AUC@0.1 of ADD over the DREAM keypoints, a failed frame counting as an infinite ADD.\n",
        command_line(),
        a.after.display(),
        record["started_from"].as_str().unwrap_or("?"),
        record["command"].as_str().unwrap_or("?"),
        total - used,
        a.robot.load()?.keypoints.len(),
    )?;
    writeln!(
        md,
        "## Calibration (first frames, joints known, `calibrate --static`)\n\nEach round's pose against the dataset's own: the distance and angle between them, and how far apart the two put the keypoints over all {total} frames (median, per 640 px of width): the error of that round's labels.\n\n\
         | weights the frames were detected with | off the dataset's calibration, m | deg | keypoints apart px | RMS px | uncertainty m | deg |\n|---|---|---|---|---|---|---|"
    )?;
    let mut calibs: Vec<(String, serde_json::Value)> = record["rounds"].as_array().into_iter().flatten().map(|r| (format!("round {} (start of the round)", r["round"]), r["calibration"].clone())).collect();
    calibs.push(("adapted (the final calibration)".into(), record["calibration"].clone()));
    for (name, c) in &calibs {
        let vs = &c["vs_dataset_pose"];
        let u = &c["uncertainty"];
        let unc = if u.is_null() { "- | -".to_string() } else { format!("{:.4} | {:.2}", num(u, "translation_m"), num(u, "rotation_deg")) };
        writeln!(md, "| {name} | {:.4} | {:.2} | {:.2} | {:.2} | {unc} |", num(vs, "translation_m"), num(vs, "rotation_deg"), num(vs, "keypoints_median_px"), num(c, "rms_px"))?;
    }
    writeln!(
        md,
        "\nRound 0 is detected with the starting weights, so its row is what `calibrate` gives without adaptation. The RMS and the bootstrap's uncertainty are over the frames the \
         round's detector was trained on, so once the detector has learnt their labels they say how well it learnt them, not how right the labels are.\n"
    )?;
    if !seg_rows.is_empty() {
        writeln!(md, "## Segmentation stage on the held-out frames\n\n| weights | frames | mean IoU | median IoU | crop holds the arm % |\n|---|---|---|---|---|\n{seg_rows}")?;
    }
    writeln!(md, "## Detector on the held-out frames\n\n| weights | mode | median px | mean px | PCK@2 | PCK@5 | PCK@10 |\n|---|---|---|---|---|---|---|\n{det_rows}")?;
    writeln!(md, "## Images to pose and joints on the held-out frames (unknown joints)\n\n| weights | mode | frames | failed | AUC@0.1 | AUC 90% interval | median mm | mean mm (answered) |\n|---|---|---|---|---|---|---|---|")?;
    for r in &rows {
        let interval = r.spread.map_or("-".into(), |s| format!("{:.1} - {:.1}", s.lo, s.hi));
        writeln!(md, "| {} | {} | {} | {} | {:.2} | {interval} | {:.1} | {:.1} |", r.camera, r.mode, r.frames, r.failed, r.auc, r.median_mm, r.mean_mm)?;
    }
    writeln!(md, "\nTargets (issue 37): calibration within 1 cm and 1 degree; on the held-out frames online AUC@0.1 >= 70 and detector median <= 6 px per 640, at a budget of at most 60 CPU-minutes.")?;
    robokeygen::util::write_atomic(&a.out, md.as_bytes())?;
    outln!("experiments adapt -> {}", a.out.display());
    Ok(())
}
