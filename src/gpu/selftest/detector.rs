//! The keypoint detector on the device (gpu::detector, shaders/conv.wgsl) against its
//! references: each kernel against candle or detect::heatmap::decode at awkward sizes, and
//! the whole folded network against Program::forward.

use super::{max_abs, rand_vec, tensor, values, Check, Size};
use crate::detect::heatmap::{decode, draw_gaussian};
use crate::gpu::detector::ConvKernels;
use crate::gpu::{GpuContext, GpuDetector};
use crate::nn::detector::{ConvStep, DetectorNet, DetectorNetConfig, Program};
use anyhow::{bail, Result};
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use glam::DVec2;
use rand::{rngs::StdRng, Rng, SeedableRng};
use std::sync::Arc;

pub fn all(ctx: &Arc<GpuContext>, size: Size) -> Result<Vec<Check>> {
    let k = ConvKernels::new(ctx.clone())?;
    let mut v = vec![conv(&k)?, upsample_add(&k)?, decode_random(&k)?, decode_gaussians(&k)?, network(ctx, &tiny(), 3, 5, 4)?.0];
    if size == Size::Full {
        v.push(network(ctx, &DetectorNetConfig::compact(17), 1, 7, 2)?.0);
    }
    Ok(v)
}

pub fn conv_step(cin: usize, cout: usize, size_in: usize, k: usize, stride: usize, relu: bool, residual: bool) -> ConvStep {
    ConvStep { name: format!("{cin}->{cout} {size_in} k{k} s{stride}"), input: 0, output: 1, cin, cout, k, stride, size_in, relu, residual: residual.then_some(2) }
}

/// conv2d (+ bias, + residual, + ReLU) at 8, 16 and the default pixels per invocation;
/// error max |a - b| / max |b|.
pub fn conv(k: &ConvKernels) -> Result<Check> {
    let mut c = Check::new("detector conv2d");
    let mut rng = StdRng::seed_from_u64(1);
    // (cin, cout, side, k, stride, relu, residual, batch)
    let cases = [
        (5, 7, 13, 3, 2, true, false, 2),
        (5, 7, 13, 3, 2, false, true, 1),
        (5, 7, 13, 1, 1, true, true, 3),
        (5, 7, 13, 1, 1, false, false, 1),
        (6, 9, 11, 3, 1, true, true, 2),
        (3, 16, 10, 3, 1, false, false, 1),
        (4, 17, 13, 1, 2, true, false, 2),
        (1, 1, 1, 3, 1, false, true, 1),
        (1, 3, 2, 3, 2, true, false, 1),
        (33, 8, 8, 3, 1, true, true, 1),
        // rows of 16 and more (16 pixels per invocation by default)
        (5, 7, 37, 3, 2, true, true, 2),
        (3, 9, 20, 3, 1, false, true, 1),
        (6, 8, 17, 1, 1, true, false, 2),
        (2, 5, 33, 1, 2, false, false, 1),
        (4, 16, 35, 3, 1, true, false, 1),
    ];
    for &(cin, cout, n, ks, stride, relu, res, batch) in &cases {
        let step = conv_step(cin, cout, n, ks, stride, relu, res);
        let m = step.size_out();
        let x = rand_vec(&mut rng, batch * cin * n * n, -1.0, 1.0);
        let w = rand_vec(&mut rng, cout * cin * ks * ks, -0.5, 0.5);
        let b = rand_vec(&mut rng, cout, -0.5, 0.5);
        let r = rand_vec(&mut rng, batch * cout * m * m, -1.0, 1.0);
        let mut want = tensor(&x, &[batch, cin, n, n])?.conv2d(&tensor(&w, &[cout, cin, ks, ks])?, ks / 2, stride, 1, 1)?.broadcast_add(&tensor(&b, &[1, cout, 1, 1])?)?;
        if want.dims() != [batch, cout, m, m] {
            bail!("{}: candle's output is {:?}, expected {:?}", step.name, want.dims(), [batch, cout, m, m]);
        }
        if res {
            want = (want + tensor(&r, &[batch, cout, m, m])?)?;
        }
        if relu {
            want = want.relu()?;
        }
        let want = values(&want)?;
        for px in [None, Some(8), Some(16)] {
            let got = k.conv2d(&step, &w, &b, &x, res.then_some(&r[..]), batch, px)?;
            c.case(format!("{} relu {relu} residual {res} batch {batch} pixels {px:?}", step.name), super::rel_to_scale(&got, &want, 0.1)?, 1e-4);
        }
    }
    Ok(c)
}

