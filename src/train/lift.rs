//! Training the score network: denoising score matching under the VP-SDE, epsilon
//! prediction, on 2D-3D pairs drawn fresh from the synthetic sampler over many cameras.
//!
//! Two engines compute the same step: [`Engine::Backprop`] (the default) runs the
//! hand-written pass of [`crate::train::backprop::score`] over flat buffers;
//! [`Engine::Candle`] runs candle's autograd on [`ScoreNet`], the reference, which
//! the tests hold the other to.

use super::batch::{lift_batch, point_stats, CondAugment};
use super::loop_::{timed, train, train_flat, Engine, StepProfile, Trained, TrainOptions, Validation};
use crate::data::synth::CameraRig;
use crate::diffusion::VpSchedule;
use crate::nn::cond::CondSpace;
use crate::nn::norm::PointNorm;
use crate::nn::score::{LiftConfig, ScoreNet, ScoreNetConfig};
use crate::robot::RobotModel;
use crate::train::backprop::score::{ScoreBackprop, ScoreBatch};
use crate::weights::{paths, save_tensors, varmap_tensors, write_config, TrainRecord};
use anyhow::Result;
use candle_core::{Device, Tensor};
use candle_nn::VarMap;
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
    /// Measure the EMA weights on a fixed keypoint set every so many steps (hand-written
    /// engine): `lift.val.jsonl` in the work folder.
    pub validation: Option<LiftValidation>,
    /// How the noise-prediction error of each sample is weighted by its time.
    pub loss_weight: LossWeight,
}

/// The weight of a sample at time t in the loss.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum LossWeight {
    /// Every time alike: plain noise-prediction MSE (DDPM's simple loss).
    #[default]
    Uniform,
    /// The paper's lambda(t) = beta(t) on ||score + z / sigma||^2, which is beta(t) /
    /// sigma(t)^2 on the noise error: 20 at t = 0.1 and at t = 1, 11 near t = 0.5, and
    /// rising as 1 / t below 0.1 (1100 at t = 0.001).
    /// Divided by its mean over t ~ U(t_eps, 1), so that the loss keeps its scale.
    Beta,
}

impl LossWeight {
    /// Each sample's weight at times `ts` (empty for uniform).
    pub fn weights(self, sched: &VpSchedule, ts: &[f32]) -> Vec<f32> {
        match self {
            LossWeight::Uniform => Vec::new(),
            LossWeight::Beta => {
                let w = |t: f64| sched.beta(t) / (1.0 - sched.alpha_bar(t));
                // The mean over U(t_eps, 1) in closed form: with u = 1 - alpha_bar,
                // du = alpha_bar beta dt, so beta / u dt = du / (u (1 - u)) = d ln(u / (1 - u)).
                let logit = |t: f64| ((1.0 - sched.alpha_bar(t)) / sched.alpha_bar(t)).ln();
                let mean = (logit(1.0) - logit(sched.t_eps)) / (1.0 - sched.t_eps);
                ts.iter().map(|&t| (w(t as f64) / mean) as f32).collect()
            }
        }
    }
}

/// A fixed validation set for learning curves: the paper's pipeline (no refinement) on
/// a DREAM keypoint folder, with the shipped angle network.
#[derive(Clone, Debug)]
pub struct LiftValidation {
    /// A DREAM keypoint folder (`robokeygen synth-keypoints`), never trained on.
    pub data: PathBuf,
    pub every: usize,
    /// Candidates and DDIM steps of the validation runs.
    pub k: usize,
    pub steps: usize,
    /// The angle network's folder (`angles.*`).
    pub angles: PathBuf,
}

/// The paper's pipeline (single-frame, K candidates, no refinement) with score-network
/// weights `weights` on `v.data`: AUC@0.1, median and mean ADD, misses.
pub fn validate_lift(robot: &RobotModel, cfg: &LiftConfig, weights: &std::collections::HashMap<String, Tensor>, v: &LiftValidation, scratch: &Path) -> Result<serde_json::Value> {
    use crate::lift::{point_mask, LiftModels, LiftOptions, Lifter};
    let dir = scratch.join("val-weights");
    let (pj, ps) = paths(&dir, "lift");
    save_tensors(weights, &ps)?;
    write_config(&pj, cfg)?;
    let models = LiftModels::load_mixed(&dir, &v.angles, robot)?;
    let lifter = Lifter::new(robot, &models, LiftOptions { k: v.k, steps: v.steps, refine: false, max_residual_px: 0.0, ..Default::default() })?;
    let mask = point_mask(robot, "all")?;
    let out = scratch.join("lift.val.preds.jsonl");
    let run = crate::lift::run::DatasetRun { dataset: &v.data, out: &out, units: crate::data::dream::LengthUnit::M, mask: &mask, batch: 64, known_joints: false, output: Default::default() };
    crate::lift::run::lift_dataset(&lifter, &run, || {})?;
    let (s, _) = crate::eval::evaluate(&v.data, &out, crate::data::dream::LengthUnit::M, &robot.keypoints.metric_names)?;
    let num = |x: f64| if x.is_finite() { serde_json::json!(x) } else { serde_json::Value::Null };
    Ok(serde_json::json!({"frames": s.frames, "auc_norefine": s.auc, "median_add_m": num(s.median), "mean_add_m": num(s.mean), "misses": s.misses}))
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
    /// (B) or empty: each sample's loss weight ([`LossWeight`]).
    pub w: Vec<f32>,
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
    let w = t.loss_weight.weights(&sched, &ts);
    Ok(DiffusionBatch { xt, t: ts, cond, z, w })
}

