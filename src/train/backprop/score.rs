//! The score network's training pass, written out: forward and backward of
//! [`crate::nn::score::ScoreNet`] on flat buffers, with every matrix product one `gemm`
//! call and group norm, SiLU and dropout fused into one pass per sub-layer each way.
//! candle's autograd built the same gradient from about 200 tensor ops per step, each
//! allocating and sweeping memory; that, not the matrix products, was most of the step time
//! (`docs/training.md`). `ScoreNet` stays the reference: the tests check this pass's loss
//! and gradient against candle's autograd on the same weights.
//!
//! The time and condition projections of all sub-layers are stored side by side, so each
//! is one product for the whole network: `lin_t` of the S sub-layers is one (S H, E)
//! matrix, `lin_c` one (S H, H).

use crate::infer::matmul::{matmul, Mat};
use crate::nn::score::ScoreNetConfig;
use crate::train::flat::ParamLayout;
use rand::Rng;
use rayon::prelude::*;
use std::ops::Range;

/// GroupNorm's epsilon (as [`crate::nn::layers::GroupNorm1d`]).
pub(crate) const GN_EPS: f32 = 1e-5;

/// Where one sub-layer's own parameters lie.
#[derive(Debug, Clone)]
pub(crate) struct SubParams {
    pub(crate) lin_h_w: Range<usize>,
    pub(crate) lin_h_b: Range<usize>,
    pub(crate) norm_w: Range<usize>,
    pub(crate) norm_b: Range<usize>,
    /// Width of its input (3N for the input layer, H after).
    in_dim: usize,
}

/// One training batch, row-major: B rows of the noisy points x_t, their times, their
/// conditions and the noise to predict.
pub struct ScoreBatch<'a> {
    /// (B, 3N)
    pub x: &'a [f32],
    /// (B)
    pub t: &'a [f32],
    /// (B, 3N)
    pub cond: &'a [f32],
    /// (B, 3N)
    pub target: &'a [f32],
    /// (B) or empty: each sample's weight in the loss (empty: all 1).
    pub weight: &'a [f32],
}

/// Activations kept from the forward pass for the backward one; sized for one batch size
/// and reused while it stays the same.
#[derive(Default)]
struct Workspace {
    b: usize,
    /// (B, E) sinusoid, pre-activation and SiLU of the time embedding
    sinus: Vec<f32>,
    tpre: Vec<f32>,
    temb: Vec<f32>,
    /// (B, H) pre-activation and SiLU of the condition embedding
    cpre: Vec<f32>,
    cemb: Vec<f32>,
    /// (B, S H) every sub-layer's time + condition projection; reused as dY in backward
    tc: Vec<f32>,
    /// per sub-layer: (B, H) normalised pre-activation, (B, G) 1 / std, (B, H) output
    normed: Vec<Vec<f32>>,
    rstd: Vec<Vec<f32>>,
    out: Vec<Vec<f32>>,
    /// per sub-layer (B, H): dropout's keep mask times 1 / (1 - p); empty without dropout
    keep: Vec<Vec<f32>>,
    /// per sub-layer (B, H): d output / d (affine-normalised) input, keep x silu'(a),
    /// kept so the backward pass computes no exponentials
    dact: Vec<Vec<f32>>,
    /// per block: (B, H) its input h_b; then the last block's output
    h: Vec<Vec<f32>>,
    /// (B, 3N)
    eps: Vec<f32>,
    /// backward scratch: (B, H) twice, (B, E), (B, H) of d(cemb)
    dh: Vec<f32>,
    dmid: Vec<f32>,
    dtemb: Vec<f32>,
    dcemb: Vec<f32>,
}

/// The network's parameter layout and its training pass.
pub struct ScoreBackprop {
    pub cfg: ScoreNetConfig,
    pub layout: ParamLayout,
    pub(crate) time_w: Range<usize>,
    pub(crate) time_b: Range<usize>,
    pub(crate) cond_w: Range<usize>,
    pub(crate) cond_b: Range<usize>,
    /// (S H, E) and (S H, H): all sub-layers' lin_t and lin_c weights
    pub(crate) lin_t: Range<usize>,
    pub(crate) lin_c: Range<usize>,
    pub(crate) subs: Vec<SubParams>,
    pub(crate) out_w: Range<usize>,
    pub(crate) out_b: Range<usize>,
    pub(crate) freqs: Vec<f32>,
    ws: Workspace,
}

