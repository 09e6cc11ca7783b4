//! Escaping local minima of the reprojection fit by one-dimensional global search.
//!
//! LM stops in a wrong basin when one joint must pass through a bad region to reach the
//! right one: a joint seen through a single off-axis point (the Panda's joint 7 through
//! kp13), the base's yaw traded against joint 1, a wrist joint near its limit. For each
//! joint, a grid over its whole range is tried in three ways: the joint turns and the links
//! after it move; the joint turns and everything before it turns back about the same axis,
//! so only the links before it move; or the joint turns and the joints after it are
//! re-aimed by the closed-form IK at where their points were (a wrist flip). The best grid
//! point of each way and joint restarts LM; a result replaces the answer when it scores
//! better.

use super::ik::SequentialIk;
use super::refine::{refine, reprojection_rms, Observation, Prior, RefineConfig, Refined};
use crate::robot::RobotModel;
use anyhow::Result;
use glam::{DAffine3, DMat3};

/// Grid values per joint.
const GRID: usize = 16;
/// Grid points refined per round, best first (21 = all of them for 7 joints).
const RESTARTS: usize = 21;
/// Reprojection RMS below which an answer counts as exact.
const EXACT_PX: f64 = 1e-3;
/// Observed keypoints from which on an exact answer ends the sweeps at once. The lifter
/// treats fewer than 12 as few (`LiftOptions::thorough_below`), where the 7 DREAM keypoints
/// can leave several answers that reproject exactly.
const UNIQUE_EXACT_POINTS: usize = 12;
/// A round whose best restart lowers the score by less than this fraction found the basin
/// it started in again (on noisy 2D a restart into the same basin ends a hair lower): its
/// answer is kept, but no further round runs. Measured on the noisy rs70 set, single-frame:
/// the sweeps' second round ran on nearly every frame for such hairs, and stopping it
/// took the lifter from 10.3 to 6.0 ms per frame at the same AUC (73.55); exact sets are
/// unchanged (their frames stop at `EXACT_PX` or move by far more).
const MOVED: f64 = 0.01;

/// `start` (already refined), improved by joint sweeps for up to `rounds` rounds; a sweep
/// result replaces the answer when `score` (lower is better, e.g. the RMS reprojection
/// error) says so.
pub fn refine_with_sweeps(
    robot: &RobotModel,
    obs: &Observation,
    start: Refined,
    prior: Option<&Prior>,
    cfg: &RefineConfig,
    rounds: usize,
    score: &dyn Fn(&Refined) -> f64,
    ik: &SequentialIk,
) -> Result<Refined> {
    let mut best = start;
    let mut best_score = score(&best);
    let lim = robot.chain.limits();
    // With enough keypoints an exact answer is the only one: no restart can find a better
    // basin (with fewer, several exact answers may remain for `score` to choose between).
    let unique_exact = obs.uv.iter().flatten().count() >= UNIQUE_EXACT_POINTS;
    for _ in 0..rounds {
        // Already explains the keypoints exactly: no better basin exists.
        if best.rms_px < EXACT_PX {
            break;
        }
        let (_, frames) = robot.chain.fk_with_joint_frames(&best.q);
        let here = robot.model_points_cam(&best.pose, &best.q);
        // Per joint and way of turning: the best grid point outside the current basin
        // (more than one grid step away). Not required to beat the current answer before
        // LM: the grid is coarse, and the other joints still have to follow.
        let mut cands: Vec<(f64, DAffine3, Vec<f64>)> = Vec::new();
        for (d, &(lo, hi)) in lim.iter().enumerate() {
            let (lo, hi) = (lo.max(-std::f64::consts::PI), hi.min(std::f64::consts::PI));
            let step = (hi - lo) / GRID as f64;
            let (o, a) = frames[robot.chain.dofs[d]];
            // The joint's axis line in the camera frame.
            let (o, a) = (best.pose.transform_point3(o), (best.pose.matrix3 * a).normalize());
            let mut best_of = [(); 3].map(|_| (f64::INFINITY, best.pose, best.q.clone()));
            for g in 0..GRID {
                let v = lo + step * (g as f64 + 0.5);
                let theta = v - best.q[d];
                if theta.abs() <= step {
                    continue;
                }
                let mut q = best.q.clone();
                q[d] = v;
                // Distal links move and the base stays; or the proximal links turn back
                // about the axis line and the distal ones stay.
                let turn = DAffine3::from_translation(o) * DAffine3::from_mat3(DMat3::from_axis_angle(a, -theta)) * DAffine3::from_translation(-o);
                // Or: the joints after it re-aimed (closed-form IK) at where their points were.
                let mut q_aimed = q.clone();
                ik.solve_from(robot, &here, &best.pose, &mut q_aimed, d + 1);
                for (w, (pose, q)) in [(best.pose, &q), (turn * best.pose, &q), (best.pose, &q_aimed)].into_iter().enumerate() {
                    let rms = reprojection_rms(robot, obs, pose, q);
                    if rms < best_of[w].0 {
                        best_of[w] = (rms, pose, q.clone());
                    }
                }
            }
            cands.extend(best_of.into_iter().filter(|c| c.0.is_finite()));
        }
        if cands.is_empty() {
            break;
        }
        cands.sort_by(|x, y| x.0.total_cmp(&y.0));
        let round_start = best_score;
        for (_, pose, q) in cands.into_iter().take(RESTARTS) {
            let r = refine(robot, obs, pose, &q, prior, cfg)?;
            let sc = score(&r);
            if sc < best_score {
                best_score = sc;
                best = r;
                if unique_exact && best.rms_px < EXACT_PX {
                    return Ok(best);
                }
            }
        }
        if best_score >= round_start * (1.0 - MOVED) {
            break;
        }
    }
    Ok(best)
}
