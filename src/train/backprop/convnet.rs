//! Training passes of a [`ConvNet`]: the forward of `nn/convnet.rs` over a flat parameter
//! buffer (so [`crate::train::train_flat`]'s fused AdamW and EMA can step it), and the
//! hand-written backward: convolutions by im2col / col2im around gemm, depthwise
//! convolutions and 2x bilinear up-sampling by direct loops, activations from their
//! outputs. Checked against central differences in the tests.

use crate::infer::matmul::{matmul_long_inner, matmul_tall, Mat};
use crate::nn::convnet::{add_assign, conv, depthwise, for_each_tap_of_image, im2col, out_pixels, upsample2, upsample_taps, Act, ConvNetConfig, Layer, Nhwc, CHUNK};
use crate::train::flat::ParamLayout;
use rayon::prelude::*;
use anyhow::{Context, Result};
use std::collections::{BTreeMap, HashMap};
use std::ops::Range;
use std::time::{Duration, Instant};

/// Time per layer kind and direction (`forward conv 3x3/2`, `backward depthwise 3x3/1`,
/// ...), summed over the calls that were given it: where a step of this network goes.
pub type LayerTimes = BTreeMap<String, Duration>;

/// The kind a layer's time is booked under.
fn kind(l: &Layer) -> String {
    match l {
        Layer::Conv { k, stride, .. } => format!("conv {k}x{k}/{stride}"),
        Layer::Depthwise { k, stride, .. } => format!("depthwise {k}x{k}/{stride}"),
        Layer::Add { .. } => "add".into(),
        Layer::Upsample2 { .. } => "upsample x2".into(),
    }
}

fn book(times: &mut LayerTimes, dir: &str, l: &Layer, since: Instant) {
    *times.entry(format!("{dir} {}", kind(l))).or_default() += since.elapsed();
}

/// Where one layer's weights and bias lie in the flat buffer.
#[derive(Debug, Clone)]
struct Slots {
    w: Range<usize>,
    b: Option<Range<usize>>,
}

impl Slots {
    /// The weight's range, then the bias's.
    fn ranges(&self) -> impl Iterator<Item = Range<usize>> {
        std::iter::once(self.w.clone()).chain(self.b.clone())
    }
}

/// The passes of one network configuration.
#[derive(Debug, Clone)]
pub struct ConvNetBackprop {
    pub cfg: ConvNetConfig,
    pub layout: ParamLayout,
    slots: Vec<Option<Slots>>,
    /// Layers before this one keep their weights (`with_frozen_prefix`): the backward pass
    /// stops where they begin, so they cost only their forward.
    first_trained: usize,
}

fn act_grad(act: Act, y: f32) -> f32 {
    match act {
        Act::None => 1.0,
        Act::Relu => (y > 0.0) as u8 as f32,
        Act::Relu6 => (y > 0.0 && y < 6.0) as u8 as f32,
    }
}

impl ConvNetBackprop {
    /// Parameters in layer order: `NAME.w`, then `NAME.b`, as [`ConvNet`]'s files name them.
    ///
    /// [`ConvNet`]: crate::nn::convnet::ConvNet
    pub fn new(cfg: &ConvNetConfig) -> ConvNetBackprop {
        let mut layout = ParamLayout::default();
        let slots = cfg
            .layers
            .iter()
            .map(|l| match l {
                Layer::Conv { k, cin, cout, name, .. } => Some(Slots { w: layout.push(&format!("{name}.w"), &[*cout, *k, *k, *cin]), b: Some(layout.push(&format!("{name}.b"), &[*cout])) }),
                Layer::Depthwise { k, channels, bias, name, .. } => {
                    let w = layout.push(&format!("{name}.w"), &[*k, *k, *channels]);
                    Some(Slots { w, b: bias.then(|| layout.push(&format!("{name}.b"), &[*channels])) })
                }
                _ => None,
            })
            .collect();
        ConvNetBackprop { cfg: cfg.clone(), layout, slots, first_trained: 0 }
    }

    /// The same passes with the first `n` layers frozen, as features learnt elsewhere are
    /// kept while the layers after them train: no gradient reaches their weights (nor the
    /// values they compute), and [`Self::frozen`] lists their ranges for the optimiser.
    pub fn with_frozen_prefix(mut self, n: usize) -> Result<ConvNetBackprop> {
        if n >= self.cfg.layers.len() {
            anyhow::bail!("--freeze-layers {n}: the network has {} layers; at least its last must train", self.cfg.layers.len());
        }
        self.first_trained = n;
        Ok(self)
    }

