//! Training batches drawn fresh from the synthetic sampler.

use crate::data::synth::{sample_view, CameraRig, View};
use crate::nn::cond::{condition_row_in, CondSpace};
use crate::nn::norm::PointNorm;
use crate::robot::RobotModel;
use anyhow::Result;
use glam::DVec2;
use rand::Rng;
use rand_distr::{Distribution, Normal};

/// How the 2D condition is corrupted in training, so that the model copes with detector
/// noise and with any subset of keypoints.
#[derive(Debug, Clone)]
pub struct CondAugment {
    /// 2D noise std drawn uniformly in 0..max, pixels per 640 px of image width.
    pub noise_px_max: f64,
    /// Share of samples that keep only the metric (DREAM) keypoints.
    pub p_metric_only: f64,
    /// Share of samples with random keypoint drop (each point dropped with prob U(0, 0.5)).
    pub p_random_drop: f64,
}

impl Default for CondAugment {
    fn default() -> Self {
        CondAugment { noise_px_max: 3.0, p_metric_only: 0.2, p_random_drop: 0.3 }
    }
}

/// Noisy, partly dropped pixel keypoints for a view.
pub fn corrupt_uv<R: Rng>(view: &View, robot: &RobotModel, aug: &CondAugment, rng: &mut R) -> Vec<Option<DVec2>> {
    let sigma = rng.random_range(0.0..=aug.noise_px_max) * view.intrinsics.width as f64 / 640.0;
    let n = Normal::new(0.0, sigma.max(1e-12)).expect("std >= 0");
    let mode: f64 = rng.random();
    let p_drop = rng.random_range(0.0..0.5);
    let metric = &robot.keypoints.metric;
    let mut uv: Vec<Option<DVec2>> = view
        .uv
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let keep = if mode < aug.p_metric_only {
                metric.contains(&i)
            } else if mode < aug.p_metric_only + aug.p_random_drop {
                rng.random::<f64>() >= p_drop
            } else {
                true
            };
            keep.then(|| *p + DVec2::new(n.sample(rng), n.sample(rng)))
        })
        .collect();
    // Keep at least three points so the condition says something.
    if uv.iter().filter(|p| p.is_some()).count() < 3 {
        for (i, p) in view.uv.iter().enumerate().take(uv.len()) {
            if metric.contains(&i) {
                uv[i] = Some(*p);
            }
        }
    }
    uv
}

/// One lifting batch: normalised x0 (B x 3N) and condition (B x 3N), row-major.
pub fn lift_batch<R: Rng>(
    robot: &RobotModel,
    rig: &CameraRig,
    aug: &CondAugment,
    norm: &PointNorm,
    space: CondSpace,
    batch: usize,
    rng: &mut R,
) -> Result<(Vec<f32>, Vec<f32>)> {
    let n = robot.keypoints.len();
    let (mut x0, mut cond) = (Vec::with_capacity(batch * 3 * n), Vec::with_capacity(batch * 3 * n));
    for _ in 0..batch {
        let v = sample_view(robot, rig, rng)?;
        norm.normalise(&v.points_cam, &mut x0);
        let uv = corrupt_uv(&v, robot, aug, rng);
        condition_row_in(space, &v.intrinsics, &uv, &mut cond);
    }
    Ok((x0, cond))
}

/// Mean and std per camera axis of the model points over `n` sampled views.
pub fn point_stats<R: Rng>(robot: &RobotModel, rig: &CameraRig, n: usize, rng: &mut R) -> Result<PointNorm> {
    let (mut s, mut s2, mut c) = ([0.0; 3], [0.0; 3], 0.0);
    for _ in 0..n {
        for p in sample_view(robot, rig, rng)?.points_cam {
            for a in 0..3 {
                s[a] += p[a];
                s2[a] += p[a] * p[a];
            }
            c += 1.0;
        }
    }
    let mean = s.map(|v| v / c);
    let std = [0, 1, 2].map(|a| (s2[a] / c - mean[a] * mean[a]).max(1e-12).sqrt());
    Ok(PointNorm { mean, std })
}
