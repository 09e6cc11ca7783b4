//! From K candidates to one answer. Without refinement (the paper's pipeline): the
//! candidates' mean, its joint angles from the network and a rigid fit; or
//! ([`Unrefined::Chosen`]) every candidate fitted to its own points and the one that
//! reprojects best. With refinement:
//! the mean and every candidate are hypotheses, each gets joint angles (network and
//! closed-form IK, each fitted to its 3D points), all are refined against the 2D keypoints,
//! the best by reprojection error (tie-break: nearness to the lifted points) goes through
//! joint sweeps, and online mode then pulls it toward the previous frame.

use super::{FrameInput, Lifted, Lifter, StageTimes, TrackState, Unrefined};
use crate::fit::multistart::place;
use crate::fit::{fit_pose, refine, refine_with_sweeps, reprojection_rms, Anchor3d, Observation, Prior, RefineConfig, Refined};
use crate::camera::Intrinsics;
use crate::lift::LiftModels;
use anyhow::{bail, Result};
use glam::{DAffine3, DVec3};
use std::time::Instant;

/// The candidates' mean, point by point (the paper's lifted answer).
pub(crate) fn mean_points(cands: &[Vec<DVec3>]) -> Vec<DVec3> {
    let n = cands[0].len();
    (0..n).map(|p| cands.iter().map(|c| c[p]).sum::<DVec3>() / cands.len() as f64).collect()
}

/// Per frame: hypothesis 0 is the candidates' mean (the paper's answer); with refinement,
/// each candidate follows.
pub fn hypotheses(cands: &[Vec<Vec<DVec3>>], all: bool) -> Vec<Vec<Vec<DVec3>>> {
    cands
        .iter()
        .map(|c| {
            let mut h = vec![mean_points(c)];
            if all && c.len() > 1 {
                h.extend(c.iter().cloned());
            }
            h
        })
        .collect()
}

/// Joint angles of every hypothesis, one network batch (the CPU's products on `kernel`).
pub fn angles(m: &LiftModels, hyps: &[Vec<Vec<DVec3>>], kernel: crate::infer::matmul::Kernel) -> Result<Vec<Vec<Vec<f64>>>> {
    let n3 = 3 * m.angles.cfg.points;
    let mut x = Vec::new();
    for h in hyps.iter().flatten() {
        m.angle_frame.input(h, &mut x);
    }
    let rows = x.len() / n3;
    let raw: Vec<f32> = match &m.gpu_angles {
        Some(g) => g.forward(&x, rows)?,
        None => m.angles_flat.forward(&x, rows, kernel),
    };
    let dof = m.angles.cfg.dof;
    let mut it = raw.chunks(dof);
    Ok(hyps.iter().map(|h| h.iter().map(|_| m.angle_frame.joints(it.next().expect("rows"))).collect()).collect())
}

fn spread(cands: &[Vec<DVec3>], mean: &[DVec3]) -> f64 {
    let mut s = 0.0;
    for c in cands {
        s += c.iter().zip(mean).map(|(a, b)| (*a - *b).length()).sum::<f64>() / mean.len() as f64;
    }
    s / cands.len() as f64
}

/// Per-coordinate 2D noise (pixels) implied by a least-squares residual: the RMS over
/// `points` 2D points, corrected for the `params` the fit absorbed.
fn noise_estimate(rms_px: f64, points: usize, params: usize) -> f64 {
    let m = 2 * points;
    if m <= params {
        return rms_px;
    }
    rms_px * (m as f64 / (m - params) as f64).sqrt() / std::f64::consts::SQRT_2
}

/// Mean distance between the model's points at (pose, q) and `x`, metres.
fn mean_dist(l: &Lifter, pose: &DAffine3, q: &[f64], x: &[DVec3]) -> f64 {
    let pts = l.robot.model_points_cam(pose, q);
    pts.iter().zip(x).map(|(a, b)| (*a - *b).length()).sum::<f64>() / pts.len() as f64
}

