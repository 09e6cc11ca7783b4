//! DDIM over K candidates per frame, in continuous VP time: with candle (the reference the
//! WGSL sampler and the flat CPU sampler are checked against), and on flat buffers with
//! [`ScoreInfer`] (the CPU lifting path).
//!
//! Step t -> t' (ab = alpha_bar): x0 = (x - sqrt(1 - ab) eps) / sqrt(ab),
//! c1 = eta sqrt((1 - ab/ab') (1 - ab') / (1 - ab)), c2 = sqrt(1 - ab' - c1^2),
//! x' = sqrt(ab') x0 + c1 z + c2 eps. The last step lands on t' = 0, where x' = x0.

use super::{NoiseStream, VpSchedule};
use crate::infer::matmul::Kernel;
use crate::infer::score::ScoreInfer;
use crate::nn::score::ScoreNet;
use candle_core::{Device, Result, Tensor};

#[derive(Debug, Clone, Copy)]
pub struct DdimConfig {
    pub steps: usize,
    pub eta: f64,
    /// Candidates per frame.
    pub k: usize,
    /// Start time: 1 from pure noise; online mode starts lower from the previous estimate.
    pub t_start: f64,
    pub seed: u64,
}

/// Where sampling starts.
pub enum SampleInit<'a> {
    /// Pure noise at t = 1.
    Noise,
    /// The previous estimate (F*K, 3N), normalised, noised to `t_start`.
    From(&'a Tensor),
}

/// Time grid t_start = t_0 > ... > t_steps = 0 (also the GPU sampler's).
pub fn time_grid(cfg: &DdimConfig) -> Vec<f64> {
    (0..=cfg.steps).map(|i| cfg.t_start * (1.0 - i as f64 / cfg.steps as f64)).collect()
}

/// Stream of frame `frame`'s noise at sampler step `step` (step 0 = the start noise).
pub fn stream_id(frame: u64, step: usize) -> u64 {
    frame.wrapping_mul(1024).wrapping_add(step as u64)
}

/// Noise for all frames at one step: frame f's K x 3N block comes from its own stream, so
/// a frame's samples do not depend on which other frames share its batch.
fn noise_flat(seed: u64, frames: &[u64], step: usize, per_frame: usize) -> Vec<f32> {
    let mut v = Vec::with_capacity(frames.len() * per_frame);
    for &fr in frames {
        v.extend(NoiseStream::new(seed, stream_id(fr, step)).fill(per_frame));
    }
    v
}

fn noise(seed: u64, frames: &[u64], step: usize, per_frame: usize, dev: &Device) -> Result<Tensor> {
    Tensor::from_vec(noise_flat(seed, frames, step, per_frame), frames.len() * per_frame, dev)
}

/// (c1, c2) of the step from alpha_bar `ab` to `abn` (the module's formulas; also the GPU
/// sampler's step table).
pub fn noise_coefs(ab: f64, abn: f64, eta: f64) -> (f64, f64) {
    let c1 = eta * ((1.0 - ab / abn) * (1.0 - abn) / (1.0 - ab)).max(0.0).sqrt();
    let c2 = (1.0 - abn - c1 * c1).max(0.0).sqrt();
    (c1, c2)
}

/// The coefficients of the step t -> t': (alpha_bar(t), alpha_bar(t'), c1, c2).
fn step_coefs(sched: &VpSchedule, t: f64, tn: f64, eta: f64) -> (f64, f64, f64, f64) {
    let (ab, abn) = (sched.alpha_bar(t), sched.alpha_bar(tn));
    let (c1, c2) = noise_coefs(ab, abn, eta);
    (ab, abn, c1, c2)
}

/// Samples (F*K, 3N) normalised candidates for a condition of F rows (frame f's candidates
/// are rows f*K .. f*K+K). `frames[f]` is frame f's identity (its noise stream).
pub fn ddim_sample(net: &ScoreNet, sched: &VpSchedule, cond: &Tensor, init: SampleInit, cfg: &DdimConfig, frames: &[u64]) -> Result<Tensor> {
    let dev = cond.device();
    let f = cond.dims2()?.0;
    assert_eq!(f, frames.len(), "one frame id per condition row");
    let b = f * cfg.k;
    let n3 = 3 * net.cfg.points;
    let cache = net.cond_cache(cond)?.repeat_rows(cfg.k)?;
    let ts = time_grid(cfg);
    let z = |step: usize| noise(cfg.seed, frames, step, cfg.k * n3, dev)?.reshape((b, n3));
    let z0 = z(0)?;
    let mut x = match init {
        SampleInit::Noise => z0,
        SampleInit::From(prev) => {
            let ab = sched.alpha_bar(cfg.t_start);
            ((prev * ab.sqrt())? + (z0 * (1.0 - ab).sqrt())?)?
        }
    };
    for i in 0..cfg.steps {
        let (t, tn) = (ts[i], ts[i + 1]);
        let (ab, abn, c1, c2) = step_coefs(sched, t, tn, cfg.eta);
        let tt = Tensor::full(t as f32, b, dev)?;
        let eps = net.forward_cached(&x, &tt, &cache, false)?;
        let x0 = ((&x - (&eps * (1.0 - ab).sqrt())?)? / ab.sqrt())?;
        x = ((x0 * abn.sqrt())? + (eps * c2)?)?;
        if c1 > 0.0 {
            x = (x + (z(i + 1)? * c1)?)?;
        }
    }
    Ok(x)
}