/// The sub-layers' weight-name prefixes, in the order `ScoreNet` runs them.
fn sub_names(blocks: usize) -> Vec<String> {
    let mut v = vec!["input".to_string()];
    for b in 0..blocks {
        for s in 0..2 {
            v.push(format!("block{b}.sub{s}"));
        }
    }
    v
}

pub(crate) fn sigmoid(a: f32) -> f32 {
    1.0 / (1.0 + (-a).exp())
}

/// The time embedding's sinusoid of label 999 t into `row` (E wide): [sin, cos] of the
/// label times each of the E / 2 `freqs`, as `layers::time_embedding`.
pub(crate) fn sinusoid(freqs: &[f32], t: f32, row: &mut [f32]) {
    let label = t * 999.0;
    let half = freqs.len();
    for (k, f) in freqs.iter().enumerate() {
        let a = label * f;
        row[k] = a.sin();
        row[half + k] = a.cos();
    }
}

/// d silu(a) / da.
fn silu_grad(a: f32) -> f32 {
    let s = sigmoid(a);
    s * (1.0 + a * (1.0 - s))
}

/// out[r, :] += bias for every row.
fn add_bias(out: &mut [f32], bias: &[f32]) {
    out.par_chunks_mut(bias.len()).for_each(|row| row.iter_mut().zip(bias).for_each(|(o, b)| *o += b));
}

/// grad[c] += sum over rows of d[r, c] (row width grad.len(), row stride ld, from column 0
/// of each row).
fn col_sum(grad: &mut [f32], d: &[f32], ld: usize, rows: usize) {
    let n = grad.len();
    // per-thread partial sums over row blocks, then added up
    let parts: Vec<Vec<f32>> = (0..rows)
        .collect::<Vec<_>>()
        .par_chunks(rows.div_ceil(crate::cpu::threads()).max(1))
        .map(|rs| {
            let mut acc = vec![0f32; n];
            for &r in rs {
                acc.iter_mut().zip(&d[r * ld..r * ld + n]).for_each(|(a, v)| *a += v);
            }
            acc
        })
        .collect();
    for p in parts {
        grad.iter_mut().zip(p).for_each(|(g, v)| *g += v);
    }
}

impl ScoreBackprop {
    pub fn new(cfg: &ScoreNetConfig) -> Self {
        let (n3, h, e) = (3 * cfg.points, cfg.hidden, cfg.time_dim);
        let names = sub_names(cfg.blocks);
        let mut l = ParamLayout::default();
        let time_w = l.push("time.weight", &[e, e]);
        let time_b = l.push("time.bias", &[e]);
        let cond_w = l.push("cond.weight", &[h, crate::nn::cond::COND_PER_POINT * cfg.points]);
        let cond_b = l.push("cond.bias", &[h]);
        let lin_t_start = l.len();
        for n in &names {
            l.push(&format!("{n}.lin_t.weight"), &[h, e]);
        }
        let lin_t = lin_t_start..l.len();
        let lin_c_start = l.len();
        for n in &names {
            l.push(&format!("{n}.lin_c.weight"), &[h, h]);
        }
        let lin_c = lin_c_start..l.len();
        let subs = names
            .iter()
            .enumerate()
            .map(|(i, n)| {
                let in_dim = if i == 0 { n3 } else { h };
                SubParams {
                    lin_h_w: l.push(&format!("{n}.lin_h.weight"), &[h, in_dim]),
                    lin_h_b: l.push(&format!("{n}.lin_h.bias"), &[h]),
                    norm_w: l.push(&format!("{n}.norm.weight"), &[h]),
                    norm_b: l.push(&format!("{n}.norm.bias"), &[h]),
                    in_dim,
                }
            })
            .collect();
        let out_w = l.push("out.weight", &[n3, h]);
        let out_b = l.push("out.bias", &[n3]);
        // as layers::time_embedding computes them
        let half = e / 2;
        let denom = (half.max(2) - 1) as f64;
        let freqs = (0..half).map(|k| (-(k as f64) * 10000f64.ln() / denom).exp() as f32).collect();
        ScoreBackprop { cfg: cfg.clone(), layout: l, time_w, time_b, cond_w, cond_b, lin_t, lin_c, subs, out_w, out_b, freqs, ws: Workspace::default() }
    }

