//! Calibration from joint readings: the base's pose in a fixed camera's frame from many
//! frames' 2D keypoints with each frame's joints known (`robokeygen calibrate --static`).
//!
//! 1. Each frame alone: the known-joints refinement from random rotations
//!    ([`frame_pose`]), the lowest reprojection error kept.
//! 2. The start of the joint fit: the frame pose that explains the most frames, the lowest
//!    median over frames of their robust reprojection cost ([`consensus`]).
//! 3. One pose for every frame: Levenberg-Marquardt on the 6 pose parameters over all
//!    frames' keypoints with Cauchy weights ([`fit_static`]), so frames where the detector
//!    is wrong pull little; a frame whose median pixel error stays beyond
//!    [`LET_GO_FACTOR`] x the median frame's is reported as let go.
//! 4. Its uncertainty: the fit again on frames resampled with replacement ([`bootstrap`]).
//!
//! The update is the refinement's: R' = exp(w) R, t' = t + v, camera axes.

use super::multistart::place;
use super::refine::{refine, Observation, RefineConfig};
use crate::camera::Intrinsics;
use crate::robot::RobotModel;
use anyhow::{bail, Result};
use glam::{DAffine3, DMat3, DQuat, DVec2, DVec3};
use rand::{Rng, SeedableRng};

/// One frame: its camera, 2D keypoints (None: not seen) and known joints.
#[derive(Debug, Clone)]
pub struct CalibFrame {
    pub intrinsics: Intrinsics,
    pub uv: Vec<Option<DVec2>>,
    /// Per model point weight in (0, 1] (e.g. from the detector's confidence), or empty.
    pub weight: Vec<f64>,
    pub q: Vec<f64>,
}

impl CalibFrame {
    fn observation(&self) -> Observation<'_> {
        Observation { intrinsics: &self.intrinsics, uv: &self.uv, alt: &[], weight: &self.weight, anchor: None }
    }

    fn weight_of(&self, i: usize) -> f64 {
        self.weight.get(i).copied().unwrap_or(1.0)
    }
}

/// Cauchy scale of the joint fit, pixels per 640 px of image width: an error this large
/// weighs half.
pub const CAUCHY_PX: f64 = 8.0;
/// A frame whose median pixel error is beyond this many times the median frame's (and
/// beyond [`CAUCHY_PX`]) is let go: it no longer shapes the answer.
pub const LET_GO_FACTOR: f64 = 3.0;

/// The answer of [`fit_static`].
#[derive(Debug, Clone)]
pub struct StaticFit {
    /// Base -> camera.
    pub pose: DAffine3,
    /// Each frame's median pixel error at `pose` (image pixels; infinite with no keypoint).
    pub frame_px: Vec<f64>,
    /// Frames let go ([`LET_GO_FACTOR`]).
    pub let_go: Vec<bool>,
    /// RMS pixel error over the kept frames' keypoints.
    pub rms_px: f64,
}

/// The known-joints pose of one frame alone: refinement from `starts` random rotations
/// placed on the keypoints ([`place`]), the lowest RMS kept. None when nothing converges.
pub fn frame_pose<R: Rng>(robot: &RobotModel, f: &CalibFrame, starts: usize, rng: &mut R) -> Option<(DAffine3, f64)> {
    let obs = f.observation();
    let cfg = RefineConfig { fix_joints: true, ..RefineConfig::default() };
    let mut best: Option<(DAffine3, f64)> = None;
    for _ in 0..starts.max(1) {
        let v: [f64; 4] = std::array::from_fn(|_| rng.random_range(-1.0..=1.0));
        let rot = DMat3::from_quat(DQuat::from_xyzw(v[0], v[1], v[2], v[3] + 1e-9).normalize());
        let Some(start) = place(robot, &obs, rot, &f.q) else { continue };
        let Ok(r) = refine(robot, &obs, start, &f.q, None, &cfg) else { continue };
        if r.rms_px.is_finite() && best.as_ref().is_none_or(|b| r.rms_px < b.1) {
            best = Some((r.pose, r.rms_px));
        }
    }
    best
}

