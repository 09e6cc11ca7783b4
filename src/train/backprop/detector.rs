//! The detector's training pass, written out: forward and backward of
//! [`crate::nn::detector::DetectorNet`] (training mode: batch statistics) on flat buffers
//! in NHWC layout, each convolution an im2col and one `gemm` call each way, batch norm,
//! residual and ReLU in one pass each way. The loss stays candle's
//! ([`crate::train::detector::detector_loss`]): its gradient with respect to the network's
//! output is where this backward pass starts. With candle's autograd the step was mostly
//! small tensor ops and their barriers; `DetectorNet` stays the reference the tests hold
//! this pass to.
//!
//! NHWC makes an im2col row three runs of k C contiguous values, and a batch norm's
//! channels the columns of one (B H W, C) matrix. The weights stay in candle's
//! (Cout, Cin, k, k) layout in the parameter buffer and are permuted to (Cout, k, k, Cin)
//! per step (they are small).

use crate::infer::matmul::{matmul, Mat};
use crate::nn::detector::{ConvStep, DetectorNetConfig, Step};
use crate::train::flat::ParamLayout;
use rayon::prelude::*;
use std::ops::Range;

const BN_EPS: f32 = 1e-5;
/// candle's BatchNorm default momentum.
const BN_MOMENTUM: f32 = 0.1;

/// A conv step's parameters in the flat buffer.
#[derive(Debug, Clone)]
struct ConvParams {
    weight: Range<usize>,
    /// Batch-normalised convs: (gamma, beta, running mean, running var).
    bn: Option<[Range<usize>; 4]>,
    /// The head: its bias.
    bias: Option<Range<usize>>,
}

/// What the forward pass keeps of one conv step for the backward pass.
#[derive(Default)]
struct ConvCache {
    /// (B Ho Wo, k k Cin) patches; empty for 1x1 stride-1 convs (the input is the matrix)
    cols: Vec<f32>,
    /// (B Ho Wo, Cout) normalised pre-activation (batch-normed convs)
    xhat: Vec<f32>,
    /// (Cout) 1 / std of the batch
    rstd: Vec<f32>,
    /// (Cout, k k Cin) the weight permuted
    wperm: Vec<f32>,
}

/// The network's parameter layout and its training pass.
pub struct DetectorBackprop {
    pub cfg: DetectorNetConfig,
    pub layout: ParamLayout,
    steps: Vec<Step>,
    /// Indexed like `steps`; None for upsample steps.
    params: Vec<Option<ConvParams>>,
    /// Running statistics: not trained by the optimiser (the forward pass updates them).
    pub frozen: Vec<Range<usize>>,
    b: usize,
    /// Activations by buffer number, NHWC.
    bufs: Vec<Vec<f32>>,
    caches: Vec<ConvCache>,
}

/// (side, channels) of every buffer.
fn buffer_shapes(cfg: &DetectorNetConfig, steps: &[Step]) -> Vec<(usize, usize)> {
    let n = steps.iter().map(|s| s.output()).max().unwrap_or(0) + 1;
    let mut shapes = vec![(cfg.input, 4); n];
    for s in steps {
        let (c, side) = s.output_shape();
        shapes[s.output()] = (side, c);
    }
    shapes
}

/// Calls `f(image_offset, patch_offset)` for every in-image tap of one image's patches:
/// the C values at `image_offset` of (H, W, C) are those at `patch_offset` of the
/// (Ho, Wo, k, k, C) patch matrix (padding taps, outside the image, are skipped).
fn for_each_tap_run(side: usize, c: usize, k: usize, stride: usize, mut f: impl FnMut(usize, usize)) {
    let so = side.div_ceil(stride);
    let p = (k / 2) as isize;
    for oy in 0..so {
        for ox in 0..so {
            let base = (oy * so + ox) * k * k * c;
            for ky in 0..k {
                let iy = (oy * stride + ky) as isize - p;
                if iy < 0 || iy >= side as isize {
                    continue;
                }
                for kx in 0..k {
                    let ix = (ox * stride + kx) as isize - p;
                    if ix >= 0 && ix < side as isize {
                        f((iy as usize * side + ix as usize) * c, base + (ky * k + kx) * c);
                    }
                }
            }
        }
    }
}

