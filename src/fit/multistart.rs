//! The optimisation-only baseline: the refinement solver alone, from R random starts, the
//! answer with the lowest reprojection error kept. It is what a user without a learned
//! lifter would run, and what the lifting pipeline must beat in time at equal accuracy.
//!
//! A start: joints uniform in their limits, a uniformly random rotation, and the
//! translation that puts the model points' centroid on the observed keypoints' centroid at
//! the depth where the model's image extent matches the observed one.

use super::refine::{refine, Observation, RefineConfig, Refined};
use crate::data::synth::sample_joints;
use crate::robot::RobotModel;
use anyhow::{bail, Result};
use glam::{DAffine3, DMat3, DQuat, DVec2, DVec3};
use rand::Rng;
use rand_distr::StandardNormal;

/// Largest distance between two of the points.
fn extent<T: Copy>(pts: &[T], dist: impl Fn(T, T) -> f64) -> f64 {
    let mut e: f64 = 0.0;
    for (i, &a) in pts.iter().enumerate() {
        for &b in &pts[i + 1..] {
            e = e.max(dist(a, b));
        }
    }
    e
}

fn random_rotation<R: Rng>(rng: &mut R) -> DMat3 {
    let v: [f64; 4] = std::array::from_fn(|_| rng.sample(StandardNormal));
    DMat3::from_quat(DQuat::from_xyzw(v[0], v[1], v[2], v[3]).normalize())
}

/// One random start for the observed keypoints (None where the start is degenerate).
pub fn random_start<R: Rng>(robot: &RobotModel, obs: &Observation, rng: &mut R) -> Option<(DAffine3, Vec<f64>)> {
    let q = sample_joints(robot, rng);
    let rot = random_rotation(rng);
    place(robot, obs, rot, &q).map(|pose| (pose, q))
}

/// The base pose with rotation `rot` whose model points (at joints `q`) have the observed
/// keypoints' image centroid and extent: a start in front of the camera for any rotation.
pub fn place(robot: &RobotModel, obs: &Observation, rot: DMat3, q: &[f64]) -> Option<DAffine3> {
    let seen: Vec<usize> = obs.uv.iter().enumerate().filter_map(|(i, p)| p.map(|_| i)).collect();
    let pts: Vec<DVec3> = robot.model_points_base(q).into_iter().map(|p| rot * p).collect();
    let uv: Vec<DVec2> = seen.iter().map(|&i| obs.uv[i].expect("seen")).collect();
    let sel: Vec<DVec3> = seen.iter().map(|&i| pts[i]).collect();
    let e2d = extent(&uv, |a, b| (a - b).length());
    let e3d = extent(&sel, |a, b| (a - b).truncate().length());
    if !(e2d > 1.0 && e3d > 1e-3) {
        return None;
    }
    let k = obs.intrinsics;
    let z = 0.5 * (k.fx + k.fy) * e3d / e2d;
    let c2d = uv.iter().copied().sum::<DVec2>() / uv.len() as f64;
    let c3d = sel.iter().copied().sum::<DVec3>() / sel.len() as f64;
    let ray = DVec3::new((c2d.x - k.cx) / k.fx, (c2d.y - k.cy) / k.fy, 1.0);
    // The centroid goes on the observed centroid's ray, at depth z.
    Some(DAffine3 { matrix3: rot, translation: ray * z - c3d })
}

/// Refines from `starts` random starts and keeps the lowest reprojection error.
pub fn multistart<R: Rng>(robot: &RobotModel, obs: &Observation, starts: usize, cfg: &RefineConfig, rng: &mut R) -> Result<Refined> {
    if starts == 0 {
        bail!("optimisation-only baseline: starts must be at least 1");
    }
    let mut best: Option<Refined> = None;
    for _ in 0..starts {
        let Some((pose, q)) = random_start(robot, obs, rng) else { continue };
        let Ok(r) = refine(robot, obs, pose, &q, None, cfg) else { continue };
        if r.rms_px.is_finite() && best.as_ref().map(|b| r.rms_px < b.rms_px).unwrap_or(true) {
            best = Some(r);
        }
    }
    best.ok_or_else(|| anyhow::anyhow!("optimisation-only baseline: no start of {starts} could be refined"))
}