    /// Multiply-adds of one forward + backward pass over a batch of `b` (2 per FLOP).
    pub fn flops_per_step(&self, b: usize) -> f64 {
        // backward has two products per forward one, less the input layer's d(x)
        6.0 * self.cfg.macs() as f64 * b as f64
    }

    fn resize(&mut self, b: usize) {
        if self.ws.b == b {
            return;
        }
        let (n3, h, e, s) = (3 * self.cfg.points, self.cfg.hidden, self.cfg.time_dim, self.subs.len());
        let g = self.cfg.groups;
        let z = |n: usize| vec![0f32; n];
        self.ws = Workspace {
            b,
            sinus: z(b * e),
            tpre: z(b * e),
            temb: z(b * e),
            cpre: z(b * h),
            cemb: z(b * h),
            tc: z(b * s * h),
            normed: (0..s).map(|_| z(b * h)).collect(),
            rstd: (0..s).map(|_| z(b * g)).collect(),
            out: (0..s).map(|_| z(b * h)).collect(),
            keep: vec![Vec::new(); s],
            dact: (0..s).map(|_| z(b * h)).collect(),
            h: (0..=self.cfg.blocks).map(|_| z(b * h)).collect(),
            eps: z(b * n3),
            dh: z(b * h),
            dmid: z(b * h),
            dtemb: z(b * e),
            dcemb: z(b * h),
        };
    }

    /// Predicted epsilon (B, 3N) for x (B, 3N) at times t given conditions (B, 3N), without
    /// dropout: what `ScoreNet::forward(.., train = false)` computes.
    pub fn forward(&mut self, p: &[f32], x: &[f32], t: &[f32], cond: &[f32]) -> Vec<f32> {
        self.forward_pass(p, x, t, cond, None::<(f32, &mut rand::rngs::StdRng)>);
        self.ws.eps.clone()
    }

    /// The loss mean(w (eps(x, t, cond) - target)^2) of one batch (w: each row's
    /// `weight`, or 1); its gradient with respect
    /// to the parameters `p` is written into `grad` (same layout, overwritten). With
    /// `dropout` = (p, rng), each sub-layer's output is dropped as in training.
    pub fn loss_and_grad<R: Rng>(&mut self, p: &[f32], batch: &ScoreBatch, dropout: Option<(f32, &mut R)>, grad: &mut [f32]) -> f64 {
        self.forward_pass(p, batch.x, batch.t, batch.cond, dropout);
        let b = batch.t.len();
        let n3 = 3 * self.cfg.points;
        // d loss / d eps = 2 (eps - target) / (B 3N); reuse eps for it
        let scale = 2.0 / (b * n3) as f32;
        let mut loss = 0f64;
        for (j, (e, z)) in self.ws.eps.iter_mut().zip(batch.target).enumerate() {
            let w = batch.weight.get(j / n3).copied().unwrap_or(1.0);
            let d = *e - z;
            loss += (w as f64) * (d as f64) * (d as f64);
            *e = w * d * scale;
        }
        self.backward_pass(p, batch.x, batch.cond, grad);
        loss / (b * n3) as f64
    }

