//! Depth from the robot's size. Lifted points that project right but sit at the wrong
//! depth have the wrong size: scaling them about the camera centre keeps every projection
//! and changes only their depth, and the robot's rigid distances (`RobotModel::
//! rigid_distances`: point pairs no joint moves apart) say which scale is right. No image
//! and no optimisation: one closed-form factor per point set. Table F of
//! `docs/results-lift.md` measures it (`eval::lift_stages`); it recovers little of the
//! candidates' error (their shape is off too, `docs/design.md`), so the lifter does not use it.

use glam::DVec3;

/// `points` scaled about the camera centre by the least-squares factor s that makes
/// s |p_i - p_j| match each rigid distance. Unchanged when the pairs see no extent.
pub fn to_rigid_scale(points: &[DVec3], pairs: &[(usize, usize, f64)]) -> Vec<DVec3> {
    let (mut dl, mut dd) = (0.0, 0.0);
    for &(i, j, len) in pairs {
        let d = (points[i] - points[j]).length();
        dl += d * len;
        dd += d * d;
    }
    if !(dd > 1e-12) {
        return points.to_vec();
    }
    let s = dl / dd;
    points.iter().map(|p| *p * s).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::{PackageMap, RobotModel};

    #[test]
    fn a_wrongly_sized_arm_returns_to_its_true_depth_with_its_projections() {
        let robot = RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default()).unwrap();
        let pairs = robot.rigid_distances();
        // the Panda's links each carry two or more keypoints
        assert!(pairs.len() >= 8, "{pairs:?}");
        let q = &robot.chain.probe_configurations(3)[2];
        let pose = glam::DAffine3::from_rotation_translation(glam::DQuat::from_rotation_x(2.0), DVec3::new(0.1, -0.2, 1.8));
        let truth = robot.model_points_cam(&pose, q);
        let shrunk: Vec<DVec3> = truth.iter().map(|p| *p * 0.93).collect();
        let back = to_rigid_scale(&shrunk, &pairs);
        for (a, b) in back.iter().zip(&truth) {
            assert!((*a - *b).length() < 1e-9, "{a} against {b}");
        }
        // the projections never moved
        assert!((shrunk[5].x / shrunk[5].z - truth[5].x / truth[5].z).abs() < 1e-12);
        // no extent (all points at one place): unchanged, not NaN
        let dot = vec![DVec3::new(0.0, 0.0, 1.0); truth.len()];
        assert_eq!(to_rigid_scale(&dot, &pairs), dot);
    }
}
