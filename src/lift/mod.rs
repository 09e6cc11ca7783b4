//! Lifting, end to end on the CPU reference: 2D keypoints + intrinsics -> NCCS ->
//! K diffusion candidates -> joint angles -> pose fit -> reprojection refinement.
//!
//! [`Lifter::lift`] runs a batch of independent frames (or of independent videos, one
//! frame each, in online mode) through the stages; each stage's time is recorded.

pub mod input;
pub mod models;
pub mod bench;
pub mod run;
pub mod scale;
pub(crate) mod select;

pub use input::{frame_input, frame_joints, point_mask};
pub use models::{builtin_weights_dir, Backend, LiftModels};
pub use select::{sweep_gate_px, SWEEP_GATE_MIN_FRAMES};

use crate::camera::Intrinsics;
use crate::diffusion::{ddim_sample_flat, ode_sample, DdimConfig, OdeConfig, SampleInit};
use crate::fit::{multistart, Observation, PoseFitMethod, RefineConfig, RobustLoss, SequentialIk, DEFAULT_POSE_FIT};
use crate::nn::cond::condition_row_in;
use crate::robot::RobotModel;
use anyhow::{bail, Result};
use candle_core::Tensor;
use glam::{DAffine3, DVec2, DVec3};
use std::time::Instant;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Mode {
    /// Every frame on its own, from pure noise.
    Single,
    /// Each frame starts from the previous frame's estimate (sorted frames of one folder).
    Online,
}

/// How the K candidates are drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Sampler {
    /// DDIM over a fixed time grid (the default; also on the GPU).
    Ddim,
    /// The probability-flow ODE with adaptive Dormand-Prince steps (CPU reference only).
    Ode { rtol: f64, atol: f64 },
}

/// The answer of a frame lifted without refinement (`LiftOptions::refine` off).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Unrefined {
    /// The paper's: the candidates' mean, the angle network's joints and a rigid fit.
    Mean,
    /// The mean and every candidate, each fitted to its own 3D points (the angle network
    /// and closed-form IK, then LM on those points); the fit that reprojects best onto the
    /// 2D keypoints is the answer. The 2D only chooses: no step moves a pose toward it.
    Chosen,
}