    fn forward_pass<R: Rng>(&mut self, p: &[f32], x: &[f32], t: &[f32], cond: &[f32], mut dropout: Option<(f32, &mut R)>) {
        let b = t.len();
        self.resize(b);
        let (n3, h, e, s) = (3 * self.cfg.points, self.cfg.hidden, self.cfg.time_dim, self.subs.len());
        let groups = self.cfg.groups;
        let cdim = crate::nn::cond::COND_PER_POINT * self.cfg.points;
        let ws = &mut self.ws;
        // time: sinusoid(999 t) -> Linear -> SiLU
        for (row, &tv) in ws.sinus.chunks_mut(e).zip(t) {
            sinusoid(&self.freqs, tv, row);
        }
        matmul(&mut ws.tpre, e, b, e, e, Mat::n(&ws.sinus, e), Mat::t(&p[self.time_w.clone()], e), false);
        add_bias(&mut ws.tpre, &p[self.time_b.clone()]);
        ws.temb.par_iter_mut().zip(&ws.tpre).for_each(|(o, &a)| *o = a * sigmoid(a));
        // condition: Linear -> SiLU
        matmul(&mut ws.cpre, h, b, h, cdim, Mat::n(cond, cdim), Mat::t(&p[self.cond_w.clone()], cdim), false);
        add_bias(&mut ws.cpre, &p[self.cond_b.clone()]);
        ws.cemb.par_iter_mut().zip(&ws.cpre).for_each(|(o, &a)| *o = a * sigmoid(a));
        // every sub-layer's lin_t(temb) + lin_c(cemb) at once: (B, S H)
        matmul(&mut ws.tc, s * h, b, s * h, e, Mat::n(&ws.temb, e), Mat::t(&p[self.lin_t.clone()], e), false);
        matmul(&mut ws.tc, s * h, b, s * h, h, Mat::n(&ws.cemb, h), Mat::t(&p[self.lin_c.clone()], h), true);
        // the sub-layers; block b: h_{b+1} = h_b + sub1(sub0(h_b))
        for j in 0..s {
            let sp = &self.subs[j];
            let (input, in_dim): (&[f32], usize) = match j {
                0 => (x, n3),
                j if j % 2 == 1 => (&ws.h[j / 2], h),
                j => (&ws.out[j - 1], h),
            };
            let y = &mut ws.normed[j];
            matmul(y, h, b, h, in_dim, Mat::n(input, in_dim), Mat::t(&p[sp.lin_h_w.clone()], in_dim), false);
            let keep = &mut ws.keep[j];
            match dropout.as_mut() {
                Some((pd, rng)) if *pd > 0.0 => {
                    let s = 1.0 / (1.0 - *pd);
                    keep.clear();
                    keep.extend((0..b * h).map(|_| if rng.random::<f32>() >= *pd { s } else { 0.0 }));
                }
                _ => keep.clear(),
            }
            let (bias, gamma, beta) = (&p[sp.lin_h_b.clone()], &p[sp.norm_w.clone()], &p[sp.norm_b.clone()]);
            let tc = &ws.tc;
            let keep: &[f32] = keep;
            let cg = h / groups;
            y.par_chunks_mut(h)
                .zip(ws.rstd[j].par_chunks_mut(groups))
                .zip(ws.out[j].par_chunks_mut(h).zip(ws.dact[j].par_chunks_mut(h)))
                .enumerate()
                .for_each(|(r, ((yr, rr), (or, dr)))| {
                    let tcr = &tc[r * s * h + j * h..r * s * h + (j + 1) * h];
                    for c in 0..h {
                        yr[c] += bias[c] + tcr[c];
                    }
                    for g in 0..groups {
                        let seg = &mut yr[g * cg..(g + 1) * cg];
                        let mean = seg.iter().sum::<f32>() / cg as f32;
                        let var = seg.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / cg as f32;
                        let rs = 1.0 / (var + GN_EPS).sqrt();
                        rr[g] = rs;
                        seg.iter_mut().for_each(|v| *v = (*v - mean) * rs);
                    }
                    for c in 0..h {
                        let a = yr[c] * gamma[c] + beta[c];
                        let sg = sigmoid(a);
                        let k = if keep.is_empty() { 1.0 } else { keep[r * h + c] };
                        or[c] = a * sg * k;
                        dr[c] = k * sg * (1.0 + a * (1.0 - sg));
                    }
                });
            if j == 0 {
                ws.h[0].copy_from_slice(&ws.out[0]);
            } else if j % 2 == 0 {
                let blk = j / 2;
                let (prev, next) = ws.h.split_at_mut(blk);
                next[0].par_iter_mut().zip(&prev[blk - 1]).zip(&ws.out[j]).for_each(|((o, a), y)| *o = a + y);
            }
        }
        // out: Linear
        let last = &ws.h[self.cfg.blocks];
        matmul(&mut ws.eps, n3, b, n3, h, Mat::n(last, h), Mat::t(&p[self.out_w.clone()], h), false);
        add_bias(&mut ws.eps, &p[self.out_b.clone()]);
    }

