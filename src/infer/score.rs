//! The score network's inference pass on flat buffers: what
//! [`crate::nn::score::ScoreNet::forward_cached`] computes, for the CPU sampler. candle
//! runs a step at the few rows of online lifting (K = 3 candidates of one frame) as about
//! 40 tensor ops, each allocating, plus packed matrix products; that, not arithmetic, was
//! the sampler's time (12.7 ms of a noisy first frame at 10 steps). Here a step is one
//! small product per layer ([`super::matmul::linear_rows`]) and one fused pass of bias,
//! group norm and SiLU per row. Two things are computed once instead of per row and step:
//! - the condition's projection into every sub-layer, once per frame for all steps (as
//!   `ScoreNet::cond_cache`);
//! - the time's projection into every sub-layer, once per time for all rows and frames:
//!   every row of a DDIM step shares its time t, and a sampler's grid of times is the same
//!   for every frame, so each projection is kept ([`ScoreInfer::time_proj`]).
//!
//! `ScoreNet` stays the reference: the tests check this pass against it.

use super::matmul::{linear_rows, linear_rows_with, Kernel};
use crate::nn::score::ScoreNetConfig;
use crate::train::backprop::score::{sigmoid, sinusoid, ScoreBackprop, GN_EPS};
use anyhow::Result;
use candle_core::Tensor;
use std::collections::HashMap;
use std::path::Path;
use std::sync::{Arc, Mutex};

/// Time projections kept, at most (a DDIM grid has `steps` times; single-frame and online
/// grids together a few tens).
const TIME_CACHE: usize = 256;

/// The score network's weights as one flat buffer (the training pass's layout) and its
/// inference pass.
pub struct ScoreInfer {
    /// Only for its parameter ranges and frequencies.
    layout: ScoreBackprop,
    p: Vec<f32>,
    /// Time projections by the bits of t.
    times: Mutex<HashMap<u32, Arc<Vec<f32>>>>,
}

impl ScoreInfer {
    /// From named tensors (a weights file's, or a VarMap's); `what` names their source in
    /// errors.
    pub fn from_tensors(cfg: &ScoreNetConfig, tensors: &HashMap<String, Tensor>, what: &Path) -> Result<ScoreInfer> {
        let layout = ScoreBackprop::new(cfg);
        let p = layout.layout.buffer_from(tensors, what)?;
        Ok(ScoreInfer { layout, p, times: Mutex::new(HashMap::new()) })
    }

    pub fn cfg(&self) -> &ScoreNetConfig {
        &self.layout.cfg
    }

    /// Sub-layers S; the projections below are S H wide.
    fn subs(&self) -> usize {
        self.layout.subs.len()
    }

    /// Every sub-layer's projection of the condition: (F, S H) from conditions (F, 3N),
    /// lin_c(SiLU(Linear(cond))), with the products on `kernel`.
    pub fn cond_proj(&self, cond: &[f32], frames: usize, kernel: Kernel) -> Vec<f32> {
        let l = &self.layout;
        let (h, s) = (l.cfg.hidden, self.subs());
        let cdim = crate::nn::cond::COND_PER_POINT * l.cfg.points;
        let mut cemb = vec![0f32; frames * h];
        linear_rows_with(&mut cemb, cond, frames, &self.p[l.cond_w.clone()], h, cdim, kernel);
        bias_silu(&mut cemb, &self.p[l.cond_b.clone()]);
        let mut out = vec![0f32; frames * s * h];
        linear_rows_with(&mut out, &cemb, frames, &self.p[l.lin_c.clone()], s * h, h, kernel);
        out
    }

    /// Every sub-layer's projection of time t: (S H), lin_t(SiLU(Linear(sinusoid(999 t)))),
    /// computed once per t.
    pub fn time_proj(&self, t: f32) -> Arc<Vec<f32>> {
        let lock = || self.times.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(v) = lock().get(&t.to_bits()) {
            return v.clone();
        }
        let v = Arc::new(self.time_proj_uncached(t));
        let mut m = lock();
        if m.len() >= TIME_CACHE {
            m.clear();
        }
        m.insert(t.to_bits(), v.clone());
        v
    }

    fn time_proj_uncached(&self, t: f32) -> Vec<f32> {
        let l = &self.layout;
        let (h, e, s) = (l.cfg.hidden, l.cfg.time_dim, self.subs());
        let mut sinus = vec![0f32; e];
        sinusoid(&l.freqs, t, &mut sinus);
        let mut temb = vec![0f32; e];
        linear_rows(&mut temb, &sinus, 1, &self.p[l.time_w.clone()], e, e);
        bias_silu(&mut temb, &self.p[l.time_b.clone()]);
        let mut out = vec![0f32; s * h];
        linear_rows(&mut out, &temb, 1, &self.p[l.lin_t.clone()], s * h, e);
        out
    }