/// Pixel errors of frame `f`'s observed keypoints at `pose` (infinite for a point behind
/// the camera).
fn errors(robot: &RobotModel, f: &CalibFrame, pose: &DAffine3) -> Vec<f64> {
    let pts = robot.model_points_cam(pose, &f.q);
    f.uv.iter()
        .zip(&pts)
        .filter_map(|(uv, p)| uv.map(|uv| if p.z > 1e-3 { (f.intrinsics.project(*p) - uv).length() } else { f64::INFINITY }))
        .collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::INFINITY;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Each frame's median pixel error at `pose`.
pub fn frame_errors(robot: &RobotModel, frames: &[CalibFrame], pose: &DAffine3) -> Vec<f64> {
    frames.iter().map(|f| median(errors(robot, f, pose))).collect()
}

/// Of `candidates`, the pose with the lowest median over frames of their median error.
pub fn consensus(robot: &RobotModel, frames: &[CalibFrame], candidates: &[DAffine3]) -> Option<DAffine3> {
    candidates.iter().map(|c| (median(frame_errors(robot, frames, c)), *c)).filter(|(e, _)| e.is_finite()).min_by(|a, b| a.0.total_cmp(&b.0)).map(|(_, c)| c)
}

/// Robust cost of `pose` over the kept frames, Cauchy at `scale_px` per 640 px of width.
fn cost(robot: &RobotModel, frames: &[CalibFrame], keep: &[bool], pose: &DAffine3, scale_px: f64) -> f64 {
    let mut c = 0.0;
    for (f, _) in frames.iter().zip(keep).filter(|(_, &k)| k) {
        let s = f.intrinsics.noise_px(scale_px);
        let pts = robot.model_points_cam(pose, &f.q);
        for (i, (uv, p)) in f.uv.iter().zip(&pts).enumerate() {
            let Some(uv) = uv else { continue };
            if p.z <= 1e-3 {
                return f64::INFINITY;
            }
            let e = (f.intrinsics.project(*p) - *uv).length() * f.weight_of(i);
            c += s * s * (1.0 + (e / s).powi(2)).ln();
        }
    }
    c
}

/// The one pose that explains every kept frame, from `init` (Cauchy at [`CAUCHY_PX`]).
pub fn fit_static(robot: &RobotModel, frames: &[CalibFrame], init: DAffine3, max_iters: usize) -> Result<StaticFit> {
    fit_static_at(robot, frames, init, max_iters, CAUCHY_PX)
}

/// [`fit_static`] again at each scale of `schedule` in turn (pixels per 640 px of width),
/// each from the last one's pose: a smaller scale lets go of keypoints a few pixels off,
/// which a detector's shared bias (a skeleton drawn small) leaves on most frames.
pub fn fit_static_annealed(robot: &RobotModel, frames: &[CalibFrame], init: DAffine3, max_iters: usize, schedule: &[f64]) -> Result<StaticFit> {
    let mut fit = fit_static(robot, frames, init, max_iters)?;
    for &s in schedule {
        fit = fit_static_at(robot, frames, fit.pose, max_iters, s)?;
    }
    Ok(fit)
}

fn fit_static_at(robot: &RobotModel, frames: &[CalibFrame], init: DAffine3, max_iters: usize, scale_px: f64) -> Result<StaticFit> {
    let cauchy_scale = |k: &Intrinsics| k.noise_px(scale_px);
    if frames.is_empty() {
        bail!("calibration: no frames");
    }
    let mut keep = vec![true; frames.len()];
    let mut pose = init;
    // two rounds: fit, let the frames beyond the rest go, fit again
    for round in 0..2 {
        let mut lambda = 1e-3;
        let mut c = cost(robot, frames, &keep, &pose, scale_px);
        if !c.is_finite() {
            bail!("calibration: the start puts a keypoint behind the camera");
        }
        for _ in 0..max_iters {
            let (mut h, mut g) = ([0.0f64; 36], [0.0f64; 6]);
            for (f, _) in frames.iter().zip(&keep).filter(|(_, &k)| k) {
                let s = cauchy_scale(&f.intrinsics);
                let k = &f.intrinsics;
                let pts = robot.model_points_cam(&pose, &f.q);
                for (i, (uv, x)) in f.uv.iter().zip(&pts).enumerate() {
                    let Some(uv) = uv else { continue };
                    let wi = f.weight_of(i);
                    let r = (k.project(*x) - *uv) * wi;
                    // IRLS weight of the Cauchy loss
                    let w = 1.0 / (1.0 + r.length_squared() / (s * s));
                    let rp = *x - pose.translation;
                    let (z, z2) = (x.z, x.z * x.z);
                    let du = DVec3::new(k.fx / z, 0.0, -k.fx * x.x / z2) * wi;
                    let dv = DVec3::new(0.0, k.fy / z, -k.fy * x.y / z2) * wi;
                    // dx/dw = -[rp]x, so d(u)/d(w) = rp x du; dx/dv = I
                    let (cu, cv) = (rp.cross(du), rp.cross(dv));
                    let ju = [cu.x, cu.y, cu.z, du.x, du.y, du.z];
                    let jv = [cv.x, cv.y, cv.z, dv.x, dv.y, dv.z];
                    for a in 0..6 {
                        g[a] += w * (ju[a] * r.x + jv[a] * r.y);
                        for b in 0..6 {
                            h[a * 6 + b] += w * (ju[a] * ju[b] + jv[a] * jv[b]);
                        }
                    }
                }
            }
            let mut improved = false;
            for _ in 0..10 {
                let mut m = h;
                (0..6).for_each(|a| m[a * 6 + a] += lambda * h[a * 6 + a].max(1e-9));
                let mut d = g.map(|v| -v);
                if !super::refine::cholesky_solve(&mut m, 6, &mut d) {
                    lambda *= 10.0;
                    continue;
                }
                // the refinement's update, with no joints
                let cand = super::refine::apply(&pose, &[], &d, &mut []);
                let cc = cost(robot, frames, &keep, &cand, scale_px);
                if cc < c {
                    let step = d.iter().map(|v| v * v).sum::<f64>().sqrt();
                    pose = cand;
                    improved = (c - cc) > 1e-12 * c.max(1e-12) && step > 1e-12;
                    c = cc;
                    lambda = (lambda * 0.3).max(1e-9);
                    break;
                }
                lambda *= 10.0;
            }
            if !improved {
                break;
            }
        }
        if round == 0 {
            let e = frame_errors(robot, frames, &pose);
            let mid = median(e.iter().copied().filter(|v| v.is_finite()).collect());
            let limit = (mid * LET_GO_FACTOR).max(frames.iter().map(|f| cauchy_scale(&f.intrinsics)).fold(0.0, f64::max));
            keep = e.iter().map(|&v| v <= limit).collect();
            if !keep.iter().any(|&k| k) {
                bail!("calibration: no frame is explained by one pose");
            }
        }
    }
    let frame_px = frame_errors(robot, frames, &pose);
    let kept: Vec<f64> = frames.iter().zip(&keep).filter(|(_, &k)| k).flat_map(|(f, _)| errors(robot, f, &pose)).collect();
    let rms_px = (kept.iter().map(|e| e * e).sum::<f64>() / kept.len().max(1) as f64).sqrt();
    Ok(StaticFit { pose, frame_px, let_go: keep.iter().map(|k| !k).collect(), rms_px })
}

/// The uncertainty of a static fit: standard deviations over `reps` refits on frames
/// resampled with replacement, started from `fit`.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct Uncertainty {
    /// Of the translation's distance from the full fit's, metres (RMS).
    pub translation_m: f64,
    /// Of the rotation's angle from the full fit's, degrees (RMS).
    pub rotation_deg: f64,
    pub reps: usize,
}