/// Nearest 2x upsampling plus the skip connection.
pub fn upsample_add(k: &ConvKernels) -> Result<Check> {
    let mut c = Check::new("detector upsample2 + add");
    let mut rng = StdRng::seed_from_u64(2);
    for &(batch, ch, n) in &[(2, 5, 7), (1, 1, 1), (3, 24, 8)] {
        let x = rand_vec(&mut rng, batch * ch * n * n, -1.0, 1.0);
        let s = rand_vec(&mut rng, batch * ch * 4 * n * n, -1.0, 1.0);
        let want = tensor(&x, &[batch, ch, n, n])?.upsample_nearest2d(2 * n, 2 * n)?.add(&tensor(&s, &[batch, ch, 2 * n, 2 * n])?)?;
        let got = k.upsample2_add(&x, &s, batch, ch, n)?;
        c.case(format!("{batch}x{ch}x{n}"), max_abs(&got, &values(&want)?), 1e-6);
    }
    Ok(c)
}

/// The GPU decode of every (b, k < keypoints) map of heat (B, channels, n, n) against
/// detect::heatmap::decode: position (heatmap pixels) and confidence.
fn check_decode(c: &mut Check, k: &ConvKernels, heat: &[f32], batch: usize, channels: usize, keypoints: usize, n: usize, what: &str) -> Result<()> {
    let got = k.decode(heat, batch, channels, keypoints, n)?;
    if got.len() != batch * keypoints {
        bail!("{what}: {} peaks, expected {}", got.len(), batch * keypoints);
    }
    let (mut pos, mut conf) = (0f64, 0f64);
    for b in 0..batch {
        for kp in 0..keypoints {
            let want = decode(&heat[(b * channels + kp) * n * n..][..n * n], n);
            let g = got[b * keypoints + kp];
            pos = pos.max((g[0] as f64 - want.p.x).abs()).max((g[1] as f64 - want.p.y).abs());
            conf = conf.max((g[2] - want.confidence).abs() as f64);
        }
    }
    c.case(format!("{what} position"), pos, 1e-5);
    c.case(format!("{what} confidence"), conf, 1e-6);
    Ok(())
}

/// Random maps (negative values, values above 1), ties, nearly flat peaks, zeros.
pub fn decode_random(k: &ConvKernels) -> Result<Check> {
    let mut c = Check::new("heatmap decode (random, ties, flat)");
    let mut rng = StdRng::seed_from_u64(3);
    for &(batch, channels, keypoints, n) in &[(3, 6, 5, 13), (2, 18, 17, 64), (1, 2, 2, 1), (1, 3, 3, 2)] {
        let heat = rand_vec(&mut rng, batch * channels * n * n, -0.2, 1.3);
        check_decode(&mut c, k, &heat, batch, channels, keypoints, n, &format!("random {batch}x{channels}x{n}"))?;
    }
    // few distinct values: ties everywhere, the first maximum must win; flat neighbours
    let (batch, channels, n) = (2, 9, 16);
    let heat: Vec<f32> = (0..batch * channels * n * n).map(|_| rng.random_range(0..4) as f32 / 4.0).collect();
    check_decode(&mut c, k, &heat, batch, channels, channels, n, "quantised")?;
    // nearly flat peaks: curvatures of ~1e-4 in the log heat
    let (batch, channels, n) = (2, 12, 24);
    let heat: Vec<f32> = (0..batch * channels * n * n).map(|_| 0.5 + rng.random_range(0.0..1e-4)).collect();
    check_decode(&mut c, k, &heat, batch, channels, channels, n, "flat")?;
    let mut heat = vec![0f32; channels * n * n];
    for (i, m) in heat.chunks_exact_mut(n * n).enumerate() {
        draw_gaussian(m, n, DVec2::new(3.0 + 1.7 * i as f64, 20.0 - 1.3 * i as f64), 30.0 + 10.0 * i as f64);
    }
    check_decode(&mut c, k, &heat, 1, channels, channels, n, "wide gaussian")?;
    // all zero (every map ties at 0) and all below the log clamp
    check_decode(&mut c, k, &vec![0.0; 2 * 3 * 9 * 9], 2, 3, 3, 9, "zeros")?;
    check_decode(&mut c, k, &vec![1e-8; 3 * 9 * 9], 1, 3, 3, 9, "tiny")?;
    Ok(c)
}

/// Gaussian peaks on the borders, between pixels and off the map, clean and as a network's
/// output looks (scaled, a little noise).
pub fn decode_gaussians(k: &ConvKernels) -> Result<Check> {
    let mut c = Check::new("heatmap decode (gaussian peaks, borders)");
    let mut rng = StdRng::seed_from_u64(4);
    let n = 32;
    let mut centres: Vec<(f64, f64, f64)> = vec![(0.0, 0.0, 1.5), (31.0, 31.0, 1.5), (0.3, 15.2, 1.5), (30.8, 4.4, 2.0), (15.5, 0.0, 1.0), (7.49, 31.0, 2.5), (-0.4, 10.0, 1.5), (16.0, 16.0, 0.6), (10.25, 20.75, 3.0)];
    for _ in 0..23 {
        centres.push((rng.random_range(-1.0..32.0), rng.random_range(-1.0..32.0), rng.random_range(0.8..3.0)));
    }
    let mut heat = vec![0f32; centres.len() * n * n];
    for (i, &(x, y, s)) in centres.iter().enumerate() {
        draw_gaussian(&mut heat[i * n * n..][..n * n], n, DVec2::new(x, y), s);
    }
    check_decode(&mut c, k, &heat, 1, centres.len(), centres.len(), n, "gaussian")?;
    let noisy: Vec<f32> = heat.iter().map(|v| 0.8 * v + rng.random_range(-0.01..0.01)).collect();
    check_decode(&mut c, k, &noisy, 4, 8, 7, n, "noisy gaussian")?;
    Ok(c)
}

