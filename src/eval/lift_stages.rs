//! Where the paper's pipeline (no refinement) loses its accuracy, stage by stage, on the
//! frames of a DREAM test set: how far the K lifted candidates and their mean lie from the
//! true model points, and what the rigid pose fit makes of true points, of the mean and of
//! the best candidate with joint angles from the angle network or from the closed-form IK.
//! Every figure is a median over frames, metres (angles: radians).

use crate::data::dream::{read_frame, scan_dataset, LengthUnit};
use crate::diffusion::{ddim_sample, DdimConfig, SampleInit};
use crate::fit::{fit_pose, SequentialIk, DEFAULT_POSE_FIT};
use super::add;
use crate::lift::select::{angles, mean_points};
use crate::lift::scale::to_rigid_scale;
use crate::lift::{frame_input, frame_joints, LiftModels};
use crate::nn::cond::condition_row_in;
use crate::robot::RobotModel;
use anyhow::{Context, Result};
use candle_core::Tensor;
use glam::DVec3;
use std::path::Path;

#[derive(Debug, Clone, serde::Serialize)]
pub struct StageErrors {
    pub frames: usize,
    pub k: usize,
    /// Mean distance over all model points of a candidate to the truth.
    pub candidate: f64,
    /// The same after scaling each candidate about the camera to the true mean depth.
    pub candidate_true_depth: f64,
    /// The same after scaling each candidate to the robot's rigid distances (no truth).
    pub candidate_rigid_scale: f64,
    /// The candidate nearest the truth, per frame.
    pub best_candidate: f64,
    /// The candidates' mean (the paper's answer).
    pub mean: f64,
    /// |mean depth of the candidates' mean - true mean depth|.
    pub mean_depth: f64,
    /// Mean absolute joint error of the angle network on the true points.
    pub angles_on_truth_rad: f64,
    /// ADD (metric points) of the rigid fit, by input points and joint source.
    pub add_net_truth: f64,
    pub add_ik_truth: f64,
    pub add_net_mean: f64,
    pub add_ik_mean: f64,
    pub add_net_best: f64,
    pub add_ik_best: f64,
    /// The mean of the candidates each scaled to the rigid distances, and its ADD.
    pub rigid_mean: f64,
    pub add_net_rigid_mean: f64,
    pub add_ik_rigid_mean: f64,
}

fn mean_depth(p: &[DVec3]) -> f64 {
    p.iter().map(|p| p.z).sum::<f64>() / p.len() as f64
}