pub fn bootstrap(robot: &RobotModel, frames: &[CalibFrame], fit: &DAffine3, reps: usize, seed: u64) -> Result<Uncertainty> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let (mut st, mut sr) = (0.0, 0.0);
    for _ in 0..reps {
        let sample: Vec<CalibFrame> = (0..frames.len()).map(|_| frames[rng.random_range(0..frames.len())].clone()).collect();
        let p = fit_static(robot, &sample, *fit, 30)?.pose;
        st += (p.translation - fit.translation).length_squared();
        sr += rotation_deg(&p, fit).powi(2);
    }
    let n = reps.max(1) as f64;
    Ok(Uncertainty { translation_m: (st / n).sqrt(), rotation_deg: (sr / n).sqrt(), reps })
}

/// The angle between two poses' rotations, degrees.
pub fn rotation_deg(a: &DAffine3, b: &DAffine3) -> f64 {
    let qa = DQuat::from_mat3(&a.matrix3).normalize();
    let qb = DQuat::from_mat3(&b.matrix3).normalize();
    (2.0 * qa.dot(qb).abs().min(1.0).acos()).to_degrees()
}

/// The whole static calibration: per-frame poses from `starts` random rotations each, their
/// consensus, the joint fit.
pub fn calibrate_static<R: Rng>(robot: &RobotModel, frames: &[CalibFrame], starts: usize, rng: &mut R) -> Result<StaticFit> {
    calibrate_static_annealed(robot, frames, starts, &[], rng)
}

/// [`calibrate_static`], then the joint fit again at each scale of `schedule`
/// ([`fit_static_annealed`]).
pub fn calibrate_static_annealed<R: Rng>(robot: &RobotModel, frames: &[CalibFrame], starts: usize, schedule: &[f64], rng: &mut R) -> Result<StaticFit> {
    if frames.len() < 2 {
        bail!("calibration: {} frame(s); a static calibration needs at least 2", frames.len());
    }
    let per_frame: Vec<DAffine3> = frames.iter().filter_map(|f| frame_pose(robot, f, starts, rng).map(|p| p.0)).collect();
    let Some(init) = consensus(robot, frames, &per_frame) else { bail!("calibration: no frame could be fitted on its own (too few keypoints?)") };
    fit_static_annealed(robot, frames, init, 100, schedule)
}
