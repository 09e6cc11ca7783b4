//! The whole pipeline behind one call: RGB frame -> 2D keypoints (detector) -> NCCS ->
//! diffusion lift -> joint angles -> pose fit -> refinement.
//!
//! ```no_run
//! use robokeygen::estimate::{Estimator, Frame};
//! use robokeygen::lift::{builtin_weights_dir, Backend};
//! use robokeygen::robot::RobotModel;
//!
//! // first thing in main, before other threads: the CPU path's thread count and allocator
//! robokeygen::cpu::tune_process();
//! let est = Estimator::load(&builtin_weights_dir(), &RobotModel::builtin_panda_dir(), Backend::Auto)?;
//! let rgb = image::open("frame.png")?.to_rgb8();
//! let k = robokeygen::camera::Intrinsics::preset("xbox62")?;
//! let e = est.estimate(&Frame { rgb, intrinsics: k, id: 0 })?;
//! println!("base at {:?}, joints {:?}, residual {:.1} px", e.pose.translation, e.joints, e.residual_px);
//!
//! // online: each frame starts from the previous one's 2D and 3D estimates
//! let mut track = est.tracker();
//! # let frames: Vec<Frame> = Vec::new();
//! for f in &frames {
//!     let e = track.estimate(f)?;
//! }
//! # Ok::<(), anyhow::Error>(())
//! ```
//!
//! - [`bench`]: time per frame through this API (the Python package's reference).
//! - [`overlay`]: the estimate drawn over its frame.
//! - [`run`]: a DREAM folder or a folder of images to prediction lines (and overlays).

pub mod bench;
pub mod overlay;
pub mod run;

use crate::camera::Intrinsics;
use crate::detect::{Detection, Detector};
use crate::lift::{Backend, FrameInput, LiftModels, LiftOptions, Lifter, Mode, TrackState};
use crate::robot::{PackageMap, RobotModel};
use anyhow::{Context, Result};
use glam::{DAffine3, DVec2, DVec3};
use std::path::Path;
use std::time::Instant;

/// One RGB image and its camera.
#[derive(Debug, Clone)]
pub struct Frame {
    pub rgb: image::RgbImage,
    pub intrinsics: Intrinsics,
    /// Identity of the frame for its sampler noise (e.g. its index in a dataset): frames
    /// with different ids draw independent noise, and one id always the same.
    pub id: u64,
}

/// What the pipeline says about a frame.
#[derive(Debug, Clone)]
pub struct Estimate {
    /// T_cam_base: robot base -> camera.
    pub pose: DAffine3,
    /// Joint angles, the robot's DOF order.
    pub joints: Vec<f64>,
    /// Detected keypoints, image pixels, model-point order.
    pub keypoints_2d: Vec<DVec2>,
    /// Model points in the camera frame from the pose and joints, metres.
    pub keypoints_3d: Vec<DVec3>,
    /// Detector confidence per keypoint, [0, 1].
    pub confidence: Vec<f32>,
    /// Spread of the lifted candidates, metres.
    pub spread_m: f64,
    /// RMS reprojection error of the fitted robot against the detections, pixels.
    pub residual_px: f64,
    /// Milliseconds per stage: detect, then the lifting stages, then total.
    pub ms: Vec<(String, f64)>,
    /// Whether this frame used the previous frame's estimates.
    pub tracked: bool,
}

pub struct Estimator {
    pub robot: RobotModel,
    pub detector: Detector,
    pub models: LiftModels,
    /// Lifting options for single frames; the tracker uses the same with `Mode::Online`
    /// (relock off, see [`Estimator::load`]).
    pub opts: LiftOptions,
    /// When the tracker drops its track.
    pub track: TrackLimits,
    /// The device both stages run on (None: the CPU).
    gpu: Option<std::sync::Arc<crate::gpu::GpuContext>>,
}

/// When online estimation drops its track, so that the next frame starts afresh.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackLimits {
    /// Mean detector confidence below this.
    pub confidence: f32,
    /// Candidates spread wider than this, metres. Off by default: the shipped score
    /// network's candidates spread 0.2-0.27 m even where the refined answer is right
    /// (docs/results-lift.md, Table F), so with a 5 cm limit no frame was ever tracked.
    pub spread_m: f64,
    /// Reprojection residual above this, pixels per 640 px of width. The default is the
    /// lifter's own refusal limit ([`LiftOptions::max_residual_px`]), so the track follows
    /// the answers the lifter gives: on the rendered test sets the residual against
    /// detected keypoints has a median of 12-14 and a 90th percentile of 27-33 px per 640
    /// (xbox62 online AUC: 1.58 dropping at 40, 1.66 at 50, 2.01 never dropping; all of it
    /// within the current detector's noise).
    pub residual_px: f64,
}

impl Default for TrackLimits {
    fn default() -> Self {
        TrackLimits { confidence: crate::detect::detector::LOST_CONFIDENCE, spread_m: f64::INFINITY, residual_px: LiftOptions::default().max_residual_px }
    }
}

impl Estimator {
    /// `weights_dir` holds detector.*, lift.* and angles.*; `robot_dir` robot.json + URDF.
    pub fn load(weights_dir: &Path, robot_dir: &Path, backend: Backend) -> Result<Estimator> {
        Estimator::for_robot(weights_dir, RobotModel::load(robot_dir, &PackageMap::from_env())?, backend)
    }