#[derive(Debug, Clone)]
pub struct LiftOptions {
    pub mode: Mode,
    pub sampler: Sampler,
    /// Candidates per frame.
    pub k: usize,
    /// DDIM steps from pure noise (single-frame mode, and the first frame online).
    pub steps: usize,
    pub eta: f64,
    pub seed: u64,
    /// Online mode: diffusion time the previous estimate is noised to, and steps from there.
    pub online_t: f64,
    pub online_steps: usize,
    /// Refine by reprojection LM (off: the paper's pipeline).
    pub refine: bool,
    /// Without refinement, which answer a frame gets.
    pub unrefined: Unrefined,
    pub fit: PoseFitMethod,
    /// Hypotheses refined per frame, best initial reprojection error first (0: all of them:
    /// the mean, the K candidates and, online, the previous frame).
    pub refine_top: usize,
    pub huber_px: f64,
    /// The refinement's robust loss on pixel errors, at scale `huber_px`.
    pub loss: RobustLoss,
    /// The loss of a last refinement of the chosen answer, at scale `polish_px` (None: no
    /// such pass; online, it is the loss of the pull toward the previous frame). Cauchy,
    /// whose pull fades beyond its scale, lets a keypoint the detector put on the wrong
    /// part of the arm go once the fit is near an answer; from a poor start it could let
    /// good points go too, so it comes last. On the detections of the rendered test sets
    /// (`robokeygen lift runs/det/detected-CAM-MODE --polish cauchy --polish-px P`), 5 px
    /// gained on all six camera and mode pairs, 3 px lost on two.
    pub polish: Option<RobustLoss>,
    pub polish_px: f64,
    /// Online prior weights per pixel of estimated 2D noise (pixels per radian / metre /
    /// radian at 1 px of noise; tuned on the noisy rs70 sequences, see docs/results.md).
    pub prior_rot: f64,
    pub prior_trans: f64,
    pub prior_q: f64,
    /// Online: answers reprojecting worse than this (pixels per 640 px of width) are lifted
    /// again from noise, the better kept (0 = never).
    pub relock_px: f64,
    /// Tie-break between refined answers: pixels of reprojection error one metre of mean
    /// distance to the lifted points is worth.
    pub select_px_per_m: f64,
    /// Weights of the fits from the detector's confidences, where a frame has them
    /// ([`FrameInput::confidence`]): `min(1, c / confidence_full)^confidence_power`
    /// ([`crate::fit::refine::confidence_weights`]; 0 = every point weighs 1). Chosen on
    /// the detector's check sets (docs/design-detect.md, "Confidence weights"): power 3 at
    /// full 0.7 raised the online AUC@0.1 by 3.1-8.7 points on every camera.
    pub confidence_power: f64,
    pub confidence_full: f64,
    /// Rounds of one-joint global sweeps after refinement (0 = off), see `fit::sweep`.
    pub sweep_rounds: usize,
    /// Sweeps run only on answers reprojecting worse than this (RMS pixels per 640 px of
    /// width; 0 = on every answer). Noisy frames within their noise gain nothing from a
    /// sweep, but on exact 2D a wrong basin can reproject within a pixel or two, under any
    /// such gate, so it is off by default (docs/design.md, "Online mode").
    pub sweep_px: f64,
    /// Sweeps run only on answers reprojecting worse than this many times the residual of
    /// the best tenth of their batch's answers ([`select::sweep_gate_px`]; 0 = off, the
    /// default). Faster on noisy batches, but a frame's answer then depends on the frames
    /// lifted beside it.
    pub sweep_noise: f64,
    /// Online: each frame first refines the previous frame's answer against its own
    /// keypoints, without drawing candidates ([`select::track`]); the answer is kept when it
    /// reprojects within this (RMS pixels per 640 px of width), and the frame is lifted as
    /// usual otherwise (0 = lift every frame). Only with refinement, and only on frames that
    /// observe at least `thorough_below` keypoints. On the noisy and exact test sets of
    /// docs/results-stages.md, 3 px keeps the frames after a sequence's first (all 380 on
    /// rs70), at the AUC of lifting every frame within 0.2 and 10-14 % of its time.
    pub track_px: f64,
    /// LM iterations of the 3D fit of each hypothesis (a start for the 2D refinement).
    pub fit3d_iters: usize,
    /// Final refinement's pull toward the candidates' mean (pixels per metre; 0 = off).
    pub anchor_px_per_m: f64,
    /// The optimisation-only baseline instead of lifting: the refinement solver from this
    /// many random starts (0 = off: lift).
    pub opt_starts: usize,
    /// Frames whose answer reprojects worse than `rescue_px` also get the optimisation-only
    /// search from this many random starts; the lower reprojection error wins (0 = off).
    pub rescue_starts: usize,
    /// Reprojection error (pixels per 640 px of width) above which the rescue search runs
    /// (0 = on every frame: a wrong minimum can reproject within a pixel or two, below any
    /// threshold that leaves noisy frames alone; see docs/results-lift.md).
    pub rescue_px: f64,
    /// Answers reprojecting worse than this after refinement (pixels per 640 px of width)
    /// are refused: the frame fails with the residual in its reason, since no pose of the
    /// robot explains those keypoints (0 = answer every frame).
    pub max_residual_px: f64,
    /// Frames observing fewer keypoints than this are lifted with [`LiftOptions::thorough`]
    /// (many candidates, every answer refined): few keypoints leave several poses that
    /// explain them, and only many candidates put one start in the right basin
    /// (docs/results-stages.md). 0: every frame with the settings above.
    pub thorough_below: usize,
}

/// Observed keypoints spanning less than this (pixels per 640 px of width) are refused: no
/// pose of the arm puts them all at one point.
pub const MIN_EXTENT_PX: f64 = 2.0;

impl LiftOptions {
    /// The settings for frames that observe few keypoints ([`LiftOptions::thorough_below`]):
    /// 30 candidates from 20 DDIM steps, each fitted in 15 iterations and refined.
    pub fn thorough(&self) -> LiftOptions {
        LiftOptions { k: 30, steps: 20, fit3d_iters: 15, refine_top: 0, thorough_below: 0, ..self.clone() }
    }

