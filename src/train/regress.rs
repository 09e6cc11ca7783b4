//! Training the regression baseline: the same sampled 2D-3D pairs and the same
//! corruption of the 2D as the score network, an L2 loss on the normalised 3D points.

use super::batch::{lift_batch, point_stats, CondAugment};
use super::loop_::{timed, train, TrainOptions};
use crate::data::synth::CameraRig;
use crate::nn::cond::CondSpace;
use crate::nn::regress::{RegressConfig, RegressNet, RegressNetConfig};
use crate::robot::RobotModel;
use crate::weights::{paths, save_tensors, write_config};
use anyhow::Result;
use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use rand::SeedableRng;
use std::path::Path;

pub struct RegressTraining {
    pub arch: RegressNetConfig,
    pub rig: CameraRig,
    pub augment: CondAugment,
    pub cond: CondSpace,
    pub opts: TrainOptions,
}

/// Trains and writes `out_dir/regress.safetensors` (EMA weights) and `out_dir/regress.json`.
pub fn train_regress(robot: &RobotModel, t: &RegressTraining, out_dir: &Path) -> Result<RegressConfig> {
    let dev = Device::Cpu;
    // Same statistics seed as the score network's, so both normalise alike.
    let mut stat_rng = rand::rngs::StdRng::seed_from_u64(t.opts.seed.wrapping_add(17));
    let norm = point_stats(robot, &t.rig, 20_000, &mut stat_rng)?;
    let varmap = VarMap::new();
    let net = RegressNet::new(&t.arch, crate::train::init::seeded(&varmap, t.opts.seed, &dev))?;
    let (b, n3) = (t.opts.batch, 3 * t.arch.points);
    let outcome = train(&varmap, "regress", &t.opts, |_, rng, prof| {
        let (x0, cond) = timed(&mut prof.batch, || lift_batch(robot, &t.rig, &t.augment, &norm, t.cond, b, rng))?;
        let x0 = Tensor::from_vec(x0, (b, n3), &dev)?;
        let cond = Tensor::from_vec(cond, (b, n3), &dev)?;
        timed(&mut prof.forward, || Ok((net.forward(&cond, true)? - x0)?.sqr()?.mean_all()?))
    })?;
    let cfg = RegressConfig {
        kind: "regress".into(),
        points: robot.keypoints.points.iter().map(|p| p.names.clone()).collect(),
        arch: t.arch.clone(),
        norm_mean: norm.mean,
        norm_std: norm.std,
        cond: t.cond,
        training: outcome.record,
    };
    let (pj, ps) = paths(out_dir, "regress");
    save_tensors(&outcome.ema, &ps)?;
    write_config(&pj, &cfg)?;
    Ok(cfg)
}
