//! The GPU score network and sampler against the candle reference: a small random-weight
//! network (hidden 64, time 32, one block, 8 groups, 17 points) saved to a safetensors file
//! and read back by both, and the shipped lifting weights.

use super::{rand_vec, tensor, values, Check, Size};
use crate::diffusion::{ddim_sample, DdimConfig, SampleInit, VpSchedule};
use crate::gpu::{GpuContext, GpuSampler, GpuScoreNet};
use crate::nn::score::{ScoreNet, ScoreNetConfig};
use anyhow::{Context, Result};
use candle_core::{DType, Device};
use candle_nn::{VarBuilder, VarMap};
use rand::{rngs::StdRng, Rng, SeedableRng};
use std::sync::Arc;

pub const NORM_MEAN: [f64; 3] = [0.05, -0.1, 2.0];
pub const NORM_STD: [f64; 3] = [0.2, 0.25, 0.6];

pub fn all(ctx: &Arc<GpuContext>, size: Size) -> Result<Vec<Check>> {
    Ok(vec![score_forward(ctx)?, sampler(ctx)?, sampler_trained(ctx, size)?])
}

/// The small network's architecture.
pub fn small_config() -> ScoreNetConfig {
    ScoreNetConfig { points: 17, hidden: 64, time_dim: 32, blocks: 1, groups: 8, dropout: 0.0 }
}

/// A random candle ScoreNet (group-norm affines randomised too), and the same weights
/// read back from a safetensors file onto the device.
pub fn random_nets(ctx: &Arc<GpuContext>, seed: u64) -> Result<(ScoreNet, GpuScoreNet)> {
    let cfg = small_config();
    let vm = VarMap::new();
    let net = ScoreNet::new(&cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu))?;
    let mut rng = StdRng::seed_from_u64(seed);
    for (name, var) in vm.data().lock().expect("varmap lock").iter() {
        if name.contains("norm.") {
            let v: Vec<f32> = (0..cfg.hidden).map(|_| rng.random_range(0.5f32..1.5) - if name.ends_with("bias") { 1.0 } else { 0.0 }).collect();
            var.set(&tensor(&v, &[cfg.hidden])?)?;
        }
    }
    let dir = std::env::temp_dir().join(format!("robokeygen-selftest-sampler-{}-{seed}", std::process::id()));
    let path = dir.join("lift.safetensors");
    crate::weights::save_tensors(&crate::weights::varmap_tensors(&vm), &path)?;
    let gpu = GpuScoreNet::from_safetensors(ctx.clone(), &cfg, &path);
    let _ = std::fs::remove_dir_all(&dir);
    Ok((net, gpu?))
}

/// The forward at batch 37; error max |a - b| / max |b|.
pub fn score_forward(ctx: &Arc<GpuContext>) -> Result<Check> {
    let mut c = Check::new("score network forward");
    let (net, gpu) = random_nets(ctx, 1)?;
    let mut rng = StdRng::seed_from_u64(2);
    let (b, n3) = (37, 3 * small_config().points);
    let x = rand_vec(&mut rng, b * n3, -2.0, 2.0);
    let t: Vec<f32> = (0..b).map(|_| rng.random_range(1e-3f32..1.0)).collect();
    let cond: Vec<f32> = (0..b * n3).map(|i| if i % 3 == 2 { (i % 5 != 0) as u8 as f32 } else { rng.random_range(-1.0f32..1.0) }).collect();
    let want = values(&net.forward(&tensor(&x, &[b, n3])?, &tensor(&t, &[b])?, &tensor(&cond, &[b, n3])?, false)?)?;
    let got = gpu.forward(&x, &t, &cond)?;
    c.case(format!("batch {b}"), super::rel_to_scale(&got, &want, 0.1)?, 1e-4);
    Ok(c)
}

/// diffusion::ddim_sample on the CPU (flattened candidates).
pub fn cpu_sample(net: &ScoreNet, sched: &VpSchedule, cond: &[f32], frames: &[u64], init: Option<&[f32]>, cfg: &DdimConfig) -> Result<Vec<f32>> {
    let n3 = 3 * net.cfg.points;
    let c = tensor(cond, &[frames.len(), n3])?;
    let it = init.map(|p| tensor(p, &[frames.len() * cfg.k, n3])).transpose()?;
    let si = match &it {
        Some(t) => SampleInit::From(t),
        None => SampleInit::Noise,
    };
    values(&ddim_sample(net, sched, &c, si, cfg, frames)?)
}

/// Largest difference in metres after de-normalisation by `std`, and the output's scale.
fn err_m(got: &[f32], want: &[f32], std: [f64; 3]) -> (f64, f64) {
    let err = got.iter().zip(want).enumerate().map(|(i, (x, y))| ((x - y).abs() as f64) * std[i % 3]).fold(0.0, f64::max);
    let scale = want.iter().enumerate().map(|(i, v)| (v.abs() as f64) * std[i % 3]).fold(0.0, f64::max);
    (if got.len() == want.len() { err } else { f64::NAN }, scale)
}