fn rand_tensor(rng: &mut StdRng, shape: &[usize], lo: f32, hi: f32) -> Result<Tensor> {
    tensor(&rand_vec(rng, shape.iter().product(), lo, hi), shape)
}

/// A DetectorNet of `cfg` with random weights, batch-norm affines and running statistics
/// (moved by training-mode forwards on batches of `train_batch`), folded.
pub fn random_program(cfg: &DetectorNetConfig, seed: u64, train_batch: usize) -> Result<Program> {
    let mut rng = StdRng::seed_from_u64(seed);
    let vm = VarMap::new();
    let net = DetectorNet::new(cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu))?;
    {
        let data = vm.data().lock().expect("varmap lock");
        for (name, var) in data.iter() {
            let (lo, hi) = if name.ends_with("conv.weight") {
                // He-uniform, whatever the net's own init (its head starts near zero)
                let d = var.dims();
                let b = (6.0 / (d[1] * d[2] * d[3]) as f32).sqrt();
                (-b, b)
            } else if name.ends_with("bn.weight") {
                (0.5, 1.5)
            } else if name.ends_with("bias") {
                (-0.2, 0.2)
            } else {
                continue;
            };
            var.set(&rand_tensor(&mut rng, var.dims(), lo, hi)?)?;
        }
    }
    let s = cfg.input;
    for _ in 0..3 {
        // offset inputs, so that the batch means are far from 0
        net.forward(&rand_tensor(&mut rng, &[train_batch, 4, s, s], -0.2, 1.0)?, true)?;
    }
    let p = net.fold()?;
    // the statistics moved: the folded biases are not just the batch norms' betas
    let mut moved = false;
    for (_, b) in p.weights.iter().flatten() {
        moved |= values(b)?.iter().any(|v| v.abs() > 0.25);
    }
    if !moved {
        bail!("folded biases all within the betas' range: the running statistics did not move");
    }
    Ok(p)
}

/// A small detector (input 32) for quick whole-network checks.
pub fn tiny() -> DetectorNetConfig {
    DetectorNetConfig { input: 32, stem: 4, widths: [8, 8, 16], keypoints: 17, head: 20, heat_stride: 2 }
}

/// The folded network of `cfg` (random, `seed`) on the device at `batch` against
/// Program::forward (max abs diff of the heatmaps), forward alone against forward_decoded,
/// and the GPU decode against the CPU decode of the GPU's maps. Also returns the network.
pub fn network(ctx: &Arc<GpuContext>, cfg: &DetectorNetConfig, batch: usize, seed: u64, train_batch: usize) -> Result<(Check, GpuDetector, Program)> {
    let mut c = Check::new(&format!("detector network input {} stem {} batch {batch}", cfg.input, cfg.stem));
    let program = random_program(cfg, seed, train_batch)?;
    let gpu = GpuDetector::new(ctx.clone(), &program)?;
    let mut rng = StdRng::seed_from_u64(seed + 100);
    let s = cfg.input;
    let x = rand_vec(&mut rng, batch * 4 * s * s, -0.5, 0.5);
    let want = values(&program.forward(&tensor(&x, &[batch, 4, s, s])?)?)?;
    let (got, dec) = gpu.forward_decoded(&x, batch)?;
    let (k, n) = (cfg.keypoints, cfg.heat_size());
    if got.len() != batch * (k + 1) * n * n || dec.len() != batch * k {
        bail!("{} heatmap values and {} peaks, expected {} and {}", got.len(), dec.len(), batch * (k + 1) * n * n, batch * k);
    }
    let scale = want.iter().fold(0f32, |m, v| m.max(v.abs()));
    if scale <= 0.05 {
        bail!("reference output is degenerate (max |out| {scale})");
    }
    c.case("heatmaps", max_abs(&got, &want), 1e-3);
    c.require("forward = forward_decoded's maps", gpu.forward(&x, batch)? == got, || "the two forwards differ".into());
    let (mut pos, mut conf) = (0f64, 0f64);
    for b in 0..batch {
        for kp in 0..k {
            let pk = decode(&got[(b * (k + 1) + kp) * n * n..][..n * n], n);
            let d = dec[b * k + kp];
            pos = pos.max((d[0] as f64 - pk.p.x).abs()).max((d[1] as f64 - pk.p.y).abs());
            conf = conf.max((d[2] - pk.confidence).abs() as f64);
        }
    }
    c.case("decode position", pos, 1e-5);
    c.case("decode confidence", conf, 1e-6);
    Ok((c, gpu, program))
}
