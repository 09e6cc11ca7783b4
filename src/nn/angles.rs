//! The joint-angle network: lifted 3D model points -> joint angles.
//!
//! Unlike the paper (input X - X[0] in the camera frame), the input is expressed in a
//! base frame estimated from the lifted points that sit on the root link (the Panda has
//! three: kp00, kp01, kp02), so the network never has to learn invariance to the camera's
//! orientation. Robots with fewer than three root-link points fall back to X - X[0].
//! Output: one value per joint, mapped into the joint's limits by tanh.

use crate::robot::RobotModel;
use crate::weights::TrainRecord;
use candle_core::{Module, Result, Tensor};
use candle_nn::{linear, Linear, VarBuilder};
use glam::{DAffine3, DVec3};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct AngleNetConfig {
    pub points: usize,
    pub dof: usize,
    pub hidden: Vec<usize>,
}

/// The joint-angle network's file (`angles.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AngleConfig {
    pub kind: String,
    pub points: Vec<Vec<String>>,
    pub joints: Vec<String>,
    pub arch: AngleNetConfig,
    pub training: TrainRecord,
}

#[derive(Debug, Clone)]
pub struct AngleNet {
    pub cfg: AngleNetConfig,
    layers: Vec<Linear>,
}

impl AngleNet {
    pub fn new(cfg: &AngleNetConfig, vb: VarBuilder) -> Result<Self> {
        let mut dims = vec![3 * cfg.points];
        dims.extend(&cfg.hidden);
        dims.push(cfg.dof);
        let layers = dims
            .windows(2)
            .enumerate()
            .map(|(i, w)| linear(w[0], w[1], vb.pp(format!("fc{i}"))))
            .collect::<Result<_>>()?;
        Ok(AngleNet { cfg: cfg.clone(), layers })
    }

    /// Raw outputs (B, dof) before the tanh mapping into the limits.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for (i, l) in self.layers.iter().enumerate() {
            h = l.forward(&h)?;
            if i + 1 < self.layers.len() {
                h = h.gelu()?;
            }
        }
        Ok(h)
    }
}

/// How the network's input frame is found, and how outputs map to joint angles.
#[derive(Debug, Clone)]
pub struct AngleFrame {
    /// Root-link model points (indices) and their fixed base-frame positions.
    root_points: Vec<(usize, DVec3)>,
    mid: Vec<f64>,
    half: Vec<f64>,
}

impl AngleFrame {
    pub fn new(robot: &RobotModel) -> AngleFrame {
        let root = robot.chain.root;
        let root_points = robot
            .keypoints
            .points
            .iter()
            .enumerate()
            .filter(|(_, p)| p.link == root)
            .map(|(i, p)| (i, p.offset))
            .collect::<Vec<_>>();
        let (mid, half) = robot
            .chain
            .limits()
            .iter()
            .map(|&(lo, hi)| if lo.is_finite() && hi.is_finite() { ((lo + hi) / 2.0, (hi - lo) / 2.0) } else { (0.0, std::f64::consts::PI) })
            .unzip();
        AngleFrame { root_points, mid, half }
    }

    /// Estimated base pose from the lifted root-link points (None if fewer than three).
    pub fn base_pose(&self, x_cam: &[DVec3]) -> Option<DAffine3> {
        if self.root_points.len() < 3 {
            return None;
        }
        let src: Vec<DVec3> = self.root_points.iter().map(|&(_, p)| p).collect();
        let dst: Vec<DVec3> = self.root_points.iter().map(|&(i, _)| x_cam[i]).collect();
        crate::fit::pose::kabsch(&src, &dst, &vec![1.0; src.len()])
    }

    /// The network input for one frame (3N floats, metres).
    pub fn input(&self, x_cam: &[DVec3], out: &mut Vec<f32>) {
        match self.base_pose(x_cam) {
            Some(t) => {
                let inv = t.inverse();
                for p in x_cam {
                    let b = inv.transform_point3(*p);
                    out.extend_from_slice(&[b.x as f32, b.y as f32, b.z as f32]);
                }
            }
            None => {
                for p in x_cam {
                    let b = *p - x_cam[0];
                    out.extend_from_slice(&[b.x as f32, b.y as f32, b.z as f32]);
                }
            }
        }
    }

    /// Joint angles from one row of raw outputs.
    pub fn joints(&self, raw: &[f32]) -> Vec<f64> {
        raw.iter().enumerate().map(|(j, &o)| self.mid[j] + self.half[j] * (o as f64).tanh()).collect()
    }

    /// The mapping of [`AngleFrame::joints`] on a (B, dof) candle tensor, so that the
    /// training loss compares angles and gradients flow through the tanh.
    pub fn joints_tensor(&self, raw: &Tensor) -> Result<Tensor> {
        let dev = raw.device();
        let mid = Tensor::from_vec(self.mid.iter().map(|&v| v as f32).collect::<Vec<_>>(), (1, self.mid.len()), dev)?;
        let half = Tensor::from_vec(self.half.iter().map(|&v| v as f32).collect::<Vec<_>>(), (1, self.half.len()), dev)?;
        raw.tanh()?.broadcast_mul(&half)?.broadcast_add(&mid)
    }
}
