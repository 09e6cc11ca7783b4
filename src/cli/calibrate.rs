//! `calibrate`: one fixed camera's pose relative to the robot base from a video's 2D
//! keypoints and its joint readings ([`robokeygen::fit::calibrate`]).

use super::RobotArgs;
use anyhow::{bail, Context, Result};
use robokeygen::data::dream::{read_frame, scan_dataset, LengthUnit};
use robokeygen::fit::calibrate::{bootstrap, calibrate_static_annealed, rotation_deg, CalibFrame};
use robokeygen::data::joint_log::JointSource;
use robokeygen::lift::input::{frame_input, frame_uv};
use robokeygen::lift::LiftOptions;
use std::path::PathBuf;

/// What `calibrate` and `adapt` read about the video itself: its joints, the fixed camera,
/// the held-out share and the calibration's robust refits.
#[derive(clap::Args, Debug, Clone)]
pub struct VideoArgs {
    /// Where the joint readings come from: `dataset` (each frame's `sim_state.joints`), or a
    /// file of readings over time (CSV `time,<joint>,...` or JSON lines; `data::joint_log`)
    /// matched to each frame's `timestamp`; `adapt` also takes `none` (no readings: the
    /// pipeline's own well-fitted answers are the labels).
    #[arg(long, default_value = "dataset")]
    pub joints: String,
    /// One pose for the whole video (the camera did not move). Required: a pose per frame
    /// with the joints known is `robokeygen lift --joints-from-dataset`.
    #[arg(long = "static")]
    pub fixed: bool,
    /// Leave the last share of the video's frames (time order) out: `calibrate` fits
    /// without them and reports its error on them; `adapt` never reads them, so that they
    /// can score the adapted weights.
    #[arg(long, default_value_t = 0.0)]
    pub holdout: f64,
    /// After the fit at the robust loss's scale of 8 px per 640 px of width, fit again at each
    /// of these smaller scales in turn (e.g. `4,2`): keypoints a few pixels off stop pulling.
    #[arg(long, value_delimiter = ',')]
    pub anneal_px: Vec<f64>,
}

impl VideoArgs {
    /// The checks both commands make: `--static` given (with joint readings), the held-out
    /// share in [0, 1).
    pub fn check(&self, cmd: &str) -> Result<()> {
        // without joint readings (adapt) the camera may move: each frame is its own answer
        if !self.fixed && self.joints != "none" {
            bail!("{cmd}: pass --static (one pose for the whole video); a pose per frame with known joints is `robokeygen lift --joints-from-dataset`");
        }
        if !(0.0..1.0).contains(&self.holdout) {
            bail!("{cmd} --holdout {}: expected a share in [0, 1)", self.holdout);
        }
        Ok(())
    }
}

#[derive(clap::Args, Debug)]
pub struct CalibrateArgs {
    /// DREAM folder in time order: with --weights, the video itself (its images are
    /// detected first); without, a folder whose `projected_location`s are the 2D keypoints
    /// (the copy `robokeygen detect DIR --write-dream COPY` writes, or labelled frames).
    pub dataset: PathBuf,
    /// Detect the video's keypoints first (online) with this weights folder; the lines and
    /// the DREAM copy go to OUT's name with `.detections` added, which must not exist yet.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "auto")]
    pub backend: robokeygen::lift::Backend,
    #[command(flatten)]
    pub video: VideoArgs,
    /// Random rotations each frame's own fit starts from.
    #[arg(long, default_value_t = 20)]
    pub starts: usize,
    /// Refits on resampled frames for the uncertainty (0: none).
    #[arg(long, default_value_t = 50)]
    pub bootstrap: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output JSON: the base's pose in the camera frame, its uncertainty, each frame's error.
    #[arg(long)]
    pub out: PathBuf,
    /// Camera frame id for the printed ROS static_transform_publisher line.
    #[arg(long, default_value = "camera_color_optical_frame")]
    pub camera_frame: String,
    #[command(flatten)]
    pub robot: RobotArgs,
}