/// [`ddim_sample`] on flat buffers: the same candidates (F K, 3N), row-major, from the same
/// noise streams, for conditions (F, 3N) and, online, a start (F K, 3N); the network's
/// products on `kernel` ([`Kernel::Rows`]: each frame's candidates do not depend on the
/// frames sampled with it).
pub fn ddim_sample_flat(net: &ScoreInfer, sched: &VpSchedule, cond: &[f32], init: Option<&[f32]>, cfg: &DdimConfig, frames: &[u64], kernel: Kernel) -> Vec<f32> {
    let n3 = 3 * net.cfg().points;
    let f = frames.len();
    assert_eq!(cond.len(), f * n3, "one condition row per frame");
    let cproj = net.cond_proj(cond, f, kernel);
    let ts = time_grid(cfg);
    let per_frame = cfg.k * n3;
    let mut x = noise_flat(cfg.seed, frames, 0, per_frame);
    if let Some(prev) = init {
        let ab = sched.alpha_bar(cfg.t_start);
        let (a, z) = (ab.sqrt() as f32, (1.0 - ab).sqrt() as f32);
        x.iter_mut().zip(prev).for_each(|(x, p)| *x = p * a + *x * z);
    }
    for i in 0..cfg.steps {
        let (t, tn) = (ts[i], ts[i + 1]);
        let (ab, abn, c1, c2) = step_coefs(sched, t, tn, cfg.eta);
        let eps = net.eps(&x, cfg.k, &net.time_proj(t as f32), &cproj, kernel);
        let (se, sa, sn) = ((1.0 - ab).sqrt() as f32, ab.sqrt() as f32, abn.sqrt() as f32);
        let c2 = c2 as f32;
        x.iter_mut().zip(&eps).for_each(|(x, e)| *x = (*x - e * se) / sa * sn + e * c2);
        if c1 > 0.0 {
            let c1 = c1 as f32;
            x.iter_mut().zip(noise_flat(cfg.seed, frames, i + 1, per_frame)).for_each(|(x, z)| *x += z * c1);
        }
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::score::ScoreNetConfig;
    use candle_nn::VarMap;
    use rand::{Rng, SeedableRng};

    /// The flat sampler gives the candle sampler's candidates, from noise and from a
    /// previous estimate, deterministic and stochastic.
    #[test]
    fn flat_sampler_equals_the_candle_one() {
        let ncfg = ScoreNetConfig { points: 4, hidden: 32, time_dim: 16, blocks: 2, groups: 8, dropout: 0.0 };
        let varmap = VarMap::new();
        let dev = Device::Cpu;
        let net = ScoreNet::new(&ncfg, crate::train::init::seeded(&varmap, 5, &dev)).unwrap();
        let flat = ScoreInfer::from_tensors(&ncfg, &crate::weights::varmap_tensors(&varmap), std::path::Path::new("test")).unwrap();
        let sched = VpSchedule::default();
        let n3 = 3 * ncfg.points;
        let mut rng = rand::rngs::StdRng::seed_from_u64(6);
        let frames = [11u64, 12];
        let cond: Vec<f32> = (0..frames.len() * n3).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        let ct = Tensor::from_vec(cond.clone(), (frames.len(), n3), &dev).unwrap();
        for (eta, t_start, warm) in [(1.0, 1.0, false), (0.0, 1.0, false), (1.0, 0.1, true)] {
            let cfg = DdimConfig { steps: 4, eta, k: 3, t_start, seed: 9 };
            let prev: Vec<f32> = (0..frames.len() * cfg.k * n3).map(|_| rng.random_range(-1.0f32..1.0)).collect();
            let pt = Tensor::from_vec(prev.clone(), (frames.len() * cfg.k, n3), &dev).unwrap();
            let init = if warm { SampleInit::From(&pt) } else { SampleInit::Noise };
            let want: Vec<f32> = ddim_sample(&net, &sched, &ct, init, &cfg, &frames).unwrap().flatten_all().unwrap().to_vec1().unwrap();
            let got = ddim_sample_flat(&flat, &sched, &cond, warm.then_some(prev.as_slice()), &cfg, &frames, Kernel::BySize);
            let worst = got.iter().zip(&want).map(|(g, w)| (g - w).abs()).fold(0f32, f32::max);
            // f32 sums in another order, amplified by the steps' 1 / sqrt(alpha_bar)
            let scale = want.iter().map(|w| w.abs()).fold(1f32, f32::max);
            assert!(worst < 1e-5 * scale, "eta {eta} t_start {t_start}: worst {worst}, scale {scale}");
        }
    }
}