/// (B, H, W, C) -> (B, Ho, Wo, k, k, C) patches, zero padding k / 2.
fn im2col(x: &[f32], b: usize, side: usize, c: usize, k: usize, stride: usize, out: &mut Vec<f32>) {
    let per = side.div_ceil(stride).pow(2) * k * k * c;
    out.clear();
    out.resize(b * per, 0.0);
    out.par_chunks_mut(per).enumerate().for_each(|(bi, o)| {
        let xi = &x[bi * side * side * c..(bi + 1) * side * side * c];
        for_each_tap_run(side, c, k, stride, |i, p| o[p..p + c].copy_from_slice(&xi[i..i + c]));
    });
}

/// The adjoint of [`im2col`]: patch gradients summed back onto dx (B, H, W, C).
fn col2im_add(cols: &[f32], b: usize, side: usize, c: usize, k: usize, stride: usize, dx: &mut [f32]) {
    let per = side.div_ceil(stride).pow(2) * k * k * c;
    dx.par_chunks_mut(side * side * c).enumerate().take(b).for_each(|(bi, d)| {
        let ci = &cols[bi * per..(bi + 1) * per];
        for_each_tap_run(side, c, k, stride, |i, p| d[i..i + c].iter_mut().zip(&ci[p..p + c]).for_each(|(a, v)| *a += v));
    });
}

/// Per-column sums of a (rows, n) matrix and of its product with another, in f64
/// (a batch norm's columns have up to B H W = 65536 rows).
fn col_sums2(a: &[f32], b: Option<&[f32]>, n: usize) -> (Vec<f64>, Vec<f64>) {
    let rows = a.len() / n;
    let chunk = rows.div_ceil(crate::cpu::threads() * 4).max(1);
    let parts: Vec<(Vec<f64>, Vec<f64>)> = (0..rows.div_ceil(chunk))
        .into_par_iter()
        .map(|ci| {
            let (mut s1, mut s2) = (vec![0f64; n], vec![0f64; n]);
            for r in ci * chunk..((ci + 1) * chunk).min(rows) {
                let ar = &a[r * n..(r + 1) * n];
                match b {
                    Some(b) => {
                        let br = &b[r * n..(r + 1) * n];
                        for j in 0..n {
                            s1[j] += ar[j] as f64;
                            s2[j] += (ar[j] * br[j]) as f64;
                        }
                    }
                    None => {
                        for j in 0..n {
                            s1[j] += ar[j] as f64;
                            s2[j] += (ar[j] * ar[j]) as f64;
                        }
                    }
                }
            }
            (s1, s2)
        })
        .collect();
    let (mut s1, mut s2) = (vec![0f64; n], vec![0f64; n]);
    for (a, b) in parts {
        s1.iter_mut().zip(a).for_each(|(x, v)| *x += v);
        s2.iter_mut().zip(b).for_each(|(x, v)| *x += v);
    }
    (s1, s2)
}

/// (B, C, S, S) -> (B, S, S, C): a batch as the pass reads it.
pub fn nchw_to_nhwc(x: &[f32], b: usize, c: usize, side: usize) -> Vec<f32> {
    let mut out = vec![0f32; x.len()];
    let plane = side * side;
    out.par_chunks_mut(plane * c).enumerate().take(b).for_each(|(bi, o)| {
        for ch in 0..c {
            let src = &x[(bi * c + ch) * plane..(bi * c + ch + 1) * plane];
            for (i, v) in src.iter().enumerate() {
                o[i * c + ch] = *v;
            }
        }
    });
    out
}

/// (Cout, Cin, k, k) -> (Cout, k, k, Cin).
fn permute_weight(w: &[f32], cout: usize, cin: usize, k: usize, out: &mut Vec<f32>) {
    out.clear();
    out.resize(w.len(), 0.0);
    for o in 0..cout {
        for i in 0..cin {
            for t in 0..k * k {
                out[(o * k * k + t) * cin + i] = w[(o * cin + i) * k * k + t];
            }
        }
    }
}

/// (Cout, k, k, Cin) gradient -> (Cout, Cin, k, k), added.
fn unpermute_add(g: &[f32], cout: usize, cin: usize, k: usize, out: &mut [f32]) {
    for o in 0..cout {
        for i in 0..cin {
            for t in 0..k * k {
                out[(o * cin + i) * k * k + t] += g[(o * k * k + t) * cin + i];
            }
        }
    }
}

