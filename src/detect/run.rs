//! Detecting a whole DREAM folder: one keypoint line per frame (failures recorded and
//! skipped), optionally a copy of the folder whose `projected_location`s are the detections,
//! so that `robokeygen lift` runs on detected 2D.

use super::{DetectTracker, Detection, Detector};
use crate::data::dream::{image_path, read_frame, scan_dataset, write_frame, DreamFrame, LengthUnit, CAMERA_SETTINGS};
use crate::data::batch_output::output_files;
use crate::data::keypoints2d::{Keypoint2d, KeypointLine};
use crate::data::resume::{open_output, OutputOptions};
use crate::gpu::stop_on_device_loss;
use crate::robot::RobotModel;
use anyhow::{Context, Result};
use std::path::Path;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DetectMode {
    /// Every frame on its own (full-image pass, then a crop).
    Single,
    /// Each frame's keypoints are the next frame's crop and prior, within a sequence folder.
    Online,
    /// One pass in the crop the frame's true keypoints place ([`Detector::detect_around`]):
    /// how well the network sees the arm once the crop is right, for a diagnosis.
    TruthCrop,
    /// As [`DetectMode::TruthCrop`], and a detector that reads masks gets the frame's true
    /// mask (`NNNNNN.mask.png`, `label --masks`) instead of the segmentation stage's: the
    /// network once the crop and the mask are both right.
    TruthMask,
}

pub struct DetectRun<'a> {
    pub dataset: &'a Path,
    pub out: &'a Path,
    pub mode: DetectMode,
    /// Write a copy of the dataset's frame files with the detections as `projected_location`.
    pub dream_out: Option<&'a Path>,
    pub units: LengthUnit,
    pub output: OutputOptions,
}

#[derive(Debug, Clone, Default)]
pub struct DetectStats {
    pub frames: usize,
    pub failed: usize,
    /// Network passes per answered frame.
    pub passes: f64,
    /// Mean milliseconds per answered frame: crop, network, decode.
    pub mean_ms: [f64; 3],
    pub wall_s: f64,
}

/// The line of one frame; `timings` keeps its time per step.
pub fn keypoint_line(robot: &RobotModel, name: &str, d: &Result<Detection>, timings: bool) -> KeypointLine {
    match d {
        Ok(d) => KeypointLine {
            frame: name.into(),
            ok: true,
            keypoints: Some(
                robot
                    .keypoints
                    .points
                    .iter()
                    .enumerate()
                    .map(|(j, p)| {
                        let second = d.second.get(j).copied().flatten().map(|s| s.to_array());
                        (p.names[0].clone(), Keypoint2d { uv: d.uv[j].to_array(), confidence: d.confidence[j] as f64, second })
                    })
                    .collect(),
            ),
            ms: timings.then(|| vec![("crop".into(), d.ms[0]), ("network".into(), d.ms[1]), ("decode".into(), d.ms[2])]),
            error: None,
        },
        Err(e) => KeypointLine::failed(name, &format!("{e:#}")),
    }
}

/// `frame` with every keypoint name of a model point given that point's detection.
pub fn with_detections(robot: &RobotModel, mut frame: DreamFrame, d: &Detection) -> DreamFrame {
    for (j, (p, uv)) in robot.keypoints.points.iter().zip(&d.uv).enumerate() {
        let second = d.second.get(j).copied().flatten();
        let confidence = d.confidence.get(j).map(|&c| c.clamp(0.0, 1.0) as f64);
        for name in &p.names {
            match frame.keypoints.iter_mut().find(|k| &k.name == name) {
                Some(k) => {
                    k.projected_location = Some(*uv);
                    k.second_projected_location = second;
                    k.confidence = confidence;
                }
                None if name == &p.names[0] => frame.keypoints.push(crate::data::dream::FrameKeypoint {
                    name: name.clone(),
                    location: None,
                    projected_location: Some(*uv),
                    second_projected_location: second,
                    confidence,
                    visible: None,
                }),
                None => {}
            }
        }
    }
    frame
}

