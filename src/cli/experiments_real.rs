//! `experiments real`: the detector and the whole pipeline on real photographs with ground
//! truth (DREAM folders built by a script from a public source, images out of the tree;
//! scripts/fetch-real-panda.sh), written as docs/results-real.md with a contact sheet of
//! the truth, the online estimates and the detections.

use super::experiments_estimate::{detector_floor, measure, Row};
use super::{command_line, RobotArgs};
use anyhow::{bail, Context, Result};
use robokeygen::data::dream::{scan_dataset, LengthUnit};
use robokeygen::detect::run::{detect_dataset, DetectMode, DetectRun};
use robokeygen::estimate::run::EstimateMode;
use robokeygen::estimate::Estimator;
use robokeygen::eval::keypoints2d::evaluate_2d;
use robokeygen::lift::{builtin_weights_dir, Backend};
use robokeygen::robot::RobotModel;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct RealExpArgs {
    #[arg(long, default_value = "docs/results-real.md")]
    pub out: PathBuf,
    /// The real DREAM folders (each needs a SOURCE.md naming where it came from).
    #[arg(long, value_delimiter = ',', default_value = "runs/real/panda_1_unique")]
    pub sets: Vec<PathBuf>,
    /// Predictions, detections and overlays go here.
    #[arg(long, default_value = "runs/real-exp")]
    pub work_dir: PathBuf,
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Overlays on the contact sheet (spread evenly over the first set's frames).
    #[arg(long, default_value_t = 8)]
    pub sheet: usize,
    #[command(flatten)]
    pub robot: RobotArgs,
}

/// The set's name (its folder's) and the first lines of its SOURCE.md (repository, commit,
/// licence), which the report quotes.
fn source_of(set: &Path) -> Result<(String, String)> {
    let name = set.file_name().and_then(|n| n.to_str()).context("a set's folder name")?.to_string();
    let src = set.join("SOURCE.md");
    let text = std::fs::read_to_string(&src).with_context(|| format!("{}: cannot read; expected the record of where the set came from (scripts/fetch-real-panda.sh writes it)", src.display()))?;
    // the licence line's own sentence only (a quote of the licence file follows it)
    let keep: Vec<&str> = text
        .lines()
        .filter(|l| ["- Repository", "- Commit", "- Folder", "- Licence", "- Frames"].iter().any(|k| l.starts_with(k)))
        .map(|l| if l.starts_with("- Licence") { l.split_once(". ").map_or(l, |(a, _)| a) } else { l })
        .collect();
    Ok((name, keep.join("\n")))
}

pub fn run(a: RealExpArgs) -> Result<()> {
    let weights = a.weights.clone().unwrap_or_else(builtin_weights_dir);
    let robot_dir = a.robot.robot.clone().unwrap_or_else(RobotModel::builtin_panda_dir);
    for s in &a.sets {
        if !s.is_dir() {
            bail!("{}: not found; build the real development set first (scripts/fetch-real-panda.sh, then robokeygen label; docs/results-real.md says how)", s.display());
        }
    }
    let est = Estimator::load(&weights, &robot_dir, Backend::Cpu)?;
    std::fs::create_dir_all(&a.work_dir).with_context(|| format!("{}: cannot create", a.work_dir.display()))?;
    let mut md = String::new();
    writeln!(md, "# The pipeline on real photographs\n")?;
    writeln!(
        md,
        "Measured by `{}` (release build, CPU, {} threads); do not edit by hand. Weights: `{}`. Ground truth: each frame's encoder joint angles and the source's one camera-to-base \
         calibration, turned into keypoints by `robokeygen label` (forward kinematics), so every ADD carries the calibration's own error. \
         Pixel errors per 640 px of image width over all {} keypoints; AUC@0.1 m of ADD over the 7 DREAM keypoints, a failed frame counting as an infinite ADD. \
         Nothing here was trained on these frames.\n",
        command_line(),
        std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
        a.weights.as_ref().map_or("the shipped weights/panda".into(), |w| w.display().to_string()),
        est.robot.keypoints.len()
    )?;
    let mut det_rows = String::new();
    let mut rows: Vec<Row> = Vec::new();
    let mut sources = String::new();
    let mut per_kp = String::new();
    let mut seg_rows = String::new();
    let mut sheet = None;
    for set in &a.sets {
        let (name, source) = source_of(set)?;
        let frames = scan_dataset(set)?.len();
        writeln!(sources, "- **{name}** ({frames} frames):\n{}", source.lines().map(|l| format!("  {l}")).collect::<Vec<_>>().join("\n"))?;
        if let Some(seg) = &est.detector.segmenter {
            let masker = robokeygen::segment::eval::Masker { mask: &|img| seg.mask(img), margin: seg.margin, write_to: None };
            let e = robokeygen::segment::eval::evaluate_masks(&est.robot, &masker, set, LengthUnit::M, || {})?;
            writeln!(seg_rows, "| {name} | {} | {:.3} | {:.3} | {:.1} | {:.1} | {:.2} | {} | {} |", e.frames, e.mean_iou, e.median_iou, e.holds_arm_pct, e.holds_keypoints_pct, e.median_side_ratio, e.no_arm, e.failed)?;
            eprintln!("experiments real: {name} segment: mean IoU {:.3}, crop holds the arm on {:.1} %", e.mean_iou, e.holds_arm_pct);
        }
        let mut modes = vec![(DetectMode::Single, "single"), (DetectMode::Online, "online"), (DetectMode::TruthCrop, "crop from the truth")];
        if est.detector.reads_masks() {
            modes.push((DetectMode::TruthMask, "crop and mask from the truth"));
        }
        for (mode, tag) in modes {
            let out = a.work_dir.join(format!("detect-{name}-{}.jsonl", tag.replace(' ', "-")));
            let run = DetectRun { dataset: set, out: &out, mode, dream_out: None, units: LengthUnit::M, output: Default::default() };
            let st = detect_dataset(&est.robot, &est.detector, &run, || {})?;
            let e = evaluate_2d(&est.robot, set, &out, LengthUnit::M)?;
            let r = &e.all;
            writeln!(det_rows, "| {name} | {tag} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {} | {:.1} |", st.frames, r.median_px, r.mean_px, r.pck[0], r.pck[1], r.pck[2], r.misses, st.frames as f64 / st.wall_s.max(1e-9))?;
            eprintln!("experiments real: {name} detect {tag}: median {:.1} px, PCK@10 {:.1}", r.median_px, r.pck[2]);
            if mode == DetectMode::Online {
                writeln!(per_kp, "\n### {name}, online\n\n{}", e.markdown())?;
            }
        }
        for (mode, tag) in [(EstimateMode::Single, "single"), (EstimateMode::Online, "online")] {
            let out = a.work_dir.join(format!("estimate-{name}-{tag}.jsonl"));
            rows.push(measure(&est, set, &out, mode, &name, "cpu", None)?);
            if mode == EstimateMode::Online && sheet.is_none() {
                sheet = Some(contact_sheet(&est, set, &a.work_dir.join(format!("detect-{name}-online.jsonl")), &out, a.sheet)?);
            }
        }
        rows.push(detector_floor(&est, set, &a.work_dir, &name)?);
    }
    writeln!(md, "## Sets\n\n{sources}\n")?;
    if !seg_rows.is_empty() {
        writeln!(
            md,
            "## Segmentation stage\n\nThe arm's mask over the whole frame (`robokeygen segment`) against each frame's mask drawn at its joints and calibration (`label --masks`; the calibration's error is in it), \
             and the crop it places where no previous frame does: whether that crop holds {:.0} % of the true mask's pixels, and every true keypoint in the image; and its side over that of the crop the true mask places (median; 1 is as tight as the truth).\n\n\
             | set | frames | mean IoU | median IoU | crop holds the arm % | crop holds every keypoint % | crop side / truth's | no arm found | failed |\n|---|---|---|---|---|---|---|---|---|\n{seg_rows}",
            100.0 * robokeygen::segment::eval::CONTAINS_SHARE
        )?;
    }
    writeln!(md, "## Detector\n\n| set | mode | frames | median px | mean px | PCK@2 | PCK@5 | PCK@10 | misses | frames/s |\n|---|---|---|---|---|---|---|---|---|---|\n{det_rows}")?;
    writeln!(md, "## Images to pose and joints\n\n| set | mode | frames | failed | AUC@0.1 | AUC 90% interval | median mm | mean mm (answered) | FPS |\n|---|---|---|---|---|---|---|---|---|")?;
    for r in &rows {
        let fps = if r.fps.is_finite() { format!("{:.1}", r.fps) } else { "-".into() };
        let interval = r.spread.map_or("-".into(), |s| format!("{:.1} - {:.1}", s.lo, s.hi));
        writeln!(md, "| {} | {} | {} | {} | {:.2} | {interval} | {:.1} | {:.1} | {fps} |", r.camera, r.mode, r.frames, r.failed, r.auc, r.median_mm, r.mean_mm)?;
    }
    writeln!(
        md,
        "\nThe detector's *crop from the truth* row places its one crop around the true keypoints (`detect --mode truth-crop`): what the network does once the crop is right, \
         as a segmentation stage would place it; the gap from it to the single-frame row is the crop placement's, the rest the network's. \
         A detector that reads the arm's mask (`train-detector --mask-input`) gets its segmenter's there, and the true mask (`label --masks`) in the *crop and mask from the truth* row.\n\n\
         The interval is a bootstrap over whole sequences; a set that is one video folder is one sequence, so there each frame is resampled on its own. \
         The *floor* row refines the online detections from the true pose and joints: what the detector's keypoints leave to any lifting.\n"
    )?;
    writeln!(md, "Targets (issue 34): online AUC@0.1 >= 60, detector median <= 8 px per 640, no frame with the arm fully in view rejected.\n")?;
    if let Some(img) = sheet {
        let png = a.out.with_extension("png");
        robokeygen::util::write_png_small(&png, &img)?;
        writeln!(md, "## Online overlays\n\n![online overlays]({})\n", png.file_name().and_then(|n| n.to_str()).unwrap_or_default())?;
    }
    writeln!(md, "## Per keypoint{per_kp}")?;
    robokeygen::util::write_atomic(&a.out, md.as_bytes())?;
    outln!("experiments real -> {}", a.out.display());
    Ok(())
}

/// `n` frames of `set` spread evenly over it, tiled four across, each with the truth
/// (green skeleton), the online estimate where the frame got one (yellow) and the online
/// detections (blue dots), which failed frames show too; with a segmentation stage, its
/// mask tinted magenta.
fn contact_sheet(est: &Estimator, set: &Path, detections: &Path, estimates: &Path, n: usize) -> Result<image::RgbImage> {
    use robokeygen::estimate::overlay::{draw_robot, DETECTED, PRED, TRUTH};
    let robot = &est.robot;
    let ds = scan_dataset(set)?;
    let frames: Vec<_> = ds.frames().collect();
    if frames.is_empty() {
        bail!("{}: no frames", set.display());
    }
    let dets = robokeygen::data::keypoints2d::read_keypoint_lines(detections)?;
    let preds = robokeygen::data::preds::read_predictions(estimates)?;
    let n = n.clamp(1, frames.len());
    let mut tiles = Vec::with_capacity(n);
    for i in 0..n {
        let (seq, fr) = frames[i * frames.len() / n];
        let path = robokeygen::data::dream::image_path(fr).with_context(|| format!("{}: no image beside it", fr.path.display()))?;
        let mut img = robokeygen::util::read_rgb(&path)?;
        if let Some(seg) = &est.detector.segmenter {
            let mask = seg.mask(&img)?.image_mask();
            for (p, _) in img.pixels_mut().zip(&mask).filter(|(_, &m)| m) {
                p.0 = [((p.0[0] as u16 + 255) / 2) as u8, p.0[1] / 2, ((p.0[2] as u16 + 255) / 2) as u8];
            }
        }
        let k = &seq.intrinsics;
        let truth = robokeygen::data::dream::read_frame(&fr.path, LengthUnit::M)?;
        if let Some(pose) = truth.pose() {
            let q = robokeygen::lift::input::frame_joints(robot, &truth, &fr.path)?;
            draw_robot(&mut img, robot, k, &pose, &q, TRUTH);
        }
        if let Some(st) = preds.iter().find(|p| p.frame == fr.name).and_then(|p| robokeygen::lift::TrackState::from_line(robot, p)) {
            draw_robot(&mut img, robot, k, &st.pose, &st.q, PRED);
        }
        let scale = (img.width() as f64 / 640.0).max(0.5);
        for (_, kp) in dets.iter().filter(|d| d.frame == fr.name).flat_map(|d| d.keypoints.iter().flatten()) {
            robokeygen::draw::dot(&mut img, glam::DVec2::new(kp.uv[0], kp.uv[1]), 2.5 * scale, DETECTED);
        }
        tiles.push(img);
    }
    let tile_h = (240.0 * tiles[0].height() as f64 / tiles[0].width() as f64).round() as u32;
    Ok(robokeygen::render::sheet::tile(&tiles, 4, 240, tile_h.max(1)))
}