impl DetectorBackprop {
    pub fn new(cfg: &DetectorNetConfig) -> Self {
        let steps = cfg.program_shape();
        let mut l = ParamLayout::default();
        let mut frozen = Vec::new();
        // the order candle's VarBuilder creates them in does not matter: names do
        let params = steps
            .iter()
            .map(|s| match s {
                Step::Conv(c) => {
                    let weight = l.push(&format!("{}.conv.weight", c.name), &[c.cout, c.cin, c.k, c.k]);
                    if c.name == "head" {
                        Some(ConvParams { weight, bn: None, bias: Some(l.push("head.bias", &[c.cout])) })
                    } else {
                        let g = l.push(&format!("{}.bn.weight", c.name), &[c.cout]);
                        let b = l.push(&format!("{}.bn.bias", c.name), &[c.cout]);
                        let m = l.push(&format!("{}.bn.running_mean", c.name), &[c.cout]);
                        let v = l.push(&format!("{}.bn.running_var", c.name), &[c.cout]);
                        frozen.push(m.clone());
                        frozen.push(v.clone());
                        Some(ConvParams { weight, bn: Some([g, b, m, v]), bias: None })
                    }
                }
                Step::Upsample2 { .. } => None,
            })
            .collect();
        let n = steps.len();
        DetectorBackprop { cfg: cfg.clone(), layout: l, steps, params, frozen, b: 0, bufs: Vec::new(), caches: (0..n).map(|_| ConvCache::default()).collect() }
    }

    /// Output heatmap side and channels (K + 1).
    pub fn output_shape(&self) -> (usize, usize) {
        (self.cfg.heat_size(), self.cfg.keypoints + 1)
    }

    /// Runs the network on x (B, S, S, 4) NHWC with batch statistics; returns the output
    /// (B, S/2, S/2, K + 1) NHWC. Updates the running statistics in `p`, as candle's
    /// BatchNorm does in training.
    pub fn forward(&mut self, p: &mut [f32], x: &[f32], b: usize) -> &[f32] {
        let shapes = buffer_shapes(&self.cfg, &self.steps);
        self.b = b;
        self.bufs.resize(shapes.len(), Vec::new());
        self.bufs[0].clear();
        self.bufs[0].extend_from_slice(x);
        for (i, step) in self.steps.iter().enumerate() {
            match step {
                Step::Conv(c) => {
                    let pr = self.params[i].as_ref().expect("conv params");
                    let mut out = std::mem::take(&mut self.bufs[c.output]);
                    conv_forward(c, pr, p, &self.bufs, b, &mut self.caches[i], &mut out);
                    self.bufs[c.output] = out;
                }
                Step::Upsample2 { input, output, add, channels, size_in } => {
                    let (cn, n) = (*channels, *size_in);
                    let mut out = std::mem::take(&mut self.bufs[*output]);
                    out.clear();
                    out.resize(b * 4 * n * n * cn, 0.0);
                    let (src, skip) = (&self.bufs[*input], &self.bufs[*add]);
                    out.par_chunks_mut(2 * n * cn).enumerate().for_each(|(row, o)| {
                        // row = (image, output y)
                        let (bi, y) = (row / (2 * n), row % (2 * n));
                        let s = &src[(bi * n + y / 2) * n * cn..(bi * n + y / 2 + 1) * n * cn];
                        let a = &skip[row * 2 * n * cn..(row + 1) * 2 * n * cn];
                        for xo in 0..2 * n {
                            for ch in 0..cn {
                                o[xo * cn + ch] = s[(xo / 2) * cn + ch] + a[xo * cn + ch];
                            }
                        }
                    });
                    self.bufs[*output] = out;
                }
            }
        }
        &self.bufs[self.steps.last().expect("steps").output()]
    }