/// Sum of squared distances between the model's points at (pose, q) and `x`.
fn cost3d(l: &Lifter, pose: &DAffine3, q: &[f64], x: &[DVec3]) -> f64 {
    l.robot.model_points_cam(pose, q).iter().zip(x).map(|(a, b)| (*a - *b).length_squared()).sum()
}

/// The paper's fit (angle network + rigid fit), and with refinement also the closed-form
/// sequential IK, each then fitted to the hypothesis' 3D points by LM; the better kept.
/// With known joints, only the rigid fit and the pose-only LM.
fn fit_hypothesis(l: &Lifter, intr: &Intrinsics, x: &[DVec3], q_net: &[f64], valid: &[bool], known: bool) -> Option<(DAffine3, Vec<f64>)> {
    let robot = l.robot;
    let net = fit_pose(l.opts.fit, &robot.model_points_base(q_net), x, valid).map(|p| (p, q_net.to_vec()));
    if !l.opts.fits_every_candidate() {
        return net;
    }
    let none = vec![None; robot.keypoints.len()];
    let obs3 = Observation { alt: &[], weight: &[], intrinsics: intr, uv: &none, anchor: Some(Anchor3d { points: x, w_px_per_m: 1000.0 }) };
    // Only a start for the 2D refinement: a few iterations reach its basin.
    let cfg = RefineConfig { max_iters: l.opts.fit3d_iters, rel_tol: 1e-4, fix_joints: known, ..Default::default() };
    let ik = if known { None } else { l.ik.solve(robot, x, q_net) };
    [net, ik]
        .into_iter()
        .flatten()
        .map(|(p, q)| match refine(robot, &obs3, p, &q, None, &cfg) {
            Ok(r) => (r.pose, r.q),
            Err(_) => (p, q),
        })
        .min_by(|a, b| cost3d(l, &a.0, &a.1, x).total_cmp(&cost3d(l, &b.0, &b.1, x)))
}

/// A frame's answer before the sweeps ([`choose`]): the best refined hypothesis, with the
/// times spent so far. The batch's sweep gate ([`sweep_gate_px`]) sees every frame's
/// before any is swept.
pub struct Chosen {
    /// The best refined hypothesis (None without refinement, or where every refinement
    /// failed: then `fallback` is the answer).
    best: Option<Refined>,
    fallback: (DAffine3, Vec<f64>, f64),
    /// The frame's fit weights ([`LiftOptions::point_weights`]), for the sweeps and the last
    /// refinement.
    weight: Vec<f64>,
    spread_m: f64,
    fit_ms: f64,
    refine_ms: f64,
}

impl Chosen {
    /// The chosen answer's reprojection RMS (pixels), before sweeps.
    pub fn rms_px(&self) -> f64 {
        self.best.as_ref().map(|b| b.rms_px).unwrap_or(self.fallback.2)
    }
}

/// The score that picks between refined answers: reprojection error first; among answers
/// that explain the 2D equally well (few keypoints can leave several), the one nearer the
/// lifted points `lifted`.
fn scorer<'a>(l: &'a Lifter, lifted: &'a [DVec3]) -> impl Fn(&Refined) -> f64 + 'a {
    // The loss's own error (robust_px), not the RMS: one keypoint put on the wrong part of
    // the arm would otherwise decide which answer wins.
    move |r: &Refined| r.robust_px + l.opts.select_px_per_m * mean_dist(l, &r.pose, &r.q, lifted)
}

fn anchored<'a>(l: &Lifter, obs: Observation<'a>, lifted: &'a [DVec3]) -> Observation<'a> {
    let anchor = (l.opts.anchor_px_per_m > 0.0).then_some(Anchor3d { points: lifted, w_px_per_m: l.opts.anchor_px_per_m });
    Observation { anchor, ..obs }
}