fn lift_config(robot: &RobotModel, t: &LiftTraining, norm: &PointNorm, training: TrainRecord) -> LiftConfig {
    LiftConfig {
        kind: "lift".into(),
        points: robot.keypoints.points.iter().map(|p| p.names.clone()).collect(),
        arch: t.arch.clone(),
        norm_mean: norm.mean,
        norm_std: norm.std,
        schedule: t.schedule,
        cond: t.cond,
        training,
    }
}

/// The normalisation of the run's points: that of the network it continues (`--init`'s
/// lift.json beside it, which the weights were trained with), else statistics of the
/// run's own sampling envelope.
fn start_norm(robot: &RobotModel, t: &LiftTraining) -> Result<PointNorm> {
    if let Some(json) = t.init.as_ref().map(|i| i.with_file_name("lift.json")).filter(|j| j.is_file()) {
        let cfg: LiftConfig = crate::weights::read_config(&json)?;
        return Ok(PointNorm { mean: cfg.norm_mean, std: cfg.norm_std });
    }
    let mut stat_rng = rand::rngs::StdRng::seed_from_u64(t.opts.seed.wrapping_add(17));
    point_stats(robot, &t.rig, 20_000, &mut stat_rng)
}

/// Trains and writes `out_dir/lift.safetensors` (EMA weights) and `out_dir/lift.json`.
pub fn train_lift(robot: &RobotModel, t: &LiftTraining, out_dir: &Path) -> Result<Trained<LiftConfig>> {
    let dev = Device::Cpu;
    let norm = start_norm(robot, t)?;
    // the reference network gives both engines their initial weights (drawn from the seed)
    let varmap = VarMap::new();
    let net = ScoreNet::new(&t.arch, crate::train::init::seeded(&varmap, t.opts.seed, &dev))?;
    if let Some(init) = &t.init {
        crate::weights::load_into(&varmap, init)?;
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
                let err = (eps - z)?.sqr()?;
                let err = if d.w.is_empty() { err } else { err.broadcast_mul(&Tensor::from_vec(d.w, (b, 1), &dev)?)? };
                Ok(err.mean_all()?)
            })
        })?,
        Engine::Backprop => {
            let mut pass = ScoreBackprop::new(&t.arch);
            let init = pass.layout.buffer_from(&varmap_tensors(&varmap), Path::new("the initial weights"))?;
            let layout = pass.layout.clone();
            let p = t.arch.dropout;
            let cfg = lift_config(robot, t, &norm, TrainRecord::default());
            let validation = t.validation.as_ref().map(|v| Validation { every: v.every, run: Box::new(move |w: &std::collections::HashMap<String, Tensor>| validate_lift(robot, &cfg, w, v, &t.opts.work_dir)) });
            train_flat(&layout, init, &[], "lift", &t.opts, validation, |_, rng, params: &mut [f32], grad: &mut [f32], prof: &mut StepProfile| {
                let d = timed(&mut prof.batch, || diffusion_batch(robot, t, &norm, rng))?;
                let batch = ScoreBatch { x: &d.xt, t: &d.t, cond: &d.cond, target: &d.z, weight: &d.w };
                // forward and backward are one call; its time is booked as forward
                Ok(timed(&mut prof.forward, || pass.loss_and_grad(params, &batch, (p > 0.0).then_some((p, rng)), grad)))
            })?
        }
    };
    let cfg = lift_config(robot, t, &norm, outcome.record);
    let (pj, ps) = paths(out_dir, "lift");
    save_tensors(&outcome.ema, &ps)?;
    write_config(&pj, &cfg)?;
    Ok(Trained { cfg, profile: outcome.profile })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn beta_weights_average_one_and_favour_small_times() {
        let s = VpSchedule::default();
        assert!(LossWeight::Uniform.weights(&s, &[0.1, 0.5]).is_empty());
        let n = 100_000;
        let ts: Vec<f32> = (0..n).map(|i| (s.t_eps + (1.0 - s.t_eps) * (i as f64 + 0.5) / n as f64) as f32).collect();
        let w = LossWeight::Beta.weights(&s, &ts);
        let mean = w.iter().map(|&v| v as f64).sum::<f64>() / n as f64;
        assert!((mean - 1.0).abs() < 1e-3, "mean weight {mean}");
        let at = |t: f32| LossWeight::Beta.weights(&s, &[t])[0];
        // beta / sigma^2 before normalising: 20.2 at t = 0.1, 10.9 at 0.5, 20.0 at 1
        assert!((at(0.1) / at(1.0) - 1.01).abs() < 0.02, "{} {}", at(0.1), at(1.0));
        assert!((at(0.5) / at(1.0) - 0.546).abs() < 0.02, "{} {}", at(0.5), at(1.0));
        assert!(at(0.001) > 20.0 * at(0.5), "{} {}", at(0.001), at(0.5));
    }
}