    /// Backward from d loss / d output (B, S/2, S/2, K + 1) NHWC, after [`Self::forward`]
    /// on the same batch; writes the gradient into `grad` (overwritten; zero for the
    /// running statistics).
    pub fn backward(&mut self, p: &[f32], dout: &[f32], grad: &mut [f32]) {
        let b = self.b;
        grad.fill(0.0);
        let mut dbufs: Vec<Vec<f32>> = self.bufs.iter().map(|v| vec![0f32; v.len()]).collect();
        let last = self.steps.last().expect("steps").output();
        dbufs[last].copy_from_slice(dout);
        for (i, step) in self.steps.iter().enumerate().rev() {
            match step {
                Step::Conv(c) => {
                    let pr = self.params[i].as_ref().expect("conv params");
                    let g = std::mem::take(&mut dbufs[c.output]);
                    conv_backward(c, pr, p, &self.bufs, &self.caches[i], b, g, &mut dbufs, grad);
                }
                Step::Upsample2 { input, output, add, channels, size_in } => {
                    let (cn, n) = (*channels, *size_in);
                    let g = std::mem::take(&mut dbufs[*output]);
                    dbufs[*add].par_iter_mut().zip(&g).for_each(|(a, v)| *a += v);
                    let din = &mut dbufs[*input];
                    din.par_chunks_mut(n * cn).enumerate().for_each(|(row, d)| {
                        // row = (image, input y): sum the 2 x 2 output pixels of each input pixel
                        let (bi, y) = (row / n, row % n);
                        for dy in 0..2 {
                            let orow = bi * 2 * n + 2 * y + dy;
                            let gr = &g[orow * 2 * n * cn..(orow + 1) * 2 * n * cn];
                            for xo in 0..2 * n {
                                for ch in 0..cn {
                                    d[(xo / 2) * cn + ch] += gr[xo * cn + ch];
                                }
                            }
                        }
                    });
                }
            }
        }
    }
}

/// One conv step forward: patches, product, batch norm (or bias), residual, ReLU.
fn conv_forward(c: &ConvStep, pr: &ConvParams, p: &mut [f32], bufs: &[Vec<f32>], b: usize, cache: &mut ConvCache, out: &mut Vec<f32>) {
    let (k, cin, cout) = (c.k, c.cin, c.cout);
    let so = c.size_out();
    let n = b * so * so;
    let kk = k * k * cin;
    let input = &bufs[c.input];
    permute_weight(&p[pr.weight.clone()], cout, cin, k, &mut cache.wperm);
    let direct = k == 1 && c.stride == 1;
    if !direct {
        im2col(input, b, c.size_in, cin, k, c.stride, &mut cache.cols);
    } else {
        cache.cols.clear();
    }
    let cols: &[f32] = if direct { input } else { &cache.cols };
    out.clear();
    out.resize(n * cout, 0.0);
    matmul(out, cout, n, cout, kk, Mat::n(cols, kk), Mat::t(&cache.wperm, kk), false);
    match (&pr.bn, &pr.bias) {
        (Some([g, be, rm, rv]), _) => {
            let (s1, s2) = col_sums2(out, None, cout);
            let mean: Vec<f32> = s1.iter().map(|s| (s / n as f64) as f32).collect();
            let var: Vec<f32> = s2.iter().zip(&s1).map(|(q, s)| (q / n as f64 - (s / n as f64).powi(2)).max(0.0) as f32).collect();
            cache.rstd = var.iter().map(|v| 1.0 / (v + BN_EPS).sqrt()).collect();
            // running statistics as candle updates them (unbiased variance)
            let unbias = n as f32 / (n as f32 - 1.0).max(1.0);
            for ch in 0..cout {
                p[rm.start + ch] = p[rm.start + ch] * (1.0 - BN_MOMENTUM) + mean[ch] * BN_MOMENTUM;
                p[rv.start + ch] = p[rv.start + ch] * (1.0 - BN_MOMENTUM) + var[ch] * BN_MOMENTUM * unbias;
            }
            let (gamma, beta) = (&p[g.clone()], &p[be.clone()]);
            cache.xhat.resize(n * cout, 0.0);
            let rstd = &cache.rstd;
            let res = c.residual.map(|r| &bufs[r][..]);
            out.par_chunks_mut(cout).zip(cache.xhat.par_chunks_mut(cout)).enumerate().for_each(|(r, (o, xh))| {
                for ch in 0..cout {
                    let xv = (o[ch] - mean[ch]) * rstd[ch];
                    xh[ch] = xv;
                    let mut y = xv * gamma[ch] + beta[ch];
                    if let Some(res) = res {
                        y += res[r * cout + ch];
                    }
                    o[ch] = if c.relu { y.max(0.0) } else { y };
                }
            });
        }
        (None, Some(bias)) => {
            let bias = &p[bias.clone()];
            let res = c.residual.map(|r| &bufs[r][..]);
            out.par_chunks_mut(cout).enumerate().for_each(|(r, o)| {
                for ch in 0..cout {
                    let mut y = o[ch] + bias[ch];
                    if let Some(res) = res {
                        y += res[r * cout + ch];
                    }
                    o[ch] = if c.relu { y.max(0.0) } else { y };
                }
            });
        }
        (None, None) => unreachable!("every conv has a batch norm or a bias"),
    }
}

