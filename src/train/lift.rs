//! Training the score network: denoising score matching under the VP-SDE, epsilon
//! prediction, on 2D-3D pairs drawn fresh from the synthetic sampler over many cameras.

use super::batch::{lift_batch, point_stats, CondAugment};
use super::loop_::{train, TrainOptions};
use crate::data::synth::CameraRig;
use crate::diffusion::VpSchedule;
use crate::nn::cond::CondSpace;
use crate::nn::score::{ScoreNet, ScoreNetConfig};
use crate::nn::weights::{paths, save_tensors, write_config, LiftConfig};
use crate::robot::RobotModel;
use anyhow::Result;
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use std::path::Path;

pub struct LiftTraining {
    pub arch: ScoreNetConfig,
    pub schedule: VpSchedule,
    pub rig: CameraRig,
    pub augment: CondAugment,
    /// The 2D space of the condition (NCCS unless ablating it).
    pub cond: CondSpace,
    pub opts: TrainOptions,
}

/// Trains and writes `out_dir/lift.safetensors` (EMA weights) and `out_dir/lift.json`.
pub fn train_lift(robot: &RobotModel, t: &LiftTraining, out_dir: &Path) -> Result<LiftConfig> {
    let dev = Device::Cpu;
    let mut stat_rng = rand::rngs::StdRng::seed_from_u64(t.opts.seed.wrapping_add(17));
    let norm = point_stats(robot, &t.rig, 20_000, &mut stat_rng)?;
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &dev);
    let net = ScoreNet::new(&t.arch, vb)?;
    let n3 = 3 * t.arch.points;
    let b = t.opts.batch;
    let sched = t.schedule;
    let outcome = train(&varmap, "lift", &t.opts, |_, rng| {
        let (x0, cond) = lift_batch(robot, &t.rig, &t.augment, &norm, t.cond, b, rng)?;
        let x0 = Tensor::from_vec(x0, (b, n3), &dev)?;
        let cond = Tensor::from_vec(cond, (b, n3), &dev)?;
        let ts: Vec<f32> = (0..b).map(|_| rng.random_range(sched.t_eps..1.0) as f32).collect();
        let (sa, sb): (Vec<f32>, Vec<f32>) = ts
            .iter()
            .map(|&t| {
                let ab = sched.alpha_bar(t as f64);
                (ab.sqrt() as f32, (1.0 - ab).sqrt() as f32)
            })
            .unzip();
        let normal = rand_distr::StandardNormal;
        let z: Vec<f32> = (0..b * n3).map(|_| rand_distr::Distribution::<f32>::sample(&normal, rng)).collect();
        let z = Tensor::from_vec(z, (b, n3), &dev)?;
        let sa = Tensor::from_vec(sa, (b, 1), &dev)?;
        let sb = Tensor::from_vec(sb, (b, 1), &dev)?;
        let xt = (x0.broadcast_mul(&sa)? + z.broadcast_mul(&sb)?)?;
        let tt = Tensor::from_vec(ts, b, &dev)?;
        let eps = net.forward(&xt, &tt, &cond, true)?;
        Ok((eps - z)?.sqr()?.mean_all()?)
    })?;
    let cfg = LiftConfig {
        kind: "lift".into(),
        points: robot.keypoints.points.iter().map(|p| p.names.clone()).collect(),
        arch: t.arch.clone(),
        norm_mean: norm.mean,
        norm_std: norm.std,
        schedule: sched,
        cond: t.cond,
        training: outcome.record,
    };
    let (pj, ps) = paths(out_dir, "lift");
    save_tensors(&outcome.ema, &ps)?;
    write_config(&pj, &cfg)?;
    Ok(cfg)
}