    /// Whether every candidate is a hypothesis of its own (fitted and scored), not only their
    /// mean: with refinement, or when the unrefined answer is chosen among them.
    pub fn fits_every_candidate(&self) -> bool {
        self.refine || self.unrefined == Unrefined::Chosen
    }

    /// The refinement's settings these options name (loss and its scale).
    pub fn refine_config(&self) -> RefineConfig {
        RefineConfig { huber_px: self.huber_px, loss: self.loss, ..Default::default() }
    }

    /// The fits' weight per model point for `frame` ([`LiftOptions::confidence_power`]);
    /// empty for all 1.
    pub fn point_weights(&self, frame: &FrameInput) -> Vec<f64> {
        crate::fit::refine::confidence_weights(&frame.confidence, self.confidence_power, self.confidence_full)
    }
}

/// The single-frame defaults: 2 candidates from 3 DDIM steps, and the sweeps on every
/// answer that is not exact. Each frame's answer is its own: its noise stream is its
/// content ([`FrameInput::content_id`]) and nothing of its batch-mates gates anything, so
/// a batch only makes it faster (docs/design.md, "One answer per frame"). The batch gate
/// that was the default before ([`LiftOptions::sweep_noise`]) is still an option, and
/// makes a frame's answer depend on the frames lifted with it.
impl Default for LiftOptions {
    fn default() -> Self {
        LiftOptions { k: 2, steps: 3, ..LiftOptions::per_frame() }
    }
}

impl LiftOptions {
    /// The defaults of an image's own lift (`estimate`, whose detection costs far more) and
    /// of a video's first frames (online): the single-frame defaults with better candidates,
    /// 3 from 10 steps (online, 2 from 3 on the first frames lost 2.5 AUC points on the
    /// exact rs70 sequences; docs/results-stages.md).
    pub fn per_frame() -> Self {
        LiftOptions {
            mode: Mode::Single,
            sampler: Sampler::Ddim,
            k: 3,
            steps: 10,
            eta: 1.0,
            seed: 0,
            online_t: 0.1,
            online_steps: 4,
            refine: true,
            unrefined: Unrefined::Mean,
            fit: DEFAULT_POSE_FIT,
            refine_top: 1,
            huber_px: 3.0,
            loss: RobustLoss::Huber,
            polish: Some(RobustLoss::Cauchy),
            polish_px: 5.0,
            prior_rot: 100.0,
            prior_trans: 50.0,
            prior_q: 10.0,
            anchor_px_per_m: 0.0,
            fit3d_iters: 5,
            confidence_power: 3.0,
            confidence_full: 0.7,
            sweep_rounds: 2,
            sweep_px: 0.0,
            sweep_noise: 0.0,
            track_px: 3.0,
            select_px_per_m: 5.0,
            relock_px: 3.0,
            opt_starts: 0,
            rescue_starts: 0,
            rescue_px: 3.0,
            max_residual_px: 50.0,
            thorough_below: 12,
        }
    }

    /// Online mode with the defaults of [`LiftOptions::per_frame`].
    pub fn online() -> Self {
        LiftOptions { mode: Mode::Online, ..LiftOptions::per_frame() }
    }
}

/// One frame's input: intrinsics and the pixel position of each model point (None = missing).
#[derive(Debug, Clone)]
pub struct FrameInput {
    pub intrinsics: Intrinsics,
    pub uv: Vec<Option<DVec2>>,
    /// A second guess per model point for the fits (e.g. the detector's second peak), or
    /// empty for none ([`crate::fit::Observation::alt`]); the network sees `uv` only.
    pub alt: Vec<Option<DVec2>>,
    /// The detector's confidence per model point in [0, 1], or empty for none: the fits
    /// weigh points by it ([`LiftOptions::confidence_power`]); the network sees `uv` only.
    pub confidence: Vec<f32>,
    /// Identity of the frame for its noise stream in online mode (e.g. its index in the
    /// video). Single-frame, the stream is the frame's own ([`FrameInput::content_id`]).
    pub id: u64,
    /// Known joint angles (robot DOF order): only the base pose is estimated.
    pub joints: Option<Vec<f64>>,
}