    /// The parameter ranges of the frozen layers, in buffer order.
    pub fn frozen(&self) -> Vec<Range<usize>> {
        self.slots[..self.first_trained].iter().flatten().flat_map(Slots::ranges).collect()
    }

    /// The flat buffer of a network's weights (as [`ConvNet::weights`] holds them).
    ///
    /// [`ConvNet::weights`]: crate::nn::convnet::ConvNet::weights
    pub fn buffer(&self, weights: &HashMap<String, Vec<f32>>) -> Result<Vec<f32>> {
        let mut out = vec![0f32; self.layout.len()];
        for (l, s) in self.cfg.layers.iter().zip(&self.slots) {
            let (Some(s), Some(name)) = (s, layer_name(l)) else { continue };
            let w = weights.get(&format!("{name}.w")).with_context(|| format!("weight {name}.w missing"))?;
            out[s.w.clone()].copy_from_slice(w);
            if let Some(b) = &s.b {
                out[b.clone()].copy_from_slice(weights.get(&format!("{name}.b")).with_context(|| format!("weight {name}.b missing"))?);
            }
        }
        Ok(out)
    }

    /// Every value for input `x` (value 0 is `x`), weights read from `params`.
    pub fn forward(&self, params: &[f32], x: Nhwc) -> Vec<Nhwc> {
        self.forward_timed(params, x, &mut LayerTimes::new())
    }

    /// [`Self::forward`], each layer's time added to `times`.
    pub fn forward_timed(&self, params: &[f32], x: Nhwc, times: &mut LayerTimes) -> Vec<Nhwc> {
        let mut vals = vec![x];
        for (l, s) in self.cfg.layers.iter().zip(&self.slots) {
            let t = Instant::now();
            let y = match (l, s) {
                (Layer::Conv { input, k, stride, pad, act, cout, .. }, Some(s)) => conv(&vals[*input], &params[s.w.clone()], &params[s.b.clone().unwrap_or(0..0)], *k, *stride, *pad, *act, *cout),
                (Layer::Depthwise { input, k, stride, pad, act, .. }, Some(s)) => depthwise(&vals[*input], &params[s.w.clone()], s.b.clone().map(|b| &params[b]), *k, *stride, *pad, *act),
                (Layer::Add { a, b }, _) => {
                    let mut y = vals[*a].clone();
                    add_assign(&mut y.data, &vals[*b].data);
                    y
                }
                (Layer::Upsample2 { input }, _) => upsample2(&vals[*input]),
                _ => unreachable!("a conv layer always has slots"),
            };
            vals.push(y);
            book(times, "forward", l, t);
        }
        vals
    }

    /// The parameter gradient (written to `grad`, which is zeroed first) of a loss whose
    /// gradient at the last value is `dout`, given the values of [`Self::forward`].
    pub fn backward(&self, params: &[f32], vals: &[Nhwc], dout: Nhwc, grad: &mut [f32]) {
        self.backward_timed(params, vals, dout, grad, &mut LayerTimes::new())
    }