/// Sampling from noise, online from a previous estimate, and deterministic DDIM (eta 0),
/// with the candidates' mean and spread. An untrained network's x0 estimate at t = 1 is
/// (x - sqrt(1 - ab) eps) / sqrt(ab) with 1 / sqrt(ab) = 152: its candidates are hundreds
/// of metres wide, where f32 alone leaves 1e-4 m. So the tolerance is 1e-4 m, or 1e-4 m
/// per metre of output beyond a metre.
pub fn sampler(ctx: &Arc<GpuContext>) -> Result<Check> {
    let mut c = Check::new("sampler (random weights)");
    let (net, gpu) = random_nets(ctx, 3)?;
    let sampler = GpuSampler::new(gpu, NORM_MEAN, NORM_STD);
    let sched = VpSchedule::default();
    let mut rng = StdRng::seed_from_u64(4);
    let n = small_config().points;
    let frames = [5u64, 0, 1 << 35];
    let cond = rand_vec(&mut rng, frames.len() * 3 * n, -1.0, 1.0);
    let single = DdimConfig { steps: 6, eta: 1.0, k: 4, t_start: 1.0, seed: 9 };
    let prev = rand_vec(&mut rng, frames.len() * 4 * 3 * n, -1.5, 1.5);
    let online = DdimConfig { steps: 3, eta: 1.0, k: 4, t_start: 0.3, seed: 10 };
    let ddim_eta0 = DdimConfig { steps: 5, eta: 0.0, k: 3, t_start: 1.0, seed: 11 };
    for (name, cfg, init) in [("from noise", single, None), ("online", online, Some(&prev[..])), ("eta 0", ddim_eta0, None)] {
        let want = cpu_sample(&net, &sched, &cond, &frames, init, &cfg)?;
        let got = sampler.sample_reduced(&cond, &frames, init, &cfg, &sched)?;
        let (err, scale) = err_m(&got.candidates, &want, NORM_STD);
        let tol = 1e-4 * scale.max(1.0);
        c.case(format!("{name} candidates (m)"), err, tol);
        // the reduction against the same figures from the CPU candidates
        let pt = |f: usize, k: usize, p: usize, a: usize| want[((f * cfg.k + k) * n + p) * 3 + a] as f64 * NORM_STD[a] + NORM_MEAN[a];
        let (mut mean_err, mut spread_err) = (0f64, 0f64);
        for f in 0..frames.len() {
            let m = |p: usize, a: usize| (0..cfg.k).map(|k| pt(f, k, p, a)).sum::<f64>() / cfg.k as f64;
            let spread = (0..cfg.k).map(|k| (0..n).map(|p| (0..3).map(|a| (pt(f, k, p, a) - m(p, a)).powi(2)).sum::<f64>().sqrt()).sum::<f64>() / n as f64).sum::<f64>() / cfg.k as f64;
            spread_err = spread_err.max((got.spread_m[f] as f64 - spread).abs());
            for p in 0..n {
                for a in 0..3 {
                    mean_err = mean_err.max((got.mean_m[(f * n + p) * 3 + a] as f64 - m(p, a)).abs());
                }
            }
        }
        c.case(format!("{name} mean (m)"), mean_err, tol);
        c.case(format!("{name} spread (m)"), spread_err, tol);
    }
    Ok(c)
}

/// With trained weights x0 stays near the data: the sampler from pure noise must land within
/// 1e-4 m of the candle sampler. The shipped weights/ROBOT/lift.* (or `ROBOKEYGEN_LIFT_DIR`);
/// Full: K = 10, 20 steps (the shipped defaults); Quick: K = 4, 6 steps.
pub fn sampler_trained(ctx: &Arc<GpuContext>, size: Size) -> Result<Check> {
    use crate::weights::{load_into, paths, read_config};
    use crate::nn::score::LiftConfig;
    let mut c = Check::new("sampler (shipped weights)");
    let dir = std::env::var("ROBOKEYGEN_LIFT_DIR").map(std::path::PathBuf::from).unwrap_or_else(|_| crate::lift::builtin_weights_dir());
    let (lj, ls) = paths(&dir, "lift");
    let lc: LiftConfig = read_config(&lj)?;
    let vm = VarMap::new();
    let net = ScoreNet::new(&lc.arch, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu))?;
    load_into(&vm, &ls)?;
    let (sampler, _) = GpuSampler::load(ctx.clone(), &dir).with_context(|| format!("loading {}", dir.display()))?;
    let n = lc.arch.points;
    let mut rng = StdRng::seed_from_u64(8);
    // plausible conditions: NCCS points inside the image, all visible
    let frames = [3u64, 17];
    let cond: Vec<f32> = (0..frames.len() * 3 * n).map(|i| if i % 3 == 2 { 1.0 } else { rng.random_range(-0.3f32..0.3) }).collect();
    let cfg = match size {
        Size::Full => DdimConfig { steps: 20, eta: 1.0, k: 10, t_start: 1.0, seed: 0 },
        Size::Quick => DdimConfig { steps: 6, eta: 1.0, k: 4, t_start: 1.0, seed: 0 },
    };
    let want = cpu_sample(&net, &lc.schedule, &cond, &frames, None, &cfg)?;
    let got = sampler.sample(&cond, &frames, None, &cfg, &lc.schedule)?;
    let (err, _) = err_m(&got, &want, lc.norm_std);
    c.case(format!("K {}, {} steps (m)", cfg.k, cfg.steps), err, 1e-4);
    Ok(c)
}