impl FrameInput {
    /// A hash of what the sampler reads of this frame (intrinsics and keypoints):
    /// single-frame, its noise stream, so that the same frame gets the same candidates, and
    /// so the same answer, wherever it sits (alone, in a batch of others, in another folder,
    /// from Python or the command line). What only the fits read (second guesses,
    /// confidences, known joints) is left out: it changes the answer through the fits alone,
    /// so that confidences that weigh every point 1 answer as none do.
    pub fn content_id(&self) -> u64 {
        // FNV-1a over the bit patterns: stable across runs and platforms, unlike std's hasher.
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |x: u64| {
            for b in x.to_le_bytes() {
                h = (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3);
            }
        };
        let k = &self.intrinsics;
        for v in [k.fx, k.fy, k.cx, k.cy, k.width as f64, k.height as f64] {
            eat(v.to_bits());
        }
        eat(self.uv.len() as u64);
        for p in &self.uv {
            match p {
                Some(p) => [1, p.x.to_bits(), p.y.to_bits()].into_iter().for_each(&mut eat),
                None => eat(0),
            }
        }
        // three zeros where the hash's first version ate the (empty) second guesses,
        // confidences and joints of the measured sets, so that docs/results-stages-gate.md
        // stands as measured
        [0, 0, 0].into_iter().for_each(&mut eat);
        h
    }

    /// The fits' view of this frame: its keypoints (and second guesses) weighed by
    /// `weight` ([`LiftOptions::point_weights`]), with no 3D anchor.
    pub fn observation<'a>(&'a self, weight: &'a [f64]) -> Observation<'a> {
        Observation { alt: &self.alt, weight, intrinsics: &self.intrinsics, uv: &self.uv, anchor: None }
    }
}

/// Milliseconds per stage for one frame (batch time shared evenly over its frames).
#[derive(Debug, Clone, Copy, Default)]
pub struct StageTimes {
    pub sampler: f64,
    pub angles: f64,
    pub fit: f64,
    pub refine: f64,
}

impl std::ops::AddAssign for StageTimes {
    fn add_assign(&mut self, o: StageTimes) {
        self.sampler += o.sampler;
        self.angles += o.angles;
        self.fit += o.fit;
        self.refine += o.refine;
    }
}

impl StageTimes {
    pub fn total(&self) -> f64 {
        self.sampler + self.angles + self.fit + self.refine
    }
    pub fn named(&self) -> Vec<(String, f64)> {
        vec![("sampler".into(), self.sampler), ("angles".into(), self.angles), ("fit".into(), self.fit), ("refine".into(), self.refine), ("total".into(), self.total())]
    }
}

/// What a frame gets.
#[derive(Debug, Clone)]
pub struct Lifted {
    pub pose: DAffine3,
    pub q: Vec<f64>,
    /// Metric keypoints in the camera frame from the pose and joints.
    pub metric_cam: Vec<DVec3>,
    /// Mean distance of the candidates from their mean, metres (0 when none were drawn: an
    /// online frame kept from tracking).
    pub spread_m: f64,
    /// RMS reprojection error of the observed keypoints, pixels.
    pub residual_px: f64,
    /// Score-network evaluations for this frame (steps x K).
    pub nfe: usize,
    pub ms: StageTimes,
}

/// What online mode carries from one frame to the next.
#[derive(Debug, Clone)]
pub struct TrackState {
    pub pose: DAffine3,
    pub q: Vec<f64>,
    /// The answer's RMS reprojection error, pixels (None where a line does not say): the
    /// next frame's tracking takes its noise level from it ([`select::track`]).
    pub residual_px: Option<f64>,
}

impl TrackState {
    /// What a written prediction line carries to the next frame (the pose through its
    /// quaternion, the joints by name); None for a failed frame. Online runs follow the
    /// line rather than the in-memory answer, so a resumed run goes on exactly as an
    /// unbroken one.
    pub fn from_line(robot: &RobotModel, p: &crate::data::preds::Prediction) -> Option<TrackState> {
        if !p.ok {
            return None;
        }
        let q = robot.chain.dof_names().iter().map(|n| p.joint(n)).collect::<Option<Vec<f64>>>()?;
        Some(TrackState { pose: p.pose()?, q, residual_px: p.residual_px.filter(|r| r.is_finite() && *r >= 0.0) })
    }
}