    /// [`Estimator::load`] for a robot already loaded (with its own package map).
    pub fn for_robot(weights_dir: &Path, robot: RobotModel, backend: Backend) -> Result<Estimator> {
        // one device for both stages
        let ctx = crate::lift::models::gpu_context(backend)?;
        let detector = Detector::load_on_context(weights_dir, &robot, ctx.clone()).with_context(|| format!("{}: the detector", weights_dir.display()))?;
        let models = LiftModels::load_on_context(weights_dir, &robot, ctx.clone()).with_context(|| format!("{}: the lifting networks", weights_dir.display()))?;
        // No relock: with detected keypoints the lifter's 3 px relock fired on nearly every
        // tracked frame, lifting it a second time from noise, and bought nothing (online
        // xbox62 / rs70: AUC 3.14 / 2.47 with it, 3.20 / 2.86 without, at 6.1 / 5.7 against
        // 12.5 / 11.8 frames/s). A lost track is dropped by the tracker's own limits.
        let opts = LiftOptions { relock_px: 0.0, ..LiftOptions::per_frame() };
        Ok(Estimator { robot, detector, models, opts, track: TrackLimits::default(), gpu: ctx })
    }

    /// The GPU both stages run on, when the GPU backend was chosen. After device loss every
    /// call fails with [`crate::gpu::DEVICE_LOST`] in its error: load a new Estimator.
    pub fn gpu_context(&self) -> Option<&std::sync::Arc<crate::gpu::GpuContext>> {
        self.gpu.as_ref()
    }

    /// A frame on its own.
    pub fn estimate(&self, frame: &Frame) -> Result<Estimate> {
        self.run(frame, None, None)
    }

    /// Online estimation over a sequence.
    pub fn tracker(&self) -> Tracker<'_> {
        Tracker { est: self, prev: None, limits: self.track }
    }

    fn run(&self, frame: &Frame, prior_2d: Option<&[DVec2]>, prev: Option<&TrackState>) -> Result<Estimate> {
        frame.intrinsics.validate("frame intrinsics")?;
        if (frame.rgb.width(), frame.rgb.height()) != (frame.intrinsics.width, frame.intrinsics.height) {
            anyhow::bail!(
                "frame: image is {}x{}; the intrinsics say {}x{}",
                frame.rgb.width(), frame.rgb.height(), frame.intrinsics.width, frame.intrinsics.height
            );
        }
        let t0 = Instant::now();
        let det: Detection = self.detector.detect(&frame.rgb, prior_2d)?;
        let detect_ms = t0.elapsed().as_secs_f64() * 1e3;
        let mode = if prev.is_some() { Mode::Online } else { Mode::Single };
        let lifter = Lifter::new(&self.robot, &self.models, LiftOptions { mode, ..self.opts.clone() })?;
        let input = FrameInput { alt: det.second.clone(), confidence: det.confidence.clone(), intrinsics: frame.intrinsics, uv: det.uv.iter().map(|p| Some(*p)).collect(), id: frame.id, joints: None };
        let lifted = lifter.lift(std::slice::from_ref(&input), &[prev.cloned()]).pop().context("lifter: no result")??;
        let mut ms = vec![("detect".to_string(), detect_ms)];
        ms.extend(lifted.ms.named().into_iter().filter(|(n, _)| n != "total"));
        ms.push(("total".into(), t0.elapsed().as_secs_f64() * 1e3));
        Ok(Estimate {
            keypoints_3d: self.robot.model_points_cam(&lifted.pose, &lifted.q),
            pose: lifted.pose,
            joints: lifted.q,
            keypoints_2d: det.uv,
            confidence: det.confidence,
            spread_m: lifted.spread_m,
            residual_px: lifted.residual_px,
            ms,
            tracked: prev.is_some(),
        })
    }
}

/// Online mode: carries the previous frame's 2D keypoints (the detector's crop and prior)
/// and its pose and joints (the lift's warm start). Tracking is lost, and the next frame
/// starts afresh, when the mean detector confidence, the candidate spread or the
/// reprojection residual passes its threshold, or a frame fails.
pub struct Tracker<'a> {
    est: &'a Estimator,
    prev: Option<(Vec<DVec2>, TrackState)>,
    pub limits: TrackLimits,
}

impl Tracker<'_> {
    pub fn reset(&mut self) {
        self.prev = None;
    }

    pub fn is_tracking(&self) -> bool {
        self.prev.is_some()
    }

    pub fn estimate(&mut self, frame: &Frame) -> Result<Estimate> {
        let prev = self.prev.take();
        let r = self.est.run(frame, prev.as_ref().map(|p| p.0.as_slice()), prev.as_ref().map(|p| &p.1));
        self.follow(&run::estimate_line(&self.est.robot, "", &r, false), &frame.intrinsics);
        r
    }

    /// Takes the next frame's start from a prediction line (what [`Tracker::estimate`] does
    /// with its own answer, and what a resumed run does with the last line written): the
    /// line's numbers are the ones that are carried, so an unbroken and a resumed run track
    /// alike. Tracking is lost on a failed frame or one past a threshold.
    /// `intrinsics` are the frame's (the residual limit is per 640 px of its width).
    pub fn follow(&mut self, line: &crate::data::preds::Prediction, intrinsics: &Intrinsics) {
        let l = self.limits;
        self.prev = (|| {
            let keep = line.confidence? as f32 >= l.confidence && line.spread_m? <= l.spread_m && line.residual_px? <= intrinsics.noise_px(l.residual_px);
            if !keep {
                return None;
            }
            let kps = line.keypoints_2d.as_ref()?;
            if kps.len() != self.est.robot.keypoints.len() {
                return None;
            }
            let uv = kps.iter().map(|(_, p)| DVec2::new(p[0], p[1])).collect();
            Some((uv, TrackState::from_line(&self.est.robot, line)?))
        })();
    }
}
