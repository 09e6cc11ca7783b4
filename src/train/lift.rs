//! Training the score network: denoising score matching under the VP-SDE, epsilon
//! prediction, on 2D-3D pairs drawn fresh from the synthetic sampler over many cameras.
//!
//! Two engines compute the same step: [`Engine::Backprop`] (the default) runs the
//! hand-written pass of [`crate::nn::score_backprop`] over flat buffers;
//! [`Engine::Candle`] runs candle's autograd on [`ScoreNet`], the reference, which
//! the tests hold the other to.

use super::batch::{lift_batch, point_stats, CondAugment};
use super::loop_::{timed, train, train_flat, Engine, Trained, TrainOptions};
use crate::data::synth::CameraRig;
use crate::diffusion::VpSchedule;
use crate::nn::cond::CondSpace;
use crate::nn::norm::PointNorm;
use crate::nn::score::{ScoreNet, ScoreNetConfig};
use crate::nn::score_backprop::{ScoreBackprop, ScoreBatch};
use crate::nn::weights::{paths, save_tensors, varmap_tensors, write_config, LiftConfig};
use crate::robot::RobotModel;
use anyhow::Result;
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use std::path::{Path, PathBuf};

pub struct LiftTraining {
    pub arch: ScoreNetConfig,
    pub schedule: VpSchedule,
    pub rig: CameraRig,
    pub augment: CondAugment,
    /// The 2D space of the condition (NCCS unless ablating it).
    pub cond: CondSpace,
    pub opts: TrainOptions,
    pub engine: Engine,
    /// Start from these weights (`lift.safetensors` of an earlier run) instead of at random.
    pub init: Option<PathBuf>,
}

/// One step's samples, row-major: x_t = sqrt(ab) x0 + sqrt(1 - ab) z at times t.
pub struct DiffusionBatch {
    /// (B, 3N)
    pub xt: Vec<f32>,
    /// (B)
    pub t: Vec<f32>,
    /// (B, 3N)
    pub cond: Vec<f32>,
    /// (B, 3N): the noise the network predicts
    pub z: Vec<f32>,
}

/// Draws one step's batch (both engines draw it alike, from the step's RNG).
pub fn diffusion_batch<R: Rng>(robot: &RobotModel, t: &LiftTraining, norm: &PointNorm, rng: &mut R) -> Result<DiffusionBatch> {
    let b = t.opts.batch;
    let sched = t.schedule;
    let (x0, cond) = lift_batch(robot, &t.rig, &t.augment, norm, t.cond, b, rng)?;
    let n3 = x0.len() / b.max(1);
    let ts: Vec<f32> = (0..b).map(|_| rng.random_range(sched.t_eps..1.0) as f32).collect();
    let normal = rand_distr::StandardNormal;
    let z: Vec<f32> = (0..b * n3).map(|_| rand_distr::Distribution::<f32>::sample(&normal, rng)).collect();
    let mut xt = Vec::with_capacity(b * n3);
    for (i, &tv) in ts.iter().enumerate() {
        let ab = sched.alpha_bar(tv as f64);
        let (sa, sb) = (ab.sqrt() as f32, (1.0 - ab).sqrt() as f32);
        xt.extend((i * n3..(i + 1) * n3).map(|j| x0[j] * sa + z[j] * sb));
    }
    Ok(DiffusionBatch { xt, t: ts, cond, z })
}

/// Trains and writes `out_dir/lift.safetensors` (EMA weights) and `out_dir/lift.json`.
pub fn train_lift(robot: &RobotModel, t: &LiftTraining, out_dir: &Path) -> Result<Trained<LiftConfig>> {
    let dev = Device::Cpu;
    let mut stat_rng = rand::rngs::StdRng::seed_from_u64(t.opts.seed.wrapping_add(17));
    let norm = point_stats(robot, &t.rig, 20_000, &mut stat_rng)?;
    // the reference network gives both engines their initial weights (candle's init)
    let varmap = VarMap::new();
    let net = ScoreNet::new(&t.arch, VarBuilder::from_varmap(&varmap, DType::F32, &dev))?;
    if let Some(init) = &t.init {
        crate::nn::weights::load_into(&varmap, init)?;
        eprintln!("train-lift: starting from {}", init.display());
    }
    let (b, n3) = (t.opts.batch, 3 * t.arch.points);
    let outcome = match t.engine {
        Engine::Candle => train(&varmap, "lift", &t.opts, |_, rng, prof| {
            let d = timed(&mut prof.batch, || diffusion_batch(robot, t, &norm, rng))?;
            timed(&mut prof.forward, || {
                let xt = Tensor::from_vec(d.xt, (b, n3), &dev)?;
                let cond = Tensor::from_vec(d.cond, (b, n3), &dev)?;
                let z = Tensor::from_vec(d.z, (b, n3), &dev)?;
                let tt = Tensor::from_vec(d.t, b, &dev)?;
                let eps = net.forward(&xt, &tt, &cond, true)?;
                Ok((eps - z)?.sqr()?.mean_all()?)
            })
        })?,
        Engine::Backprop => {
            let mut pass = ScoreBackprop::new(&t.arch);
            let init = pass.layout.buffer_from(&varmap_tensors(&varmap), Path::new("the initial weights"))?;
            let layout = pass.layout.clone();
            let p = t.arch.dropout;
            train_flat(&layout, init, &[], "lift", &t.opts, None, |_, rng, params, grad, prof| {
                let d = timed(&mut prof.batch, || diffusion_batch(robot, t, &norm, rng))?;
                let batch = ScoreBatch { x: &d.xt, t: &d.t, cond: &d.cond, target: &d.z };
                // forward and backward are one call; its time is booked as forward
                Ok(timed(&mut prof.forward, || pass.loss_and_grad(params, &batch, (p > 0.0).then_some((p, rng)), grad)))
            })?
        }
    };
    let cfg = LiftConfig {
        kind: "lift".into(),
        points: robot.keypoints.points.iter().map(|p| p.names.clone()).collect(),
        arch: t.arch.clone(),
        norm_mean: norm.mean,
        norm_std: norm.std,
        schedule: t.schedule,
        cond: t.cond,
        training: outcome.record,
    };
    let (pj, ps) = paths(out_dir, "lift");
    save_tensors(&outcome.ema, &ps)?;
    write_config(&pj, &cfg)?;
    Ok(Trained { cfg, profile: outcome.profile })
}