/// One conv step backward: ReLU, residual, batch norm (or bias), weight, input.
#[allow(clippy::too_many_arguments)]
fn conv_backward(c: &ConvStep, pr: &ConvParams, p: &[f32], bufs: &[Vec<f32>], cache: &ConvCache, b: usize, mut g: Vec<f32>, dbufs: &mut [Vec<f32>], grad: &mut [f32]) {
    let (k, cin, cout) = (c.k, c.cin, c.cout);
    let so = c.size_out();
    let n = b * so * so;
    let kk = k * k * cin;
    if c.relu {
        let out = &bufs[c.output];
        g.par_iter_mut().zip(out).for_each(|(d, &o)| {
            if o <= 0.0 {
                *d = 0.0;
            }
        });
    }
    if let Some(r) = c.residual {
        dbufs[r].par_iter_mut().zip(&g).for_each(|(a, v)| *a += v);
    }
    // g becomes d(conv output)
    match (&pr.bn, &pr.bias) {
        (Some([gm, be, _, _]), _) => {
            let (sg, sgx) = col_sums2(&g, Some(&cache.xhat), cout);
            for ch in 0..cout {
                grad[gm.start + ch] += sgx[ch] as f32;
                grad[be.start + ch] += sg[ch] as f32;
            }
            let gamma = &p[gm.clone()];
            let rstd = &cache.rstd;
            // dz = gamma rstd (g - mean(g) - xhat mean(g xhat))
            let m1: Vec<f32> = sg.iter().map(|s| (s / n as f64) as f32).collect();
            let m2: Vec<f32> = sgx.iter().map(|s| (s / n as f64) as f32).collect();
            g.par_chunks_mut(cout).zip(cache.xhat.par_chunks(cout)).for_each(|(d, xh)| {
                for ch in 0..cout {
                    d[ch] = gamma[ch] * rstd[ch] * (d[ch] - m1[ch] - xh[ch] * m2[ch]);
                }
            });
        }
        (None, Some(bias)) => {
            let (sg, _) = col_sums2(&g, None, cout);
            for ch in 0..cout {
                grad[bias.start + ch] += sg[ch] as f32;
            }
        }
        (None, None) => unreachable!("every conv has a batch norm or a bias"),
    }
    let direct = k == 1 && c.stride == 1;
    let cols: &[f32] = if direct { &bufs[c.input] } else { &cache.cols };
    let mut dw = vec![0f32; cout * kk];
    matmul(&mut dw, kk, cout, kk, n, Mat::t(&g, cout), Mat::n(cols, kk), false);
    unpermute_add(&dw, cout, cin, k, &mut grad[pr.weight.clone()]);
    if c.input == 0 {
        return; // the image needs no gradient
    }
    if direct {
        matmul(&mut dbufs[c.input], cin, n, cin, cout, Mat::n(&g, cout), Mat::n(&cache.wperm, kk), true);
    } else {
        let mut dcols = vec![0f32; n * kk];
        matmul(&mut dcols, kk, n, kk, cout, Mat::n(&g, cout), Mat::n(&cache.wperm, kk), false);
        col2im_add(&dcols, b, c.size_in, cin, k, c.stride, &mut dbufs[c.input]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::detector::DetectorNet;
    use crate::train::detector::{detector_loss, BatchTensors, DetectorLoss};
    use crate::train::detector_data::DetectorBatch;
    use candle_core::{DType, Device, Tensor, Var};
    use candle_nn::{VarBuilder, VarMap};
    use rand::{Rng, SeedableRng};

    #[test]
    fn loss_gradient_and_running_stats_match_candles() {
        let cfg = DetectorNetConfig { input: 32, stem: 4, widths: [6, 8, 10], keypoints: 3, head: 5, heat_stride: 2 };
        let dev = Device::Cpu;
        let varmap = VarMap::new();
        let net = DetectorNet::new(&cfg, VarBuilder::from_varmap(&varmap, DType::F32, &dev)).unwrap();
        let mut rng = rand::rngs::StdRng::seed_from_u64(4);
        // batch-norm affines and the head off their init, so every gradient is exercised
        for (name, v) in varmap.data().lock().unwrap().iter() {
            if name.contains("bn.weight") || name.contains("bn.bias") || name.starts_with("head") {
                let t = v.as_tensor();
                let noise: Vec<f32> = (0..t.elem_count()).map(|_| rng.random_range(-0.5f32..0.5)).collect();
                v.set(&(t + Tensor::from_vec(noise, t.dims(), &dev).unwrap()).unwrap()).unwrap();
            }
        }
        let mut pass = DetectorBackprop::new(&cfg);
        let mut p = pass.layout.buffer_from(&crate::weights::varmap_tensors(&varmap), std::path::Path::new("test")).unwrap();
        let (b, s, h, k) = (2usize, cfg.input, cfg.heat_size(), cfg.keypoints);
        let mut v = |n: usize, lo: f32, hi: f32| (0..n).map(|_| rng.random_range(lo..hi)).collect::<Vec<f32>>();
        let batch = DetectorBatch {
            x: v(b * 4 * s * s, -0.5, 0.5),
            heat: v(b * k * h * h, 0.0, 1.0),
            mask: v(b * h * h, 0.0, 1.0).iter().map(|m| if *m > 0.5 { 1.0 } else { 0.0 }).collect(),
            coords: v(b * k * 2, 0.0, h as f32),
            valid: vec![1.0, 0.0, 1.0, 1.0, 1.0, 0.0],
        };
        let x_nchw = batch.x.clone();
        let bt = BatchTensors::new(batch, &cfg, b, &dev).unwrap();
        let w = DetectorLoss { heat_sigma: 2.0, peak_weight: 10.0, mask_weight: 0.5, coord_weight: 0.5, dist_weight: 0.0 };
        // candle's autograd (its forward also updates the running statistics in the varmap)
        let loss = detector_loss(&net.forward(&bt.x, true).unwrap(), &bt, k, &w).unwrap();
        let grads = loss.backward().unwrap();
        // ours: NHWC input, candle's loss on our output, our backward from its gradient
        let x = nchw_to_nhwc(&x_nchw, b, 4, s);
        let out = pass.forward(&mut p, &x, b).to_vec();
        let out_var = Var::from_vec(out, (b, h * h, k + 1), &dev).unwrap();
        let out_nchw = out_var.as_tensor().transpose(1, 2).unwrap().reshape((b, k + 1, h, h)).unwrap();
        let our_loss = detector_loss(&out_nchw, &bt, k, &w).unwrap();
        let (l_ours, l_ref) = (our_loss.to_scalar::<f32>().unwrap(), loss.to_scalar::<f32>().unwrap());
        assert!((l_ours - l_ref).abs() < 1e-4 * l_ref.abs().max(1.0), "loss {l_ours} against candle's {l_ref}");
        let dout = our_loss.backward().unwrap().get(out_var.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let mut g = vec![0f32; p.len()];
        pass.backward(&p, &dout, &mut g);
        let ours = pass.layout.tensors(&g).unwrap();
        let stats = pass.layout.tensors(&p).unwrap();
        let mut checked = 0;
        for (name, var) in varmap.data().lock().unwrap().iter() {
            let max = |t: &Tensor| t.abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
            if name.contains("running") {
                let err = max(&(&stats[name] - var.as_tensor()).unwrap());
                assert!(err < 1e-4 * max(var.as_tensor()).max(1.0), "{name}: running statistic differs by {err}");
                continue;
            }
            let want = grads.get(var.as_tensor()).unwrap_or_else(|| panic!("no candle gradient for {name}"));
            let err = max(&(&ours[name] - want).unwrap());
            let scale = max(want).max(1e-4);
            assert!(err / scale < 2e-3, "{name}: gradient differs by {err} (largest {scale})");
            checked += 1;
        }
        // 16 batch-normed convs (weight, gamma, beta) and the head (weight, bias)
        assert_eq!(checked, 16 * 3 + 2);
    }
}