    /// Backward from d loss / d eps (in `ws.eps`) to `grad`.
    fn backward_pass(&mut self, p: &[f32], x: &[f32], cond: &[f32], grad: &mut [f32]) {
        let b = self.ws.b;
        let (n3, h, e, s) = (3 * self.cfg.points, self.cfg.hidden, self.cfg.time_dim, self.subs.len());
        let groups = self.cfg.groups;
        let cdim = crate::nn::cond::COND_PER_POINT * self.cfg.points;
        grad.fill(0.0);
        let ws = &mut self.ws;
        // out
        let last = &ws.h[self.cfg.blocks];
        matmul(&mut grad[self.out_w.clone()], h, n3, h, b, Mat::t(&ws.eps, n3), Mat::n(last, h), false);
        col_sum(&mut grad[self.out_b.clone()], &ws.eps, n3, b);
        matmul(&mut ws.dh, h, b, h, n3, Mat::n(&ws.eps, n3), Mat::n(&p[self.out_w.clone()], h), false);
        // dY of every sub-layer goes into tc (B, S H): it is also d(lin_t + lin_c)
        let dy_all = &mut ws.tc;
        // sub-layers in reverse: sub j's output gradient is dh for the block's last
        // sub-layer and the first layer, dmid for a block's first sub-layer
        for j in (0..s).rev() {
            let sp = &self.subs[j];
            let dout: &[f32] = if j == 0 || j % 2 == 0 { &ws.dh } else { &ws.dmid };
            let gamma = &p[sp.norm_w.clone()];
            let (normed, rstd, dact) = (&ws.normed[j], &ws.rstd[j], &ws.dact[j]);
            let cg = h / groups;
            // per row: da = dout keep silu'(a) (= dout dact); dn = da gamma;
            // dy = rstd (dn - mean dn - n mean(dn n))
            // dgamma and dbeta (da n and da summed over rows) are summed per row block as
            // the rows go, then added up
            let parts: Vec<(Vec<f32>, Vec<f32>)> = dy_all
                .par_chunks_mut(s * h)
                .enumerate()
                .fold(
                    || (vec![0f32; h], vec![0f32; h]),
                    |(mut dg, mut dbt), (r, row)| {
                        let dyr = &mut row[j * h..(j + 1) * h];
                        let nr = &normed[r * h..(r + 1) * h];
                        let dr = &dout[r * h..(r + 1) * h];
                        let ar = &dact[r * h..(r + 1) * h];
                        for c in 0..h {
                            let da = dr[c] * ar[c];
                            dg[c] += da * nr[c];
                            dbt[c] += da;
                            dyr[c] = da * gamma[c];
                        }
                        for g in 0..groups {
                            let (seg, ns) = (&mut dyr[g * cg..(g + 1) * cg], &nr[g * cg..(g + 1) * cg]);
                            let m1 = seg.iter().sum::<f32>() / cg as f32;
                            let m2 = seg.iter().zip(ns).map(|(d, n)| d * n).sum::<f32>() / cg as f32;
                            let rs = rstd[r * groups + g];
                            seg.iter_mut().zip(ns).for_each(|(d, n)| *d = rs * (*d - m1 - n * m2));
                        }
                        (dg, dbt)
                    },
                )
                .collect();
            for (dg, dbt) in parts {
                grad[sp.norm_w.clone()].iter_mut().zip(dg).for_each(|(g, v)| *g += v);
                grad[sp.norm_b.clone()].iter_mut().zip(dbt).for_each(|(g, v)| *g += v);
            }
            let dy = &dy_all[j * h..];
            let in_dim = sp.in_dim;
            let input: &[f32] = match j {
                0 => x,
                j if j % 2 == 1 => &ws.h[j / 2],
                j => &ws.out[j - 1],
            };
            matmul(&mut grad[sp.lin_h_w.clone()], in_dim, h, in_dim, b, Mat::t(dy, s * h), Mat::n(input, in_dim), false);
            col_sum(&mut grad[sp.lin_h_b.clone()], dy, s * h, b);
            if j == 0 {
                continue;
            }
            // d(input): a block's first sub-layer adds into dh (the residual path already
            // holds d h_{b+1}); its second writes dmid
            if j % 2 == 1 {
                matmul(&mut ws.dh, h, b, h, h, Mat::n(dy, s * h), Mat::n(&p[sp.lin_h_w.clone()], h), true);
            } else {
                matmul(&mut ws.dmid, h, b, h, h, Mat::n(dy, s * h), Mat::n(&p[sp.lin_h_w.clone()], h), false);
            }
        }
        let dy_all = &ws.tc;
        // lin_t and lin_c of all sub-layers, then the embeddings
        matmul(&mut grad[self.lin_t.clone()], e, s * h, e, b, Mat::t(dy_all, s * h), Mat::n(&ws.temb, e), false);
        matmul(&mut grad[self.lin_c.clone()], h, s * h, h, b, Mat::t(dy_all, s * h), Mat::n(&ws.cemb, h), false);
        matmul(&mut ws.dtemb, e, b, e, s * h, Mat::n(dy_all, s * h), Mat::n(&p[self.lin_t.clone()], e), false);
        matmul(&mut ws.dcemb, h, b, h, s * h, Mat::n(dy_all, s * h), Mat::n(&p[self.lin_c.clone()], h), false);
        ws.dtemb.par_iter_mut().zip(&ws.tpre).for_each(|(d, &a)| *d *= silu_grad(a));
        ws.dcemb.par_iter_mut().zip(&ws.cpre).for_each(|(d, &a)| *d *= silu_grad(a));
        matmul(&mut grad[self.time_w.clone()], e, e, e, b, Mat::t(&ws.dtemb, e), Mat::n(&ws.sinus, e), false);
        col_sum(&mut grad[self.time_b.clone()], &ws.dtemb, e, b);
        matmul(&mut grad[self.cond_w.clone()], cdim, h, cdim, b, Mat::t(&ws.dcemb, h), Mat::n(cond, cdim), false);
        col_sum(&mut grad[self.cond_b.clone()], &ws.dcemb, h, b);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::score::ScoreNet;
    use candle_core::{Device, Tensor};
    use candle_nn::VarMap;
    use rand::SeedableRng;

    fn tiny() -> ScoreNetConfig {
        ScoreNetConfig { points: 4, hidden: 32, time_dim: 16, blocks: 2, groups: 8, dropout: 0.0 }
    }

    /// A reference network from a seeded start (candle's init hints, `train::init::seeded`),
    /// and the same weights flat. Seeded, so that every run checks the same network: a
    /// random start made the finite-difference check fail on some draws.
    fn nets(cfg: &ScoreNetConfig) -> (ScoreNet, VarMap, ScoreBackprop, Vec<f32>) {
        let varmap = VarMap::new();
        let net = ScoreNet::new(cfg, crate::train::init::seeded(&varmap, 1, &Device::Cpu)).unwrap();
        // nudge the norms off their (1, 0) init so their gradients are exercised, in name
        // order from one seeded generator
        let vars = varmap.data().lock().unwrap();
        let mut norms: Vec<_> = vars.iter().filter(|(k, _)| k.contains("norm")).collect();
        norms.sort_by(|a, b| a.0.cmp(b.0));
        let mut rng = rand::rngs::StdRng::seed_from_u64(2);
        for (_, v) in norms {
            let t = v.as_tensor();
            let noise: Vec<f32> = (0..t.elem_count()).map(|_| 0.3 * rng.sample::<f32, _>(rand_distr::StandardNormal)).collect();
            v.set(&(t + Tensor::from_vec(noise, t.dims(), &Device::Cpu).unwrap()).unwrap()).unwrap();
        }
        drop(vars);
        let pass = ScoreBackprop::new(cfg);
        let p = pass.layout.buffer_from(&crate::weights::varmap_tensors(&varmap), std::path::Path::new("test")).unwrap();
        (net, varmap, pass, p)
    }

    fn batch(cfg: &ScoreNetConfig, b: usize, seed: u64) -> (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>) {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let n3 = 3 * cfg.points;
        let mut v = |n: usize| (0..n).map(|_| rng.random_range(-1.5f32..1.5)).collect::<Vec<f32>>();
        let (x, cond, target) = (v(b * n3), v(b * n3), v(b * n3));
        let t = (0..b).map(|i| 0.05 + 0.9 * i as f32 / b as f32).collect();
        (x, t, cond, target)
    }

    #[test]
    fn loss_and_gradient_match_candles_autograd() {
        let cfg = tiny();
        let (net, varmap, mut pass, p) = nets(&cfg);
        let b = 6;
        let (x, t, cond, target) = batch(&cfg, b, 1);
        let dev = Device::Cpu;
        let n3 = 3 * cfg.points;
        let eps = net.forward(&Tensor::from_slice(&x, (b, n3), &dev).unwrap(), &Tensor::from_slice(&t, b, &dev).unwrap(), &Tensor::from_slice(&cond, (b, n3), &dev).unwrap(), false).unwrap();
        // per-row weights, as the paper's lambda(t) gives
        let weight: Vec<f32> = (0..b).map(|i| 0.5 + i as f32 / b as f32).collect();
        let w = Tensor::from_slice(&weight, (b, 1), &dev).unwrap();
        let loss = (eps.clone() - Tensor::from_slice(&target, (b, n3), &dev).unwrap()).unwrap().sqr().unwrap().broadcast_mul(&w).unwrap().mean_all().unwrap();
        let grads = loss.backward().unwrap();
        // the forward alone
        let ours = pass.forward(&p, &x, &t, &cond);
        let want = eps.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let fwd_err = ours.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
        assert!(fwd_err < 1e-4, "forward differs by {fwd_err}");
        let mut g = vec![0f32; p.len()];
        let l = pass.loss_and_grad(&p, &ScoreBatch { x: &x, t: &t, cond: &cond, target: &target, weight: &weight }, None::<(f32, &mut rand::rngs::StdRng)>, &mut g);
        let lc = loss.to_scalar::<f32>().unwrap() as f64;
        assert!((l - lc).abs() < 1e-5 * lc.max(1.0), "loss {l} against candle's {lc}");
        let ours = pass.layout.tensors(&g).unwrap();
        for (name, var) in varmap.data().lock().unwrap().iter() {
            let want = grads.get(var.as_tensor()).unwrap_or_else(|| panic!("no candle gradient for {name}"));
            let got = &ours[name];
            let scale = want.abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap().max(1e-3);
            let err = (got - want).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
            assert!(err / scale < 1e-3, "{name}: gradient differs by {err} (largest {scale})");
        }
    }

    #[test]
    fn dropout_gradient_matches_finite_differences() {
        let cfg = ScoreNetConfig { dropout: 0.3, ..tiny() };
        let (_, _, mut pass, p) = nets(&cfg);
        let (x, t, cond, target) = batch(&cfg, 4, 2);
        let bt = ScoreBatch { x: &x, t: &t, cond: &cond, target: &target, weight: &[] };
        // the same dropout masks at every evaluation: the RNG restarts from one seed
        let mut eval = |p: &[f32], g: &mut [f32]| pass.loss_and_grad(p, &bt, Some((0.3, &mut rand::rngs::StdRng::seed_from_u64(9))), g);
        let mut g = vec![0f32; p.len()];
        eval(&p, &mut g);
        let mut scratch = vec![0f32; p.len()];
        // a spread of parameters across the layout, each checked by central differences
        let h = 1e-2f32;
        let mut checked = 0;
        for i in (0..p.len()).step_by(p.len() / 97) {
            let (mut plus, mut minus) = (p.clone(), p.clone());
            plus[i] += h;
            minus[i] -= h;
            let num = (eval(&plus, &mut scratch) - eval(&minus, &mut scratch)) / (2.0 * h as f64);
            let err = (num - g[i] as f64).abs();
            assert!(err < 2e-3 + 2e-2 * num.abs(), "parameter {i}: analytic {} numeric {num}", g[i]);
            checked += 1;
        }
        assert!(checked > 90);
    }
}