/// Fits every hypothesis and refines the best few ([`LiftOptions::refine_top`]); the
/// sweeps and the last refinement follow in [`conclude`].
pub fn choose(l: &Lifter, frame: &FrameInput, cands: &[Vec<DVec3>], hyps: &[Vec<DVec3>], qs: &[Vec<f64>], prev: Option<&TrackState>) -> Result<Chosen> {
    let robot = l.robot;
    let weight = l.opts.point_weights(frame);
    let obs = frame.observation(&weight);
    let t0 = Instant::now();
    let valid = vec![true; robot.keypoints.len()];
    let known = frame.joints.as_ref();
    // (pose, q, initial reprojection rms)
    let mut fitted: Vec<(DAffine3, Vec<f64>, f64)> = Vec::new();
    for (h, q) in hyps.iter().zip(qs) {
        let q = known.unwrap_or(q);
        if let Some((mut pose, q)) = fit_hypothesis(l, &frame.intrinsics, h, q, &valid, known.is_some()) {
            let mut rms = reprojection_rms(robot, &obs, pose, &q);
            // A fit that puts keypoints behind the camera (badly lifted depth) keeps its
            // rotation and joints and is moved in front, to the observed image extent.
            if !rms.is_finite() {
                if let Some(p) = place(robot, &obs, pose.matrix3, &q) {
                    (pose, rms) = (p, reprojection_rms(robot, &obs, p, &q));
                }
            }
            fitted.push((pose, q, if rms.is_finite() { rms } else { f64::INFINITY }));
        }
    }
    let fit_ms = t0.elapsed().as_secs_f64() * 1e3;
    if fitted.is_empty() {
        bail!("pose fitting failed for every hypothesis (degenerate lifted points)");
    }
    let spread_m = spread(cands, &hyps[0]);
    let t1 = Instant::now();
    if !l.opts.refine {
        let fallback = match l.opts.unrefined {
            Unrefined::Mean => fitted.swap_remove(0),
            Unrefined::Chosen => {
                let best = (0..fitted.len()).min_by(|&a, &b| fitted[a].2.total_cmp(&fitted[b].2)).expect("not empty");
                fitted.swap_remove(best)
            }
        };
        return Ok(Chosen { best: None, fallback, weight, spread_m, fit_ms, refine_ms: t1.elapsed().as_secs_f64() * 1e3 });
    }
    if let Some(p) = prev {
        let q = known.unwrap_or(&p.q).clone();
        let rms = reprojection_rms(robot, &obs, p.pose, &q);
        fitted.push((p.pose, q, if rms.is_finite() { rms } else { f64::INFINITY }));
    }
    fitted.sort_by(|a, b| a.2.total_cmp(&b.2));
    let cfg = RefineConfig { fix_joints: known.is_some(), ..l.opts.refine_config() };
    let obs = anchored(l, obs, &hyps[0]);
    let score = scorer(l, &hyps[0]);
    let mut best: Option<(f64, Refined)> = None;
    for (pose, q, _) in fitted.iter().take(if l.opts.refine_top == 0 { usize::MAX } else { l.opts.refine_top }) {
        let Ok(r) = refine(robot, &obs, *pose, q, None, &cfg) else { continue };
        let sc = score(&r);
        if best.as_ref().map(|b| sc < b.0).unwrap_or(true) {
            best = Some((sc, r));
        }
    }
    let refine_ms = t1.elapsed().as_secs_f64() * 1e3;
    Ok(Chosen { best: best.map(|b| b.1), fallback: fitted.swap_remove(0), weight, spread_m, fit_ms, refine_ms })
}