pub struct Lifter<'a> {
    pub robot: &'a RobotModel,
    pub models: &'a LiftModels,
    pub opts: LiftOptions,
    ik: SequentialIk,
}

impl<'a> Lifter<'a> {
    pub fn new(robot: &'a RobotModel, models: &'a LiftModels, opts: LiftOptions) -> Result<Self> {
        if opts.k == 0 || opts.steps == 0 || opts.online_steps == 0 {
            bail!("k, steps and online steps must be at least 1");
        }
        if !(opts.confidence_power.is_finite() && opts.confidence_power >= 0.0 && opts.confidence_full.is_finite() && opts.confidence_full > 0.0) {
            bail!("confidence power = {}, full = {}: expected a finite power >= 0 and full > 0", opts.confidence_power, opts.confidence_full);
        }
        if !(opts.online_t > 0.0 && opts.online_t <= 1.0) {
            bail!("online t = {}: expected 0 < t <= 1", opts.online_t);
        }
        Ok(Lifter { robot, models, opts, ik: SequentialIk::new(robot) })
    }

    fn check(&self, f: &FrameInput) -> Result<()> {
        f.intrinsics.validate("intrinsics")?;
        let n = self.robot.keypoints.len();
        if f.uv.len() != n {
            bail!("expected {n} keypoint slots, got {}", f.uv.len());
        }
        let seen = f.uv.iter().flatten().count();
        if let Some(p) = f.uv.iter().chain(&f.alt).flatten().find(|p| !p.is_finite()) {
            bail!("keypoint at {p}: expected finite pixel coordinates");
        }
        if !(f.alt.is_empty() || f.alt.len() == n) {
            bail!("second guesses: expected none or {n} keypoint slots, got {}", f.alt.len());
        }
        if seen < 4 {
            bail!("only {seen} keypoints observed; at least 4 are needed");
        }
        let k = &f.intrinsics;
        let name = |i: usize| self.robot.keypoints.points[i].names[0].as_str();
        if let Some((i, p)) = f.uv.iter().enumerate().find_map(|(i, p)| p.filter(|p| input::out_of_reach(k, *p)).map(|p| (i, p))) {
            bail!("keypoint {:?} at ({:e}, {:e}) px lies more than {} image sizes outside the {}x{} image: no view of the robot puts it there", name(i), p.x, p.y, input::MAX_OUTSIDE_IMAGE_SIZES, k.width, k.height);
        }
        let (lo, hi) = f.uv.iter().flatten().fold((DVec2::INFINITY, DVec2::NEG_INFINITY), |(lo, hi), p| (lo.min(*p), hi.max(*p)));
        let extent = (hi - lo).max_element();
        if extent < k.noise_px(MIN_EXTENT_PX) {
            bail!("the {seen} observed keypoints span {extent:.2} px (under {:.2} px): no pose of the robot puts them all at one point", k.noise_px(MIN_EXTENT_PX));
        }
        if let Some(q) = &f.joints {
            if q.len() != self.robot.dof() || q.iter().any(|v| !v.is_finite()) {
                bail!("known joints: expected {} finite angles, got {:?}", self.robot.dof(), q);
            }
        }
        Ok(())
    }