    /// [`Self::backward`], each layer's time added to `times`.
    pub fn backward_timed(&self, params: &[f32], vals: &[Nhwc], dout: Nhwc, grad: &mut [f32], times: &mut LayerTimes) {
        grad.fill(0.0);
        let mut dvals: Vec<Option<Nhwc>> = vec![None; vals.len()];
        *dvals.last_mut().expect("a network has layers") = Some(dout);
        // value v is layer v - 1's output; only a trained layer's output needs a gradient
        let needs_grad = |v: usize| v > self.first_trained;
        for (i, (l, s)) in self.cfg.layers.iter().zip(&self.slots).enumerate().rev() {
            if i < self.first_trained {
                break;
            }
            let Some(g) = dvals[i + 1].take() else { continue };
            let t = Instant::now();
            let y = &vals[i + 1];
            match (l, s) {
                (Layer::Conv { input, k, stride, pad, act, cout, .. }, Some(s)) => {
                    let mut dz = g;
                    times_act_grad(&mut dz.data, &y.data, *act);
                    let dx = conv_backward(&vals[*input], &dz, &params[s.w.clone()], grad, s, *k, *stride, *pad, *cout, needs_grad(*input));
                    accumulate(&mut dvals[*input], dx);
                }
                (Layer::Depthwise { input, k, stride, pad, act, .. }, Some(s)) => {
                    let mut dz = g;
                    times_act_grad(&mut dz.data, &y.data, *act);
                    let dx = depthwise_backward(&vals[*input], &dz, &params[s.w.clone()], grad, s, *k, *stride, *pad, needs_grad(*input));
                    accumulate(&mut dvals[*input], dx);
                }
                (Layer::Add { a, b }, _) => {
                    if needs_grad(*b) {
                        accumulate(&mut dvals[*b], Some(g.clone()));
                    }
                    if needs_grad(*a) {
                        accumulate(&mut dvals[*a], Some(g));
                    }
                }
                (Layer::Upsample2 { input }, _) if needs_grad(*input) => {
                    let x = &vals[*input];
                    accumulate(&mut dvals[*input], Some(upsample2_backward(&g, x.h, x.w)));
                }
                (Layer::Upsample2 { .. }, _) => {}
                _ => unreachable!("a conv layer always has slots"),
            }
            book(times, "backward", l, t);
        }
    }
}

fn layer_name(l: &Layer) -> Option<&str> {
    match l {
        Layer::Conv { name, .. } | Layer::Depthwise { name, .. } => Some(name),
        _ => None,
    }
}

fn accumulate(slot: &mut Option<Nhwc>, d: Option<Nhwc>) {
    let Some(d) = d else { return };
    match slot {
        Some(s) => add_assign(&mut s.data, &d.data),
        None => *slot = Some(d),
    }
}

/// `d *= act'(y)`, the activation's derivative read from its output.
fn times_act_grad(d: &mut [f32], y: &[f32], act: Act) {
    d.par_chunks_mut(CHUNK).zip(y.par_chunks(CHUNK)).for_each(|(d, y)| d.iter_mut().zip(y).for_each(|(d, y)| *d *= act_grad(act, *y)));
}

/// `grad += the sum over pixels of dz`, each pixel a row of `c`.
fn bias_grad(db: &mut [f32], dz: &[f32], c: usize) {
    let rows = c * (CHUNK / c).max(1);
    let parts: Vec<Vec<f32>> = dz
        .par_chunks(rows)
        .map(|block| {
            let mut part = vec![0f32; c];
            block.chunks_exact(c).for_each(|px| part.iter_mut().zip(px).for_each(|(d, g)| *d += g));
            part
        })
        .collect();
    for part in parts {
        db.iter_mut().zip(&part).for_each(|(d, p)| *d += p);
    }
}

/// Weight and bias gradients into `grad`; returns dx when `want_dx`.
#[allow(clippy::too_many_arguments)]
fn conv_backward(x: &Nhwc, dz: &Nhwc, w: &[f32], grad: &mut [f32], s: &Slots, k: usize, stride: usize, pad: crate::nn::convnet::Pad, cout: usize, want_dx: bool) -> Option<Nhwc> {
    let (kk, c) = (k * k * x.c, x.c);
    let p = dz.pixels();
    if let Some(b) = &s.b {
        bias_grad(&mut grad[b.clone()], &dz.data, cout);
    }
    let direct = k == 1 && stride == 1;
    let owned;
    let cols: &[f32] = if direct {
        &x.data
    } else {
        owned = im2col(x, k, stride, pad);
        &owned
    };
    // dW (O x KK) += dz^T (O x P) . cols (P x KK)
    matmul_long_inner(&mut grad[s.w.clone()], kk, cout, kk, p, &dz.data, cout, cols, kk, true);
    if !want_dx {
        return None;
    }
    // dcols (P x KK) = dz (P x O) . W (O x KK), then scattered back onto the taps' pixels
    let mut dcols = vec![0f32; p * kk];
    matmul_tall(&mut dcols, kk, p, kk, cout, Mat::n(&dz.data, cout), Mat::n(w, kk), false);
    if direct {
        return Some(Nhwc { n: x.n, h: x.h, w: x.w, c, data: dcols });
    }
    let mut dx = Nhwc::zeros(x.n, x.h, x.w, c);
    let opix = out_pixels(x, k, stride, pad);
    dx.data.par_chunks_mut(x.image_len()).zip(dcols.par_chunks(opix * kk)).for_each(|(dxi, dci)| {
        for_each_tap_of_image(x, k, stride, pad, |row, tap, src| {
            let d = &dci[row * kk + tap * c..][..c];
            dxi[src..src + c].iter_mut().zip(d).for_each(|(a, b)| *a += b);
        })
    });
    Some(dx)
}

