//! Estimating a whole input: a DREAM folder (intrinsics from its camera settings, ground
//! truth drawn on overlays when present) or a folder of images with one camera. One
//! prediction line per frame, failures recorded and skipped; lines stream to
//! `OUT.partial` (flushed per line) and move to `OUT` at the end. A resumed run skips the
//! frames already written and tracks on from the last line.

use super::overlay::overlay;
use super::{Estimate, Estimator, Frame};
use crate::camera::Intrinsics;
use crate::data::dream::{image_path, read_frame, scan_dataset, LengthUnit};
use crate::data::batch_output::{output_files, OutputFile};
use crate::data::preds::Prediction;
use crate::data::resume::{open_output, OutputOptions};
use crate::gpu::stop_on_device_loss;
use crate::lift::input::frame_joints;
use crate::robot::RobotModel;
use anyhow::{bail, Context, Result};
use glam::DAffine3;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EstimateMode {
    Single,
    Online,
}

pub struct EstimateRun<'a> {
    /// A DREAM folder, or a folder of images when `camera` is given.
    pub input: &'a Path,
    pub camera: Option<Intrinsics>,
    pub out: &'a Path,
    pub mode: EstimateMode,
    /// Write `NAME.png` overlays here (folders mirrored).
    pub overlay: Option<&'a Path>,
    pub units: LengthUnit,
    pub output: OutputOptions,
}

#[derive(Debug, Clone, Default)]
pub struct EstimateStats {
    pub frames: usize,
    pub failed: usize,
    /// Mean milliseconds per answered frame, by stage.
    pub mean_ms: Vec<(String, f64)>,
    pub wall_s: f64,
}

/// One frame to estimate: name, image, camera, and ground truth when the input has it.
struct Item {
    name: String,
    image: Option<PathBuf>,
    frame_file: Option<PathBuf>,
    intrinsics: Intrinsics,
    /// Index of the sequence (the tracker restarts between sequences).
    seq: usize,
}

fn is_image(p: &Path) -> bool {
    matches!(p.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()).as_deref(), Some("png" | "jpg" | "jpeg"))
}