/// The batch's sweep gate (RMS pixels). A batch of single frames shares its 2D noise, as
/// the frames of a video do, and most of its frames sit in the right basin, where the
/// residual is what the noise leaves; so the residual of the batch's best tenth of chosen
/// answers measures that noise, and an answer within `LiftOptions::sweep_noise` times it
/// has no better basin for a sweep to find. Not the median: a dataset's batches are often
/// whole sequences, and a sequence of similar poses can sit in a wrong basin for half its
/// frames (on the exact rs70 set, a median gate lost 1 AUC point; docs/design.md, "Sweeps
/// gated by the batch's noise"). Exact keypoints leave a best tenth near zero and every
/// answer off by more is swept, so a wrong basin that reprojects within a pixel, which no
/// fixed gate separates from noise, is still swept. 0 (sweep every answer) for batches
/// under `SWEEP_GATE_MIN_FRAMES`, and when the option is off.
pub fn sweep_gate_px(factor: f64, rms_px: impl IntoIterator<Item = f64>) -> f64 {
    let mut r: Vec<f64> = rms_px.into_iter().filter(|r| r.is_finite()).collect();
    if factor <= 0.0 || r.len() < SWEEP_GATE_MIN_FRAMES {
        return 0.0;
    }
    r.sort_by(f64::total_cmp);
    factor * r[r.len() / 10]
}

/// Frames a batch needs before its residuals gate the sweeps ([`sweep_gate_px`]).
pub const SWEEP_GATE_MIN_FRAMES: usize = 8;

/// The sweeps (on an answer reprojecting worse than `gate_px` and `LiftOptions::sweep_px`)
/// and the last refinement of a frame's chosen answer: online the pull toward the previous
/// frame, single-frame a pass under the polish loss.
pub fn conclude(l: &Lifter, frame: &FrameInput, hyps: &[Vec<DVec3>], c: Chosen, prev: Option<&TrackState>, gate_px: f64) -> Result<Lifted> {
    let robot = l.robot;
    let t1 = Instant::now();
    let (pose, q, residual) = if !l.opts.refine {
        c.fallback
    } else {
        let obs = anchored(l, frame.observation(&c.weight), &hyps[0]);
        let score = scorer(l, &hyps[0]);
        let known = frame.joints.as_ref();
        let cfg = RefineConfig { fix_joints: known.is_some(), ..l.opts.refine_config() };
        let gate = frame.intrinsics.noise_px(l.opts.sweep_px).max(gate_px);
        let best = match c.best {
            // Sweeps move joints: not with known joints. An answer that already explains
            // the keypoints to within the gate is not swept.
            Some(b) if l.opts.sweep_rounds > 0 && known.is_none() && b.rms_px > gate => {
                let b = refine_with_sweeps(robot, &obs, b, None, &cfg, l.opts.sweep_rounds, &score, &l.ik)?;
                (b.pose, b.q, b.rms_px)
            }
            Some(b) => (b.pose, b.q, b.rms_px),
            None => c.fallback,
        };
        let last = polish_config(l, cfg);
        match prev {
            Some(p) => pull_toward(l, frame, &obs, best, p, &last),
            // single-frame, the last refinement is a pass of its own
            None if l.opts.polish.is_some() => refine(robot, &obs, best.0, &best.1, None, &last).map(|r| (r.pose, r.q, r.rms_px)).unwrap_or(best),
            None => best,
        }
    };
    let refine_ms = c.refine_ms + t1.elapsed().as_secs_f64() * 1e3;
    if !residual.is_finite() {
        bail!("no hypothesis puts every observed keypoint in front of the camera");
    }
    let metric_cam = robot.metric_points_cam(&pose, &q);
    Ok(Lifted {
        pose,
        q,
        metric_cam,
        spread_m: c.spread_m,
        residual_px: residual,
        nfe: 0,
        ms: StageTimes { sampler: 0.0, angles: 0.0, fit: c.fit_ms, refine: refine_ms },
    })
}

/// The last refinement runs under the polish loss (LiftOptions::polish): online it is the
/// pull toward the previous frame, single-frame a pass of its own.
fn polish_config(l: &Lifter, cfg: RefineConfig) -> RefineConfig {
    match l.opts.polish {
        Some(loss) => RefineConfig { loss, huber_px: l.opts.polish_px, ..cfg },
        None => cfg,
    }
}