/// Weight (and bias) gradients into `grad`, one image per task, the images' weight
/// gradients added in image order; returns dx when `want_dx`.
#[allow(clippy::too_many_arguments)]
fn depthwise_backward(x: &Nhwc, dz: &Nhwc, w: &[f32], grad: &mut [f32], s: &Slots, k: usize, stride: usize, pad: crate::nn::convnet::Pad, want_dx: bool) -> Option<Nhwc> {
    let c = x.c;
    if let Some(b) = &s.b {
        bias_grad(&mut grad[b.clone()], &dz.data, c);
    }
    let mut dx = Nhwc::zeros(x.n, x.h, x.w, c);
    let olen = out_pixels(x, k, stride, pad) * c;
    let dw_len = s.w.len();
    let parts: Vec<Vec<f32>> = dx
        .data
        .par_chunks_mut(x.image_len())
        .zip(x.data.par_chunks(x.image_len()))
        .zip(dz.data.par_chunks(olen))
        .map(|((dxi, xi), gi)| {
            let mut dw = vec![0f32; dw_len];
            for_each_tap_of_image(x, k, stride, pad, |row, tap, src| {
                let g = &gi[row * c..][..c];
                let xs = &xi[src..src + c];
                let dwt = &mut dw[tap * c..][..c];
                for ch in 0..c {
                    dwt[ch] += xs[ch] * g[ch];
                }
                let wt = &w[tap * c..][..c];
                let d = &mut dxi[src..src + c];
                for ch in 0..c {
                    d[ch] += wt[ch] * g[ch];
                }
            });
            dw
        })
        .collect();
    let gw = &mut grad[s.w.clone()];
    for dw in parts {
        gw.iter_mut().zip(&dw).for_each(|(a, b)| *a += b);
    }
    want_dx.then_some(dx)
}