/// The stage errors on the first `frames` frames of `dataset` (single-frame DDIM, K
/// candidates, `steps` steps, seed 0; every model point observed).
pub fn lift_stage_errors(robot: &RobotModel, m: &LiftModels, dataset: &Path, frames: usize, k: usize, steps: usize) -> Result<StageErrors> {
    let ds = scan_dataset(dataset)?;
    let n = robot.keypoints.len();
    let all = vec![true; n];
    let (mut cond, mut truth, mut metric) = (Vec::new(), Vec::new(), Vec::new());
    for (seq, fr) in ds.frames().take(frames) {
        let frame = read_frame(&fr.path, LengthUnit::M)?;
        let pose = frame.pose().with_context(|| format!("{}: objects[0]: expected the ground-truth pose", fr.path.display()))?;
        let q = frame_joints(robot, &frame, &fr.path)?;
        let input = frame_input(robot, &seq.intrinsics, &frame, &all, 0)?;
        condition_row_in(m.lift_cfg.cond, &input.intrinsics, &input.uv, &mut cond);
        truth.push(robot.model_points_cam(&pose, &q));
        metric.push((robot.metric_points_cam(&pose, &q), q));
    }
    let f = truth.len();
    anyhow::ensure!(f > 0, "{}: no frames", dataset.display());
    let cfg = DdimConfig { steps, eta: 1.0, k, t_start: 1.0, seed: 0 };
    let ids: Vec<u64> = (0..f as u64).collect();
    let cond = Tensor::from_vec(cond, (f, 3 * n), &m.device)?;
    let xs: Vec<f32> = ddim_sample(&m.score, &m.lift_cfg.schedule, &cond, SampleInit::Noise, &cfg, &ids)?.flatten_all()?.to_vec1()?;
    let norm = m.lift_cfg.norm();
    let ik = SequentialIk::new(robot);
    // the lifter's own angle-network call, one point set at a time
    let q_net = |x: &[DVec3]| -> Result<Vec<f64>> { Ok(angles(m, &[vec![x.to_vec()]], crate::infer::matmul::Kernel::Rows)?.swap_remove(0).swap_remove(0)) };
    // ADD of the rigid fit of the model at joints q onto the points x.
    let add_fit = |x: &[DVec3], q: &[f64], gt: &[DVec3]| match fit_pose(DEFAULT_POSE_FIT, &robot.model_points_base(q), x, &all) {
        Some(p) => add(&robot.metric_points_cam(&p, q), gt),
        None => f64::INFINITY,
    };
    // The rigid fit's ADD on points x with the network's joints and with the IK started
    // from them, and the network's joints.
    let fits = |x: &[DVec3], gt: &[DVec3]| -> Result<(f64, f64, Vec<f64>)> {
        let qn = q_net(x)?;
        let qi = ik.solve(robot, x, &qn).map(|(_, q)| q).unwrap_or_else(|| qn.clone());
        Ok((add_fit(x, &qn, gt), add_fit(x, &qi, gt), qn))
    };
    let pairs = robot.rigid_distances();
    let mut col: [Vec<f64>; 16] = Default::default();
    for (fi, (t, (gt, q_true))) in truth.iter().zip(&metric).enumerate() {
        let cs: Vec<Vec<DVec3>> = xs[fi * k * 3 * n..(fi + 1) * k * 3 * n].chunks_exact(3 * n).map(|r| norm.denormalise(r)).collect();
        let errs: Vec<f64> = cs.iter().map(|c| add(c, t)).collect();
        col[0].extend(&errs);
        for c in &cs {
            let s = mean_depth(t) / mean_depth(c);
            col[1].push(add(&c.iter().map(|p| *p * s).collect::<Vec<_>>(), t));
        }
        let bi = (0..k).min_by(|&a, &b| errs[a].total_cmp(&errs[b])).expect("k >= 1");
        col[2].push(errs[bi]);
        let mean = mean_points(&cs);
        col[3].push(add(&mean, t));
        col[4].push((mean_depth(&mean) - mean_depth(t)).abs());
        let (net, by_ik, qt) = fits(t, gt)?;
        col[5].push(qt.iter().zip(q_true).map(|(a, b)| (a - b).abs()).sum::<f64>() / qt.len() as f64);
        col[6].push(net);
        col[7].push(by_ik);
        let (net, by_ik, _) = fits(&mean, gt)?;
        col[8].push(net);
        col[9].push(by_ik);
        let (net, by_ik, _) = fits(&cs[bi], gt)?;
        col[10].push(net);
        col[11].push(by_ik);
        let scaled: Vec<Vec<DVec3>> = cs.iter().map(|c| to_rigid_scale(c, &pairs)).collect();
        col[12].extend(scaled.iter().map(|c| add(c, t)));
        let rigid_mean = mean_points(&scaled);
        col[13].push(add(&rigid_mean, t));
        let (net, by_ik, _) = fits(&rigid_mean, gt)?;
        col[14].push(net);
        col[15].push(by_ik);
    }
    let [c0, c1, c2, c3, c4, c5, c6, c7, c8, c9, c10, c11, c12, c13, c14, c15] = col.map(|v| super::quantiles(v, [0.5])[0]);
    Ok(StageErrors {
        frames: f,
        k,
        candidate: c0,
        candidate_true_depth: c1,
        candidate_rigid_scale: c12,
        best_candidate: c2,
        mean: c3,
        mean_depth: c4,
        angles_on_truth_rad: c5,
        add_net_truth: c6,
        add_ik_truth: c7,
        add_net_mean: c8,
        add_ik_mean: c9,
        add_net_best: c10,
        add_ik_best: c11,
        rigid_mean: c13,
        add_net_rigid_mean: c14,
        add_ik_rigid_mean: c15,
    })
}