/// The frames of the input in order, and the names of its sequences (folders relative to
/// the input; "" for frames in the input folder itself).
fn items(run: &EstimateRun) -> Result<(Vec<Item>, Vec<String>)> {
    if let Some(k) = run.camera {
        let mut files: Vec<PathBuf> = std::fs::read_dir(run.input)
            .with_context(|| format!("{}: cannot list the images folder", run.input.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file() && is_image(p))
            .collect();
        files.sort();
        if files.is_empty() {
            bail!("{}: no .png or .jpg images", run.input.display());
        }
        let list = files
            .into_iter()
            .map(|p| Item { name: p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default(), image: Some(p), frame_file: None, intrinsics: k, seq: 0 })
            .collect();
        return Ok((list, vec![String::new()]));
    }
    let ds = scan_dataset(run.input)?;
    if ds.is_empty() {
        bail!("{}: no DREAM frames (NNNNNN.json beside _camera_settings.json); for a folder of images pass --camera", run.input.display());
    }
    let list = ds
        .sequences
        .iter()
        .enumerate()
        .flat_map(|(i, s)| s.frames.iter().map(move |f| Item { name: f.name.clone(), image: image_path(f), frame_file: Some(f.path.clone()), intrinsics: s.intrinsics, seq: i }))
        .collect();
    Ok((list, ds.sequence_names()))
}

/// The prediction line of an estimate; `timings` keeps its time per stage.
pub fn estimate_line(robot: &RobotModel, name: &str, r: &Result<Estimate>, timings: bool) -> Prediction {
    match r {
        Ok(e) => {
            let joints = robot.chain.dof_names().into_iter().zip(e.joints.iter().copied()).collect();
            let metric = robot.keypoints.metric.iter().zip(&robot.keypoints.metric_names).map(|(&i, n)| (n.clone(), e.keypoints_3d[i])).collect();
            let mut p = Prediction::from_pose(name, &e.pose, joints, metric);
            p.keypoints_2d = Some(robot.keypoints.points.iter().zip(&e.keypoints_2d).map(|(pt, uv)| (pt.names[0].clone(), uv.to_array())).collect());
            p.spread_m = Some(e.spread_m);
            p.residual_px = Some(e.residual_px);
            p.confidence = Some(crate::detect::detector::mean_confidence(&e.confidence) as f64);
            p.ms = timings.then(|| e.ms.clone());
            match p.check_finite() {
                Ok(()) => p,
                Err(err) => Prediction::failed(name, &format!("no finite answer: {err:#}")),
            }
        }
        Err(err) => Prediction::failed(name, &format!("{err:#}")),
    }
}

/// Frame `it` of the input, with its position in the input (from 1) as its id.
fn load_frame(it: &Item, id: u64) -> Result<Frame> {
    let frame = || it.frame_file.as_ref().map_or_else(|| it.name.clone(), |p| p.display().to_string());
    let path = it.image.as_ref().with_context(|| format!("{}: no image beside the frame (NNNNNN.rgb.jpg, .png)", frame()))?;
    let rgb = crate::util::read_rgb(path)?;
    Ok(Frame { rgb, intrinsics: it.intrinsics, id })
}

fn truth(robot: &RobotModel, it: &Item, units: LengthUnit) -> Option<(DAffine3, Vec<f64>)> {
    let path = it.frame_file.as_ref()?;
    let f = read_frame(path, units).ok()?;
    Some((f.pose()?, frame_joints(robot, &f, path).ok()?))
}

/// Estimates every frame of the input (of the shard's sequences, `run.output.shard`, into
/// one file per sequence with `run.output.per_sequence`: [`crate::data::batch_output`]);
/// `progress` is called once per frame.
pub fn estimate_dataset(est: &Estimator, run: &EstimateRun, mut progress: impl FnMut()) -> Result<EstimateStats> {
    let (list, names) = items(run)?;
    let files = output_files(run.out, &names, &run.output)?;
    // a frame's id is its position in the whole input, whichever shard or file it lands in
    let of_file = |f: &OutputFile| list.iter().enumerate().filter(|(_, it)| f.sequences.contains(&it.seq)).collect::<Vec<_>>();
    let t0 = std::time::Instant::now();
    let mut stats = EstimateStats { frames: files.iter().map(|f| of_file(f).len()).sum(), ..Default::default() };
    let mut sums: Vec<(String, f64)> = Vec::new();
    for file in &files {
        let mine = of_file(file);
        let (mut w, done) = open_output(&file.path, run.output.resume)?;
        done.check_frames(mine.iter().map(|(_, it)| it.name.as_str()))?;
        let mut tracker = est.tracker();
        let mut seq = usize::MAX;
        for (i, it) in mine {
            if it.seq != seq {
                tracker.reset();
                seq = it.seq;
            }
            if let Some(line) = done.get::<Prediction>(&it.name)? {
                tracker.follow(&line, &it.intrinsics);
                stats.failed += !line.ok as usize;
                progress();
                continue;
            }
            let frame = load_frame(it, i as u64 + 1);
            let r = frame.as_ref().map_err(|e| anyhow::anyhow!("{e:#}")).and_then(|f| match run.mode {
                EstimateMode::Single => est.estimate(f),
                EstimateMode::Online => tracker.estimate(f),
            });
            stop_on_device_loss(&r, &file.path)?;
            let line = estimate_line(&est.robot, &it.name, &r, run.output.timings);
            if frame.is_err() {
                // the tracker follows the frames it estimates; this one it never saw
                tracker.reset();
            }
            match (&r, line.ok) {
                (Ok(e), true) => {
                    for (n, v) in &e.ms {
                        match sums.iter_mut().find(|(m, _)| m == n) {
                            Some(s) => s.1 += v,
                            None => sums.push((n.clone(), *v)),
                        }
                    }
                    if let (Some(dir), Ok(f)) = (run.overlay, &frame) {
                        let gt = truth(&est.robot, it, run.units);
                        let img = overlay(&f.rgb, &est.robot, &f.intrinsics, e, gt.as_ref().map(|(p, q)| (p, q.as_slice())));
                        let file = dir.join(format!("{}.png", it.name));
                        crate::util::write_png(&file, &img)?;
                    }
                }
                _ => stats.failed += 1,
            }
            w.write(&line)?;
            progress();
        }
        w.finish()?;
    }
    let answered = (stats.frames - stats.failed).max(1) as f64;
    stats.mean_ms = sums.into_iter().map(|(n, s)| (n, s / answered)).collect();
    stats.wall_s = t0.elapsed().as_secs_f64();
    Ok(stats)
}