    /// Lifts a batch. `prev[i]` is frame i's track state in online mode (None on a first frame,
    /// or in single-frame mode). A frame with bad input gets its own error; the rest go on.
    pub fn lift(&self, frames: &[FrameInput], prev: &[Option<TrackState>]) -> Vec<Result<Lifted>> {
        assert_eq!(frames.len(), prev.len(), "one track state per frame");
        if self.opts.opt_starts > 0 {
            return frames.iter().map(|f| self.refuse_unexplained(self.check(f).and_then(|_| self.optimise_only(f, self.opts.opt_starts)), f)).collect();
        }
        let mut out: Vec<Option<Result<Lifted>>> = frames.iter().map(|f| self.check(f).err().map(Err)).collect();
        let online = self.opts.mode == Mode::Online;
        let tried = self.track(frames, prev, &mut out);
        // Frames that start from noise and frames that start from their previous estimate
        // run as two batches (different time grids).
        let mut groups: [Vec<usize>; 2] = [Vec::new(), Vec::new()];
        for i in 0..frames.len() {
            if out[i].is_none() {
                groups[(online && prev[i].is_some()) as usize].push(i);
            }
        }
        // built only when a batch has sparse frames (it clones the IK solver)
        let thorough = std::cell::OnceCell::new();
        let sparse = |i: &usize| frames[*i].uv.iter().flatten().count() < self.opts.thorough_below;
        let runs = groups.iter().enumerate().flat_map(|(warm, idx)| {
            let (few, many): (Vec<usize>, Vec<usize>) = idx.iter().partition(|i| sparse(i));
            [(warm, few, true), (warm, many, false)]
        });
        for (warm, idx, is_sparse) in runs {
            if idx.is_empty() {
                continue;
            }
            let lifter = if is_sparse { thorough.get_or_init(|| Lifter { opts: self.opts.thorough(), ik: self.ik.clone(), ..*self }) } else { self };
            match lifter.lift_group(frames, prev, &idx, warm == 1) {
                Ok(results) => {
                    for (i, r) in idx.iter().zip(results) {
                        // a tracking try that was not kept still took its time
                        out[*i] = Some(r.map(|mut l| {
                            l.ms.refine += tried[*i];
                            l
                        }));
                    }
                }
                Err(e) => {
                    for i in &idx {
                        out[*i] = Some(Err(anyhow::anyhow!("{e:#}")));
                    }
                }
            }
        }
        self.relock(frames, &groups[1], &mut out);
        self.rescue(frames, &mut out);
        out.into_iter().zip(frames).map(|(r, f)| self.refuse_unexplained(r.expect("every frame answered"), f)).collect()
    }

    /// Online frames that keep their tracked answer ([`LiftOptions::track_px`]) get it in
    /// `out`; returns the milliseconds spent on each frame whose tracked answer was not kept.
    /// Not without refinement (tracking is a refinement), nor on frames with few keypoints,
    /// where a wrong pose can explain them as well as the right one and a track that took it
    /// would keep it.
    fn track(&self, frames: &[FrameInput], prev: &[Option<TrackState>], out: &mut [Option<Result<Lifted>>]) -> Vec<f64> {
        let mut tried = vec![0.0; frames.len()];
        if self.opts.mode != Mode::Online || self.opts.track_px <= 0.0 || !self.opts.refine {
            return tried;
        }
        for (i, f) in frames.iter().enumerate() {
            let (None, Some(p)) = (&out[i], &prev[i]) else { continue };
            if f.uv.iter().flatten().count() < self.opts.thorough_below {
                continue;
            }
            match select::track(self, f, p) {
                Ok(l) if l.residual_px <= f.intrinsics.noise_px(self.opts.track_px) => out[i] = Some(Ok(l)),
                Ok(l) => tried[i] = l.ms.refine,
                Err(_) => {}
            }
        }
        tried
    }

    /// An answer whose residual after refinement is far beyond any noise level is no answer.
    fn refuse_unexplained(&self, r: Result<Lifted>, f: &FrameInput) -> Result<Lifted> {
        let limit = f.intrinsics.noise_px(self.opts.max_residual_px);
        match r {
            Ok(l) if self.opts.max_residual_px > 0.0 && !(l.residual_px <= limit) => bail!(
                "reprojection residual {:.1} px after refinement is beyond the limit of {limit:.1} px ({} px per 640 px of width; spread {:.3} m): no pose of the robot explains these keypoints",
                l.residual_px,
                self.opts.max_residual_px,
                l.spread_m
            ),
            r => r,
        }
    }

    /// Online frames whose answer reprojects worse than `relock_px` (per 640 px of width)
    /// may have followed a wrong track: they are lifted again from noise, and the answer
    /// that reprojects better is kept (the next frame follows it).
    fn relock(&self, frames: &[FrameInput], warm: &[usize], out: &mut [Option<Result<Lifted>>]) {
        if self.opts.relock_px <= 0.0 {
            return;
        }
        let lost: Vec<usize> = warm
            .iter()
            .copied()
            .filter(|&i| match &out[i] {
                Some(Ok(l)) => l.residual_px > frames[i].intrinsics.noise_px(self.opts.relock_px),
                _ => true,
            })
            .collect();
        if lost.is_empty() {
            return;
        }
        let none = vec![None; frames.len()];
        let Ok(fresh) = self.lift_group(frames, &none, &lost, false) else { return };
        for (&i, r) in lost.iter().zip(fresh) {
            let Ok(mut f) = r else { continue };
            match &out[i] {
                Some(Ok(old)) if old.residual_px <= f.residual_px => {}
                Some(Ok(old)) => {
                    // Both attempts' time and network evaluations count.
                    f.nfe += old.nfe;
                    f.ms += old.ms;
                    out[i] = Some(Ok(f));
                }
                _ => out[i] = Some(Ok(f)),
            }
        }
    }