fn detect_frame(robot: &RobotModel, detector: &Detector, tracker: &mut DetectTracker, run: &DetectRun, frame_file: &Path, path: &Path) -> Result<Detection> {
    let rgb = crate::util::read_rgb(path)?;
    match run.mode {
        DetectMode::Single => detector.detect(&rgb, None),
        DetectMode::Online => tracker.detect(&rgb),
        DetectMode::TruthCrop | DetectMode::TruthMask => {
            let truth = read_frame(frame_file, run.units)?;
            let uv = crate::lift::input::frame_uv(robot, &truth)
                .into_iter()
                .zip(&robot.keypoints.points)
                .map(|(uv, p)| uv.with_context(|| format!("{}: no projected_location for {:?}; --mode truth-crop and truth-mask need every keypoint's", frame_file.display(), p.names[0])))
                .collect::<Result<Vec<_>>>()?;
            let mask = match run.mode {
                DetectMode::TruthMask => {
                    let p = frame_file.with_extension("mask.png");
                    let m = image::open(&p).with_context(|| format!("{}: cannot read the true mask (--mode truth-mask needs `label --masks`)", p.display()))?.to_luma8();
                    if m.dimensions() != rgb.dimensions() {
                        anyhow::bail!("{}: mask is {}x{}, the image {}x{}", p.display(), m.width(), m.height(), rgb.width(), rgb.height());
                    }
                    Some(crate::segment::ArmMask::from_image_mask(&m))
                }
                _ => None,
            };
            detector.detect_around(&rgb, &uv, mask.as_ref())
        }
    }
}

/// Detects every frame (of the shard's sequences, `output.shard`); lines stream into
/// `OUT.partial` (flushed per line) and move to `OUT` when the run completes (with
/// `output.per_sequence`, one such file per sequence: [`crate::data::batch_output`]).
/// With `output.resume` the frames a killed run wrote are skipped and online tracking
/// follows the last written line. `progress` is called once per frame.
pub fn detect_dataset(robot: &RobotModel, detector: &Detector, run: &DetectRun, mut progress: impl FnMut()) -> Result<DetectStats> {
    let ds = scan_dataset(run.dataset)?;
    let files = output_files(run.out, &ds.sequence_names(), &run.output)?;
    let t0 = std::time::Instant::now();
    let mut stats = DetectStats { frames: files.iter().flat_map(|f| f.sequences.clone()).map(|s| ds.sequences[s].frames.len()).sum(), ..Default::default() };
    let mut passes = 0usize;
    for file in &files {
        let (mut w, done) = open_output(&file.path, run.output.resume)?;
        done.check_frames(file.sequences.clone().flat_map(|s| ds.sequences[s].frames.iter().map(|f| f.name.as_str())))?;
        for seq in &ds.sequences[file.sequences.clone()] {
            let mut tracker = DetectTracker::new(detector);
            let dream_dir = match run.dream_out {
                Some(root) => {
                    let rel = seq.dir.strip_prefix(&ds.root).unwrap_or(Path::new(""));
                    let dir = root.join(rel);
                    std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))?;
                    let cam = seq.dir.join(CAMERA_SETTINGS);
                    if cam.is_file() {
                        let bytes = std::fs::read(&cam).with_context(|| format!("{}: cannot read", cam.display()))?;
                        crate::util::write_atomic(&dir.join(CAMERA_SETTINGS), &bytes)?;
                    }
                    Some(dir)
                }
                None => None,
            };
            for fr in &seq.frames {
                if let Some(line) = done.get::<KeypointLine>(&fr.name)? {
                    tracker.follow(&line);
                    stats.failed += !line.ok as usize;
                    progress();
                    continue;
                }
                let d = image_path(fr).with_context(|| format!("{}: no image beside the frame (NNNNNN.rgb.jpg, .png)", fr.path.display())).and_then(|img| detect_frame(robot, detector, &mut tracker, run, &fr.path, &img));
                stop_on_device_loss(&d, &file.path)?;
                let mut line = keypoint_line(robot, &fr.name, &d, run.output.timings);
                if let (Ok(det), Some(dir)) = (&d, &dream_dir) {
                    // a frame file that cannot be copied fails that frame, not the run
                    let copy = || -> Result<()> {
                        let frame = read_frame(&fr.path, run.units)?;
                        let file = dir.join(fr.path.file_name().context("frame file name")?);
                        write_frame(&file, &with_detections(robot, frame, det))
                    };
                    if let Err(e) = copy() {
                        line = KeypointLine::failed(&fr.name, &format!("--write-dream: {e:#}"));
                    }
                }
                tracker.follow(&line);
                match &d {
                    Ok(det) if line.ok => {
                        stats.mean_ms.iter_mut().zip(det.ms).for_each(|(a, b)| *a += b);
                        passes += det.passes;
                    }
                    _ => stats.failed += 1,
                }
                w.write_line(&line)?;
                progress();
            }
        }
        w.finish()?;
    }
    let answered = (stats.frames - stats.failed).max(1) as f64;
    stats.mean_ms.iter_mut().for_each(|v| *v /= answered);
    stats.passes = passes as f64 / answered;
    stats.wall_s = t0.elapsed().as_secs_f64();
    Ok(stats)
}