pub fn calibrate(a: CalibrateArgs) -> Result<()> {
    use rand::SeedableRng;
    a.video.check("calibrate")?;
    let robot = a.robot.load()?;
    let joints = JointSource::parse(&a.video.joints, &robot)?;
    let source = match &a.weights {
        Some(w) => detect_first(&robot, &a, w)?,
        None => a.dataset.clone(),
    };
    let ds = scan_dataset(&source)?;
    let mut names = Vec::new();
    let mut frames = Vec::new();
    let mut truth = None;
    let all = vec![true; robot.keypoints.len()];
    for seq in &ds.sequences {
        for fr in &seq.frames {
            let frame = read_frame(&fr.path, LengthUnit::M)?;
            let q = joints.joints(&robot, &frame, &fr.path)?;
            truth = truth.or(frame.pose());
            names.push(fr.name.clone());
            // the detector's confidences weigh the points as the lifter's fits weigh them
            let (uv, weight) = match frame_input(&robot, &seq.intrinsics, &frame, &all, 0) {
                Ok(input) => (input.uv.clone(), LiftOptions::default().point_weights(&input)),
                Err(_) => (frame_uv(&robot, &frame), Vec::new()),
            };
            frames.push(CalibFrame { intrinsics: seq.intrinsics, uv, weight, q });
        }
    }
    let used = ((frames.len() as f64) * (1.0 - a.video.holdout)).round() as usize;
    if used < 2 {
        bail!("{}: {} frame(s) to fit after --holdout {}; a static calibration needs at least 2", a.dataset.display(), used, a.video.holdout);
    }
    let fit_frames = &frames[..used];
    let t0 = std::time::Instant::now();
    let mut rng = rand::rngs::StdRng::seed_from_u64(a.seed);
    let fit = calibrate_static_annealed(&robot, fit_frames, a.starts, &a.video.anneal_px, &mut rng).with_context(|| source.display().to_string())?;
    let unc = if a.bootstrap > 0 { Some(bootstrap(&robot, fit_frames, &fit.pose, a.bootstrap, a.seed ^ 0x5eed)?) } else { None };
    let q = glam::DQuat::from_mat3(&fit.pose.matrix3).normalize();
    let t = fit.pose.translation;
    let let_go: Vec<&String> = names.iter().zip(&fit.let_go).filter(|(_, &g)| g).map(|(n, _)| n).collect();
    let held_out = robokeygen::fit::calibrate::frame_errors(&robot, &frames[used..], &fit.pose);
    // NaN (null in the JSON) with no held-out frame that has a keypoint
    let held_out_median = robokeygen::eval::quantiles(held_out.into_iter().filter(|e| e.is_finite()).collect(), [0.5])[0];
    // how far apart the two poses put the keypoints, over every frame (fitted and held out)
    let apart_px = |p: &glam::DAffine3| {
        let d: Vec<f64> = frames
            .iter()
            .flat_map(|f| {
                let (a, b) = (robot.model_points_cam(p, &f.q), robot.model_points_cam(&fit.pose, &f.q));
                let scale = 640.0 / f.intrinsics.width as f64;
                a.into_iter().zip(b).map(move |(x, y)| (f.intrinsics.project(x) - f.intrinsics.project(y)).length() * scale).collect::<Vec<_>>()
            })
            .filter(|e| e.is_finite())
            .collect();
        robokeygen::eval::quantiles(d, [0.5, 0.9])
    };
    let vs_dataset = truth.map(|p| {
        let px = apart_px(&p);
        serde_json::json!({"translation_m": (p.translation - t).length(), "rotation_deg": rotation_deg(&p, &fit.pose), "keypoints_median_px": px[0], "keypoints_p90_px": px[1]})
    });
    let ros = format!(
        "rosrun tf2_ros static_transform_publisher {:.6} {:.6} {:.6} {:.6} {:.6} {:.6} {:.6} {} {}",
        t.x, t.y, t.z, q.x, q.y, q.z, q.w, a.camera_frame, robot.chain.links.first().map_or("base", |l| l.as_str())
    );
    let out = serde_json::json!({
        "translation": t.to_array(),
        "quaternion_xyzw": [q.x, q.y, q.z, q.w],
        "meaning": "the robot base's pose in the camera frame (OpenCV axes: x right, y down, z forward), metres",
        "uncertainty": unc,
        "frames_fitted": used,
        "frames_held_out": frames.len() - used,
        "rms_px": fit.rms_px,
        "frame_median_px": names[..used].iter().zip(&fit.frame_px).map(|(n, e)| (n.clone(), serde_json::json!(e))).collect::<serde_json::Map<_, _>>(),
        "let_go": let_go,
        "held_out_median_px": held_out_median,
        "vs_dataset_pose": vs_dataset,
        "ros_static_transform_publisher": ros,
        "command": super::command_line(),
        "wall_s": t0.elapsed().as_secs_f64(),
    });
    robokeygen::util::write_atomic(&a.out, serde_json::to_string_pretty(&out)?.as_bytes())?;
    outln!("calibrate: {used} frames fitted ({} let go), RMS {:.2} px; base in the camera frame t = [{:.4}, {:.4}, {:.4}] m, q_xyzw = [{:.5}, {:.5}, {:.5}, {:.5}]", let_go.len(), fit.rms_px, t.x, t.y, t.z, q.x, q.y, q.z, q.w);
    if let Some(u) = unc {
        outln!("uncertainty ({} resamples of the frames): {:.4} m, {:.3} deg", u.reps, u.translation_m, u.rotation_deg);
    }
    if let Some(v) = &vs_dataset {
        let f = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
        outln!("against the dataset's own pose: {:.4} m, {:.3} deg; the keypoints {:.2} px apart (median, per 640 px of width; 90th percentile {:.2})", f("translation_m"), f("rotation_deg"), f("keypoints_median_px"), f("keypoints_p90_px"));
    }
    if frames.len() > used {
        outln!("held-out frames ({}): median pixel error {held_out_median:.2} px at this pose", frames.len() - used);
    }
    outln!("{ros}");
    outln!("-> {}", a.out.display());
    Ok(())
}

/// Online detections of the video at `DIR.detections/` beside `a.out`: `keypoints.jsonl`
/// and the DREAM copy `dream/` whose `projected_location`s they are; returns the copy.
fn detect_first(robot: &robokeygen::robot::RobotModel, a: &CalibrateArgs, weights: &std::path::Path) -> Result<PathBuf> {
    use robokeygen::data::resume::OutputOptions;
    use robokeygen::detect::run::{detect_dataset, DetectMode, DetectRun};
    let mut dir = a.out.clone().into_os_string();
    dir.push(".detections");
    let dir = PathBuf::from(dir);
    if dir.exists() {
        bail!("{}: already exists; calibrate --weights writes its detections there (remove it, or calibrate that folder's dream/ without --weights)", dir.display());
    }
    std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let detector = robokeygen::detect::Detector::load(weights, robot, a.backend)?;
    let (lines, copy) = (dir.join("keypoints.jsonl"), dir.join("dream"));
    let output = OutputOptions { resume: false, timings: false, per_sequence: false, shard: Default::default() };
    let run = DetectRun { dataset: &a.dataset, out: &lines, mode: DetectMode::Online, dream_out: Some(&copy), units: LengthUnit::M, output };
    let st = detect_dataset(robot, &detector, &run, || {})?;
    outln!("calibrate: detected {} frames ({} failed) with {} -> {}", st.frames, st.failed, weights.display(), dir.display());
    Ok(copy)
}