    fn lift_group(&self, frames: &[FrameInput], prev: &[Option<TrackState>], idx: &[usize], warm: bool) -> Result<Vec<Result<Lifted>>> {
        let m = self.models;
        let n = self.robot.keypoints.len();
        let f = idx.len();
        let k = if m.regress.is_some() { 1 } else { self.opts.k };
        let dev = &m.device;
        let (norm, space) = match &m.regress {
            Some((_, rc)) => (rc.norm(), rc.cond),
            None => (m.lift_cfg.norm(), m.lift_cfg.cond),
        };
        // --- sampler
        let t0 = Instant::now();
        let mut cond = Vec::with_capacity(f * 3 * n);
        for &i in idx {
            condition_row_in(space, &frames[i].intrinsics, &frames[i].uv, &mut cond);
        }
        let ids: Vec<u64> = idx.iter().map(|&i| self.noise_id(&frames[i])).collect();
        let (steps, t_start) = if warm { (self.opts.online_steps, self.opts.online_t) } else { (self.opts.steps, 1.0) };
        let cfg = DdimConfig { steps, eta: self.opts.eta, k, t_start, seed: self.opts.seed };
        // Online frames start from their previous answer, repeated for each candidate.
        let init: Option<Vec<f32>> = warm.then(|| {
            let mut x = Vec::with_capacity(f * k * 3 * n);
            for &i in idx {
                let st = prev[i].as_ref().expect("warm frames have a state");
                let mut row = Vec::with_capacity(3 * n);
                norm.normalise(&self.robot.model_points_cam(&st.pose, &st.q), &mut row);
                for _ in 0..k {
                    x.extend_from_slice(&row);
                }
            }
            x
        });
        // Network evaluations per candidate, per frame of the group.
        let mut nfe: Vec<usize> = vec![steps; f];
        let xs: Vec<f32> = match (&m.regress, self.opts.sampler, &m.gpu) {
            (Some((net, _)), _, _) => {
                nfe = vec![1; f];
                net.forward(&Tensor::from_vec(cond, (f, 3 * n), dev)?, false)?.flatten_all()?.to_vec1()?
            }
            (None, Sampler::Ddim, Some(gpu)) => gpu.sample(&cond, &ids, init.as_deref(), &cfg, &m.lift_cfg.schedule)?,
            (None, Sampler::Ddim, None) => ddim_sample_flat(&m.score_flat, &m.lift_cfg.schedule, &cond, init.as_deref(), &cfg, &ids, self.kernel()),
            (None, Sampler::Ode { rtol, atol }, _) => {
                let cond = Tensor::from_vec(cond, (f, 3 * n), dev)?;
                let init_t = init.map(|x| Tensor::from_vec(x, (f * k, 3 * n), dev)).transpose()?;
                let start = match &init_t {
                    Some(t) => SampleInit::From(t),
                    None => SampleInit::Noise,
                };
                let oc = OdeConfig { rtol, atol, k, t_start, seed: self.opts.seed, ..Default::default() };
                let (x, st) = ode_sample(&m.score, &m.lift_cfg.schedule, &cond, start, &oc, &ids)?;
                nfe = st.nfe_per_frame;
                x.flatten_all()?.to_vec1()?
            }
        };
        let sampler_ms = t0.elapsed().as_secs_f64() * 1e3 / f as f64;
        // Candidates back in metres: cands[frame][k][point]
        let cands: Vec<Vec<Vec<DVec3>>> = xs.chunks_exact(k * 3 * n).map(|frame| frame.chunks_exact(3 * n).map(|row| norm.denormalise(row)).collect()).collect();
        let hyps = select::hypotheses(&cands, self.opts.fits_every_candidate());
        // --- angles (all hypotheses of all frames in one batch)
        let t1 = Instant::now();
        let qs = select::angles(m, &hyps, self.kernel())?;
        let angles_ms = t1.elapsed().as_secs_f64() * 1e3 / f as f64;
        let prev_of = |i: usize| if warm { prev[i].as_ref() } else { None };
        let chosen: Vec<Result<select::Chosen>> = idx.iter().enumerate().map(|(fi, &i)| select::choose(self, &frames[i], &cands[fi], &hyps[fi], &qs[fi], prev_of(i))).collect();
        let gate_px = select::sweep_gate_px(self.opts.sweep_noise, chosen.iter().flatten().map(|c| c.rms_px()));
        let results = chosen
            .into_iter()
            .zip(idx)
            .enumerate()
            .map(|(fi, (c, &i))| {
                c.and_then(|c| select::conclude(self, &frames[i], &hyps[fi], c, prev_of(i), gate_px)).map(|mut l| {
                    l.ms.sampler = sampler_ms;
                    l.ms.angles = angles_ms;
                    l.nfe = nfe[fi] * k;
                    l
                })
            })
            .collect();
        Ok(results)
    }
}