/// The adjoint of [`upsample2`] from an input of `h` x `w`.
fn upsample2_backward(g: &Nhwc, h: usize, w: usize) -> Nhwc {
    let c = g.c;
    let mut dx = Nhwc::zeros(g.n, h, w, c);
    dx.data.par_chunks_mut(h * w * c).zip(g.data.par_chunks(g.image_len())).for_each(|(dxi, gim)| {
        for oy in 0..g.h {
            let (y0, y1, fy) = upsample_taps(oy, h);
            for ox in 0..g.w {
                let (x0, x1, fx) = upsample_taps(ox, w);
                let gi = &gim[(oy * g.w + ox) * c..][..c];
                for (yy, xx, wt) in [(y0, x0, (1.0 - fy) * (1.0 - fx)), (y0, x1, (1.0 - fy) * fx), (y1, x0, fy * (1.0 - fx)), (y1, x1, fy * fx)] {
                    let d = &mut dxi[(yy * w + xx) * c..][..c];
                    d.iter_mut().zip(gi).for_each(|(d, g)| *d += g * wt);
                }
            }
        }
    });
    dx
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Directional derivatives: for each layer's weights (and all at once), a random
    /// direction d; (L(p + e d) - L(p - e d)) / 2e against grad . d, in f64 sums.
    #[test]
    fn backward_matches_central_differences() {
        let cfg = ConvNetConfig::example();
        let pass = ConvNetBackprop::new(&cfg);
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let params: Vec<f32> = (0..pass.layout.len()).map(|_| rng.random_range(-0.5..0.5)).collect();
        let x = Nhwc { n: 2, h: 8, w: 8, c: 3, data: (0..2 * 8 * 8 * 3).map(|_| rng.random_range(-1.0..1.0)).collect() };
        let vals = pass.forward(&params, x.clone());
        let out = vals.last().unwrap();
        let r: Vec<f32> = (0..out.data.len()).map(|_| rng.random_range(-1.0..1.0)).collect();
        let loss = |p: &[f32]| -> f64 { pass.forward(p, x.clone()).last().unwrap().data.iter().zip(&r).map(|(a, b)| (*a as f64) * (*b as f64)).sum() };
        let mut grad = vec![0f32; params.len()];
        pass.backward(&params, &vals, Nhwc { data: r.clone(), ..out.clone() }, &mut grad);
        let mut blocks: Vec<Range<usize>> = pass.slots.iter().flatten().flat_map(Slots::ranges).collect();
        blocks.push(0..params.len());
        for block in blocks {
            let d: Vec<f32> = (0..params.len()).map(|i| if block.contains(&i) { rng.random_range(-1.0..1.0) } else { 0.0 }).collect();
            // small: a larger step crosses ReLU6 kinks (1e-3 moved a bias block by 6 %)
            let eps = 1e-4f32;
            let shifted = |s: f32| -> Vec<f32> { params.iter().zip(&d).map(|(p, d)| p + s * d).collect() };
            let fd = (loss(&shifted(eps)) - loss(&shifted(-eps))) / (2.0 * eps as f64);
            let an: f64 = grad.iter().zip(&d).map(|(g, d)| (*g as f64) * (*d as f64)).sum();
            assert!((fd - an).abs() <= 2e-2 * an.abs().max(1.0), "block {block:?}: finite difference {fd}, backward {an}");
        }
    }

    /// A frozen prefix: the later layers' gradients are the full pass's, the frozen
    /// layers' are zero and listed by `frozen`, and a prefix of every layer is refused.
    #[test]
    fn a_frozen_prefix_keeps_the_later_gradients() {
        let cfg = ConvNetConfig::example();
        let full = ConvNetBackprop::new(&cfg);
        // layers 0-4 (through the depthwise at H/4) frozen; layer 7 reads value 4, frozen
        let part = full.clone().with_frozen_prefix(5).unwrap();
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let params: Vec<f32> = (0..full.layout.len()).map(|_| rng.random_range(-0.5..0.5)).collect();
        let x = Nhwc { n: 2, h: 8, w: 8, c: 3, data: (0..2 * 8 * 8 * 3).map(|_| rng.random_range(-1.0..1.0)).collect() };
        let vals = full.forward(&params, x);
        let out = vals.last().unwrap();
        let dout = Nhwc { data: (0..out.data.len()).map(|_| rng.random_range(-1.0..1.0)).collect(), ..out.clone() };
        let (mut g_full, mut g_part) = (vec![0f32; params.len()], vec![1f32; params.len()]);
        full.backward(&params, &vals, dout.clone(), &mut g_full);
        part.backward(&params, &vals, dout, &mut g_part);
        let frozen = part.frozen();
        assert_eq!(frozen, full.slots[..5].iter().flatten().flat_map(Slots::ranges).collect::<Vec<_>>());
        assert!(!frozen.is_empty());
        for (i, (a, b)) in g_full.iter().zip(&g_part).enumerate() {
            if frozen.iter().any(|r| r.contains(&i)) {
                assert_eq!(*b, 0.0, "frozen parameter {i}");
            } else {
                assert_eq!(a, b, "trained parameter {i}");
            }
        }
        assert!(g_full.iter().enumerate().any(|(i, g)| *g != 0.0 && frozen.iter().any(|r| r.contains(&i))), "the full pass moves the prefix");
        assert!(full.clone().with_frozen_prefix(cfg.layers.len()).is_err());
    }

    #[test]
    fn upsampling_backward_is_the_adjoint() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(4);
        let x = Nhwc { n: 1, h: 3, w: 5, c: 2, data: (0..30).map(|_| rng.random_range(-1.0..1.0)).collect() };
        let g = Nhwc { n: 1, h: 6, w: 10, c: 2, data: (0..120).map(|_| rng.random_range(-1.0..1.0)).collect() };
        let lhs: f32 = upsample2(&x).data.iter().zip(&g.data).map(|(a, b)| a * b).sum();
        let rhs: f32 = x.data.iter().zip(&upsample2_backward(&g, 3, 5).data).map(|(a, b)| a * b).sum();
        assert!((lhs - rhs).abs() < 1e-4, "{lhs} vs {rhs}");
    }
}