    /// Predicted epsilon (B, 3N) for x (B, 3N): row r is frame r / k's, at the time whose
    /// projection is `tproj` (S H), with the frames' condition projections `cproj`
    /// (F, S H); the products on `kernel`.
    pub fn eps(&self, x: &[f32], k: usize, tproj: &[f32], cproj: &[f32], kernel: Kernel) -> Vec<f32> {
        let l = &self.layout;
        let (n3, h, s) = (3 * l.cfg.points, l.cfg.hidden, self.subs());
        let b = x.len() / n3;
        let run = |input: &[f32], j: usize, in_dim: usize| -> Vec<f32> {
            let sp = &l.subs[j];
            let mut y = vec![0f32; b * h];
            linear_rows_with(&mut y, input, b, &self.p[sp.lin_h_w.clone()], h, in_dim, kernel);
            let (bias, gamma, beta) = (&self.p[sp.lin_h_b.clone()], &self.p[sp.norm_w.clone()], &self.p[sp.norm_b.clone()]);
            for (r, yr) in y.chunks_mut(h).enumerate() {
                let f = r / k;
                let (tp, cp) = (&tproj[j * h..(j + 1) * h], &cproj[f * s * h + j * h..f * s * h + (j + 1) * h]);
                for c in 0..h {
                    yr[c] += bias[c] + tp[c] + cp[c];
                }
                norm_silu(yr, l.cfg.groups, gamma, beta);
            }
            y
        };
        // block b: h_{b+1} = h_b + sub1(sub0(h_b))
        let mut hb = run(x, 0, n3);
        for blk in 0..l.cfg.blocks {
            let mid = run(&hb, 1 + 2 * blk, h);
            let y = run(&mid, 2 + 2 * blk, h);
            hb.iter_mut().zip(&y).for_each(|(a, v)| *a += v);
        }
        let mut eps = vec![0f32; b * n3];
        linear_rows_with(&mut eps, &hb, b, &self.p[l.out_w.clone()], n3, h, kernel);
        let ob = &self.p[l.out_b.clone()];
        for row in eps.chunks_mut(n3) {
            row.iter_mut().zip(ob).for_each(|(v, b)| *v += b);
        }
        eps
    }
}

/// Each row of `v` plus `bias`, through SiLU.
fn bias_silu(v: &mut [f32], bias: &[f32]) {
    for row in v.chunks_mut(bias.len()) {
        for (o, b) in row.iter_mut().zip(bias) {
            let a = *o + b;
            *o = a * sigmoid(a);
        }
    }
}

/// One row through group norm (its channels split into `groups`), the per-channel affine
/// and SiLU, in place.
fn norm_silu(row: &mut [f32], groups: usize, gamma: &[f32], beta: &[f32]) {
    let cg = row.len() / groups;
    for seg in row.chunks_mut(cg) {
        let mean = seg.iter().sum::<f32>() / cg as f32;
        let var = seg.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / cg as f32;
        let rs = 1.0 / (var + GN_EPS).sqrt();
        seg.iter_mut().for_each(|v| *v = (*v - mean) * rs);
    }
    for ((v, g), b) in row.iter_mut().zip(gamma).zip(beta) {
        let a = *v * g + b;
        *v = a * sigmoid(a);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::score::ScoreNet;
    use candle_core::Device;
    use candle_nn::VarMap;
    use rand::{Rng, SeedableRng};

    /// The flat pass equals candle's `forward_cached` on the same seeded weights, at row
    /// counts on both sides of `linear_rows`' switch to gemm and K = 1 and 3, on both
    /// kernels.
    #[test]
    fn equals_the_candle_reference() {
        let cfg = ScoreNetConfig { points: 5, hidden: 64, time_dim: 32, blocks: 2, groups: 8, dropout: 0.0 };
        let varmap = VarMap::new();
        let net = ScoreNet::new(&cfg, crate::train::init::seeded(&varmap, 3, &Device::Cpu)).unwrap();
        let flat = ScoreInfer::from_tensors(&cfg, &crate::weights::varmap_tensors(&varmap), Path::new("test")).unwrap();
        let n3 = 3 * cfg.points;
        let mut rng = rand::rngs::StdRng::seed_from_u64(4);
        for (frames, k) in [(1, 3), (2, 1), (7, 3)] {
            let b = frames * k;
            let x: Vec<f32> = (0..b * n3).map(|_| rng.random_range(-1.5f32..1.5)).collect();
            let cond: Vec<f32> = (0..frames * n3).map(|_| rng.random_range(-1.0f32..1.0)).collect();
            let t = 0.37f32;
            let dev = Device::Cpu;
            let cache = net.cond_cache(&Tensor::from_vec(cond.clone(), (frames, n3), &dev).unwrap()).unwrap().repeat_rows(k).unwrap();
            let want: Vec<f32> = net
                .forward_cached(&Tensor::from_vec(x.clone(), (b, n3), &dev).unwrap(), &Tensor::full(t, b, &dev).unwrap(), &cache, false)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap();
            for kernel in [Kernel::BySize, Kernel::Rows] {
                let got = flat.eps(&x, k, &flat.time_proj(t), &flat.cond_proj(&cond, frames, kernel), kernel);
                let worst = got.iter().zip(&want).map(|(g, w)| (g - w).abs()).fold(0f32, f32::max);
                let scale = want.iter().map(|w| w.abs()).fold(0f32, f32::max);
                assert!(worst <= 1e-5 * scale.max(1.0), "frames {frames} k {k} {kernel:?}: worst {worst}, scale {scale}");
            }
        }
    }
}