/// Online: the answer pulled toward the previous frame in proportion to the 2D noise this
/// frame shows (exact keypoints leave no residual, so no pull and no lag).
fn pull_toward(l: &Lifter, frame: &FrameInput, obs: &Observation, best: (DAffine3, Vec<f64>, f64), p: &TrackState, last: &RefineConfig) -> (DAffine3, Vec<f64>, f64) {
    if !(best.2.is_finite() && best.2 > 0.0) {
        return best;
    }
    match pulled(l, frame, obs, &best.0, &best.1, best.2, p, last) {
        Ok(r) => (r.pose, r.q, r.rms_px),
        Err(_) => best,
    }
}

/// The refinement from (`pose`, `q`) under a pull toward the previous answer `p` whose
/// weight follows the noise a residual of `rms_px` shows.
#[allow(clippy::too_many_arguments)]
fn pulled(l: &Lifter, frame: &FrameInput, obs: &Observation, pose: &DAffine3, q: &[f64], rms_px: f64, p: &TrackState, last: &RefineConfig) -> Result<Refined> {
    let sigma = noise_estimate(rms_px, frame.uv.iter().flatten().count(), 6 + l.robot.dof());
    let prior = Prior { pose: p.pose, q: p.q.clone(), w_rot: l.opts.prior_rot * sigma, w_trans: l.opts.prior_trans * sigma, w_q: l.opts.prior_q * sigma };
    refine(l.robot, obs, *pose, q, Some(&prior), last)
}

/// A previous answer reprojecting within this (RMS pixels) counts as exact: tracking then
/// refines before it pulls, since an exact residual gives the pull no weight to go by.
const TRACK_EXACT_PX: f64 = 1e-2;
/// The previous answer's residual is that of a pulled answer, which reprojects worse than
/// the plain refinement the pull's weight was tuned on: measured online on the noisy rs70
/// and azure93 sets of docs/results-stages.md, the previous frame's residual was a median
/// 1.13 and 1.19 times this frame's refined one. The residual is scaled back by this.
const TRACK_RES_SCALE: f64 = 1.0 / 1.16;

/// Online, before any candidate is drawn: the previous frame's answer refined against this
/// frame's keypoints and pulled toward itself, as a lifted answer's last steps are. No
/// network runs, so `spread_m` and `nfe` are 0; the lifter keeps this answer only when it
/// reprojects within `LiftOptions::track_px`, and lifts the frame otherwise.
pub fn track(l: &Lifter, frame: &FrameInput, prev: &TrackState) -> Result<Lifted> {
    let robot = l.robot;
    let weight = l.opts.point_weights(frame);
    let obs = frame.observation(&weight);
    let t0 = Instant::now();
    let known = frame.joints.as_ref();
    let cfg = RefineConfig { fix_joints: known.is_some(), ..l.opts.refine_config() };
    let q0 = known.unwrap_or(&prev.q);
    let (pose, q, residual) = match prev.residual_px {
        // Noisy keypoints: one refinement, the pull itself, from the previous answer, its
        // weight from the previous frame's noise (the frames of a video share their noise
        // level; refining first only to measure it took half the time).
        Some(res) if res > TRACK_EXACT_PX => {
            let r = pulled(l, frame, &obs, &prev.pose, q0, res * TRACK_RES_SCALE, prev, &polish_config(l, cfg))?;
            (r.pose, r.q, r.rms_px)
        }
        // Exact keypoints (no pull) or no residual to go by: refine, then pull by this
        // frame's own residual.
        _ => {
            let r = refine(robot, &obs, prev.pose, q0, None, &cfg)?;
            pull_toward(l, frame, &obs, (r.pose, r.q, r.rms_px), prev, &polish_config(l, cfg))
        }
    };
    if !residual.is_finite() {
        bail!("the previous answer puts an observed keypoint behind the camera");
    }
    Ok(Lifted {
        pose,
        metric_cam: robot.metric_points_cam(&pose, &q),
        q,
        spread_m: 0.0,
        residual_px: residual,
        nfe: 0,
        ms: StageTimes { refine: t0.elapsed().as_secs_f64() * 1e3, ..Default::default() },
    })
}
