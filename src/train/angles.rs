//! Training the joint-angle network on lifted-like 3D points: exact FK points in random
//! camera poses plus noise of the size the lifting leaves, L1 loss on the angles.

use super::loop_::{timed, train, TrainOptions};
use crate::data::synth::{sample_view, CameraRig};
use crate::nn::angles::{AngleConfig, AngleFrame, AngleNet, AngleNetConfig};
use crate::robot::RobotModel;
use crate::weights::{paths, save_tensors, write_config};
use anyhow::Result;
use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use glam::DVec3;
use rand::Rng;
use rand_distr::{Distribution, Normal};
use std::path::Path;

pub struct AngleTraining {
    pub arch: AngleNetConfig,
    pub rig: CameraRig,
    /// 3D noise std drawn uniformly in 0..max, metres.
    pub noise_m_max: f64,
    pub opts: TrainOptions,
}

pub fn train_angles(robot: &RobotModel, t: &AngleTraining, out_dir: &Path) -> Result<AngleConfig> {
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let vb = crate::train::init::seeded(&varmap, t.opts.seed, &dev);
    let net = AngleNet::new(&t.arch, vb)?;
    let frame = AngleFrame::new(robot);
    let (b, n3, dof) = (t.opts.batch, 3 * t.arch.points, t.arch.dof);
    let outcome = train(&varmap, "angles", &t.opts, |_, rng, prof| {
        let (x, q) = timed(&mut prof.batch, || -> Result<(Tensor, Tensor)> {
            let (mut xs, mut qs) = (Vec::with_capacity(b * n3), Vec::with_capacity(b * dof));
            for _ in 0..b {
                let v = sample_view(robot, &t.rig, rng)?;
                let sigma = rng.random_range(0.0..=t.noise_m_max);
                let n = Normal::new(0.0, sigma.max(1e-12))?;
                let noisy: Vec<DVec3> = v.points_cam.iter().map(|p| *p + DVec3::new(n.sample(rng), n.sample(rng), n.sample(rng))).collect();
                frame.input(&noisy, &mut xs);
                qs.extend(v.q.iter().map(|&q| q as f32));
            }
            Ok((Tensor::from_vec(xs, (b, n3), &dev)?, Tensor::from_vec(qs, (b, dof), &dev)?))
        })?;
        timed(&mut prof.forward, || Ok((frame.joints_tensor(&net.forward(&x)?)? - q)?.abs()?.mean_all()?))
    })?;
    let cfg = AngleConfig {
        kind: "angles".into(),
        points: robot.keypoints.points.iter().map(|p| p.names.clone()).collect(),
        joints: robot.chain.dof_names(),
        arch: t.arch.clone(),
        training: outcome.record,
    };
    let (pj, ps) = paths(out_dir, "angles");
    save_tensors(&outcome.ema, &ps)?;
    write_config(&pj, &cfg)?;
    Ok(cfg)
}