impl Lifter<'_> {
    /// Answers that reproject badly may sit in a wrong local minimum: the random-start
    /// search runs on them, and its answer replaces theirs where it reprojects better.
    fn rescue(&self, frames: &[FrameInput], out: &mut [Option<Result<Lifted>>]) {
        if self.opts.rescue_starts == 0 {
            return;
        }
        for (f, slot) in frames.iter().zip(out.iter_mut()) {
            let Some(Ok(l)) = slot else { continue };
            if l.residual_px <= f.intrinsics.noise_px(self.opts.rescue_px) || f.joints.is_some() {
                continue;
            }
            let Ok(r) = self.optimise_only(f, self.opts.rescue_starts) else { continue };
            let extra = r.ms.refine;
            if r.residual_px < l.residual_px {
                *l = Lifted { spread_m: l.spread_m, nfe: l.nfe, ms: l.ms, ..r };
            }
            l.ms.refine += extra;
        }
    }

    /// The CPU networks' products: single-frame with each row's sums in one order that no
    /// batch changes, so that a frame's candidates have the same bits alone and in a batch;
    /// online (a frame or a few at a time, each following its own past) the fastest kernel
    /// for the size.
    fn kernel(&self) -> crate::infer::matmul::Kernel {
        match self.opts.mode {
            Mode::Online => crate::infer::matmul::Kernel::BySize,
            Mode::Single => crate::infer::matmul::Kernel::Rows,
        }
    }

    /// A frame's noise stream: online its place in the video ([`FrameInput::id`]), whose
    /// answer follows the frames before it anyway; single-frame its content alone.
    fn noise_id(&self, f: &FrameInput) -> u64 {
        match self.opts.mode {
            Mode::Online => f.id,
            Mode::Single => f.content_id(),
        }
    }

    /// The optimisation-only search from `starts` random starts on one frame (seeded by
    /// [`Lifter::noise_id`]).
    fn optimise_only(&self, f: &FrameInput, starts: usize) -> Result<Lifted> {
        use rand::SeedableRng;
        let t0 = Instant::now();
        let weight = self.opts.point_weights(f);
        let obs = f.observation(&weight);
        let cfg = self.opts.refine_config();
        let mut rng = rand::rngs::StdRng::seed_from_u64(self.opts.seed ^ self.noise_id(f).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let r = multistart(self.robot, &obs, starts, &cfg, &mut rng)?;
        Ok(Lifted {
            pose: r.pose,
            metric_cam: self.robot.metric_points_cam(&r.pose, &r.q),
            q: r.q,
            spread_m: 0.0,
            residual_px: r.rms_px,
            nfe: 0,
            ms: StageTimes { refine: t0.elapsed().as_secs_f64() * 1e3, ..Default::default() },
        })
    }
}

impl Lifted {
    pub fn state(&self) -> TrackState {
        TrackState { pose: self.pose, q: self.q.clone(), residual_px: Some(self.residual_px).filter(|r| r.is_finite()) }
    }
}
