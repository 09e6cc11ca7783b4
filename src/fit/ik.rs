//! Sequential inverse kinematics from 3D keypoints, in closed form joint by joint.
//!
//! The base pose comes from the keypoints on the root link (Kabsch). Then, down the chain,
//! each joint's angle is the rotation about its axis that best carries the points it moves
//! (and no later joint moves) onto their observed positions: a 1-D Procrustes problem,
//! theta = atan2(sum a . (u x v), sum u . v) over the points' components perpendicular to
//! the axis. No initial guess and no local minima; noise accumulates down the chain, so
//! a 3D least-squares fit over all joints usually follows (see `refine` with an anchor).

use super::pose::kabsch;
use crate::robot::{JointKind, RobotModel};
use glam::{DAffine3, DVec3};

#[derive(Debug, Clone)]
pub struct SequentialIk {
    /// Root-link model points and their base-frame positions.
    root: Vec<(usize, DVec3)>,
    /// For each DOF: the model points it moves and no later DOF moves.
    sets: Vec<Vec<usize>>,
}

impl SequentialIk {
    /// Finds each DOF's point set by probing the kinematic Jacobian at a few configurations.
    pub fn new(robot: &RobotModel) -> SequentialIk {
        let chain = &robot.chain;
        let dof = chain.dof();
        let root = robot.keypoints.points.iter().enumerate().filter(|(_, p)| p.link == chain.root).map(|(i, p)| (i, p.offset)).collect();
        let mut moves = vec![vec![false; dof]; robot.keypoints.len()];
        let mut cols = vec![DVec3::ZERO; dof];
        for q in chain.probe_configurations(3) {
            let (links, frames) = chain.fk_with_joint_frames(&q);
            for (i, p) in robot.keypoints.points.iter().enumerate() {
                let pb = links[p.link].transform_point3(p.offset);
                chain.point_jacobian(p.link, pb, &frames, &mut cols);
                for d in 0..dof {
                    moves[i][d] |= cols[d].length() > 1e-9;
                }
            }
        }
        let sets = (0..dof)
            .map(|d| (0..robot.keypoints.len()).filter(|&i| moves[i][d] && !moves[i][d + 1..].iter().any(|&m| m)).collect())
            .collect();
        SequentialIk { root, sets }
    }

    /// Base pose (camera frame) and joints explaining the camera-frame points `x`, or None
    /// when fewer than three root-link points exist. Joints without usable points keep
    /// their value from `q_init`.
    pub fn solve(&self, robot: &RobotModel, x: &[DVec3], q_init: &[f64]) -> Option<(DAffine3, Vec<f64>)> {
        if self.root.len() < 3 {
            return None;
        }
        let src: Vec<DVec3> = self.root.iter().map(|&(_, p)| p).collect();
        let dst: Vec<DVec3> = self.root.iter().map(|&(i, _)| x[i]).collect();
        let pose = kabsch(&src, &dst, &vec![1.0; src.len()])?;
        let mut q = q_init.to_vec();
        self.solve_from(robot, x, &pose, &mut q, 0);
        Some((pose, q))
    }

    /// With the base pose and the DOFs before `first` given, solves DOFs `first..` in
    /// order so that the points they carry land on `x`.
    pub fn solve_from(&self, robot: &RobotModel, x: &[DVec3], pose: &DAffine3, q: &mut [f64], first: usize) {
        let chain = &robot.chain;
        let lim = chain.limits();
        for (d, set) in self.sets.iter().enumerate().skip(first) {
            if set.is_empty() {
                continue;
            }
            let j = &chain.joints[chain.dofs[d]];
            let (links, frames) = chain.fk_with_joint_frames(q);
            let (o, a) = frames[chain.dofs[d]];
            let (o, a) = (pose.transform_point3(o), pose.matrix3 * a);
            let pred = |i: usize| {
                let p = &robot.keypoints.points[i];
                pose.transform_point3(links[p.link].transform_point3(p.offset))
            };
            let step = match j.kind {
                JointKind::Prismatic => set.iter().map(|&i| a.dot(x[i] - pred(i))).sum::<f64>() / set.len() as f64,
                _ => {
                    let (mut s, mut c) = (0.0, 0.0);
                    for &i in set {
                        let (u, v) = (pred(i) - o, x[i] - o);
                        let (u, v) = (u - a * a.dot(u), v - a * a.dot(v));
                        s += a.dot(u.cross(v));
                        c += u.dot(v);
                    }
                    if s == 0.0 && c == 0.0 {
                        continue;
                    }
                    s.atan2(c)
                }
            };
            let mut v = q[d] + step;
            if j.kind == JointKind::Revolute {
                // Of v and its 2 pi twins, the one inside the limits, else the nearest limit.
                let twins = [v - std::f64::consts::TAU, v, v + std::f64::consts::TAU];
                v = twins.iter().copied().min_by(|x, y| dist_to(*x, lim[d]).total_cmp(&dist_to(*y, lim[d]))).unwrap_or(v).clamp(lim[d].0, lim[d].1);
            }
            q[d] = v;
        }
    }
}

fn dist_to(v: f64, (lo, hi): (f64, f64)) -> f64 {
    if v < lo { lo - v } else if v > hi { v - hi } else { 0.0 }
}
