//! DDIM over K candidates per frame, in continuous VP time, with candle (the reference the
//! WGSL sampler is checked against).
//!
//! Step t -> t' (ab = alpha_bar): x0 = (x - sqrt(1 - ab) eps) / sqrt(ab),
//! c1 = eta sqrt((1 - ab/ab') (1 - ab') / (1 - ab)), c2 = sqrt(1 - ab' - c1^2),
//! x' = sqrt(ab') x0 + c1 z + c2 eps. The last step lands on t' = 0, where x' = x0.

use super::{NoiseStream, VpSchedule};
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

/// Time grid t_start = t_0 > ... > t_steps = 0.
fn grid(cfg: &DdimConfig) -> Vec<f64> {
    (0..=cfg.steps).map(|i| cfg.t_start * (1.0 - i as f64 / cfg.steps as f64)).collect()
}

/// Stream of frame `frame`'s noise at sampler step `step` (step 0 = the start noise).
pub fn stream_id(frame: u64, step: usize) -> u64 {
    frame.wrapping_mul(1024).wrapping_add(step as u64)
}

/// Noise for all frames at one step: frame f's K x 3N block comes from its own stream, so
/// a frame's samples do not depend on which other frames share its batch.
fn noise(seed: u64, frames: &[u64], step: usize, per_frame: usize, dev: &Device) -> Result<Tensor> {
    let mut v = Vec::with_capacity(frames.len() * per_frame);
    for &fr in frames {
        v.extend(NoiseStream::new(seed, stream_id(fr, step)).fill(per_frame));
    }
    Tensor::from_vec(v, frames.len() * per_frame, dev)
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
    let ts = grid(cfg);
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
        let (ab, abn) = (sched.alpha_bar(t), sched.alpha_bar(tn));
        let tt = Tensor::full(t as f32, b, dev)?;
        let eps = net.forward_cached(&x, &tt, &cache, false)?;
        let x0 = ((&x - (&eps * (1.0 - ab).sqrt())?)? / ab.sqrt())?;
        let c1 = cfg.eta * ((1.0 - ab / abn) * (1.0 - abn) / (1.0 - ab)).max(0.0).sqrt();
        let c2 = (1.0 - abn - c1 * c1).max(0.0).sqrt();
        x = ((x0 * abn.sqrt())? + (eps * c2)?)?;
        if c1 > 0.0 {
            x = (x + (z(i + 1)? * c1)?)?;
        }
    }
    Ok(x)
}
