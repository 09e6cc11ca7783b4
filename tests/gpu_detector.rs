//! The keypoint detector on the device (gpu::detector, shaders/conv.wgsl) against its
//! references: each kernel against candle or detect::heatmap::decode at awkward sizes, and
//! the whole folded network against Program::forward (a tiny config at batch 3, the
//! shipped compact config at batch 1). Runs on lavapipe in CI; skips when no adapter
//! exists unless ROBOKEYGEN_REQUIRE_GPU=1. `cargo test --release --test gpu_detector --
//! --ignored --nocapture` prints the forward's crops/s (ROBOKEYGEN_SPEED_BATCHES=1,16,
//! ROBOKEYGEN_SPEED_PIXELS=1).

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use glam::DVec2;
use naga::valid::{Capabilities, ValidationFlags, Validator};
use rand::{rngs::StdRng, Rng, SeedableRng};
use robokeygen::detect::heatmap::{decode, draw_gaussian};
use robokeygen::gpu::detector::{ConvKernels, SLOTS};
use robokeygen::gpu::pipelines::Slot;
use robokeygen::gpu::{shaders, GpuContext, GpuDetector};
use robokeygen::nn::detector::{ConvStep, DetectorNet, DetectorNetConfig, Program, Step};
use std::sync::{Arc, OnceLock};

fn ctx() -> Option<Arc<GpuContext>> {
    static CTX: OnceLock<Option<Arc<GpuContext>>> = OnceLock::new();
    CTX.get_or_init(|| robokeygen::gpu::context_or_skip("gpu_detector").unwrap().map(Arc::new)).clone()
}

fn kernels() -> Option<&'static ConvKernels> {
    static K: OnceLock<Option<ConvKernels>> = OnceLock::new();
    K.get_or_init(|| ctx().map(|c| ConvKernels::new(c).unwrap())).as_ref()
}

fn rand_vec(rng: &mut StdRng, n: usize, lo: f32, hi: f32) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(lo..hi)).collect()
}

fn tensor(v: &[f32], shape: &[usize]) -> Tensor {
    Tensor::from_vec(v.to_vec(), shape, &Device::Cpu).unwrap()
}

fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1().unwrap()
}

/// max |a - b| / max |b|
fn rel_diff(got: &[f32], want: &[f32]) -> f32 {
    assert_eq!(got.len(), want.len());
    let scale = want.iter().fold(0f32, |m, v| m.max(v.abs()));
    assert!(scale > 0.1, "reference output is degenerate (max |out| {scale})");
    max_abs(got, want) / scale
}

fn max_abs(got: &[f32], want: &[f32]) -> f32 {
    assert_eq!(got.len(), want.len());
    got.iter().zip(want).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max)
}

fn conv_step(cin: usize, cout: usize, size_in: usize, k: usize, stride: usize, relu: bool, residual: bool) -> ConvStep {
    ConvStep { name: format!("test {cin}->{cout} {size_in} k{k} s{stride}"), input: 0, output: 1, cin, cout, k, stride, size_in, relu, residual: residual.then_some(2) }
}

#[test]
fn conv_shader_bindings_match_the_layout() {
    let src = shaders::source("conv.wgsl").unwrap();
    let module = naga::front::wgsl::parse_str(&src).unwrap_or_else(|e| panic!("shaders/conv.wgsl: {}", e.emit_to_string(&src)));
    Validator::new(ValidationFlags::all(), Capabilities::empty()).validate(&module).unwrap();
    let mut seen = [false; 6];
    for (_, var) in module.global_variables.iter() {
        let Some(b) = &var.binding else { continue };
        assert_eq!(b.group, 0, "conv.wgsl: {:?} in group {}", var.name, b.group);
        let i = b.binding as usize;
        assert!(i < SLOTS.len(), "conv.wgsl: binding {i} is not in the layout");
        let slot = match var.space {
            naga::AddressSpace::Uniform => Slot::Uniform,
            naga::AddressSpace::Storage { access } if access.contains(naga::StorageAccess::STORE) => Slot::ReadWrite,
            naga::AddressSpace::Storage { .. } => Slot::Read,
            other => panic!("conv.wgsl: binding {i} in {other:?}"),
        };
        assert_eq!(slot, SLOTS[i], "conv.wgsl: binding {i} ({:?})", var.name);
        seen[i] = true;
    }
    assert!(seen.iter().all(|&s| s), "conv.wgsl declares bindings {seen:?} of the 6 in the layout");
    let entries: Vec<&str> = module.entry_points.iter().map(|e| e.name.as_str()).collect();
    for e in ["conv2d", "upsample2_add", "heat_decode"] {
        assert!(entries.contains(&e), "conv.wgsl: no entry point {e:?} in {entries:?}");
    }
}

#[test]
fn conv_matches_candle_at_awkward_sizes() {
    let Some(k) = kernels() else { return };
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
        let c = conv_step(cin, cout, n, ks, stride, relu, res);
        let m = c.size_out();
        let x = rand_vec(&mut rng, batch * cin * n * n, -1.0, 1.0);
        let w = rand_vec(&mut rng, cout * cin * ks * ks, -0.5, 0.5);
        let b = rand_vec(&mut rng, cout, -0.5, 0.5);
        let r = rand_vec(&mut rng, batch * cout * m * m, -1.0, 1.0);
        let mut want = tensor(&x, &[batch, cin, n, n]).conv2d(&tensor(&w, &[cout, cin, ks, ks]), ks / 2, stride, 1, 1).unwrap().broadcast_add(&tensor(&b, &[1, cout, 1, 1])).unwrap();
        assert_eq!(want.dims(), [batch, cout, m, m]);
        if res {
            want = (want + tensor(&r, &[batch, cout, m, m])).unwrap();
        }
        if relu {
            want = want.relu().unwrap();
        }
        let want = values(&want);
        for px in [None, Some(8), Some(16)] {
            let got = k.conv2d(&c, &w, &b, &x, res.then_some(&r[..]), batch, px).unwrap();
            let e = rel_diff(&got, &want);
            assert!(e <= 1e-4, "{}: relu {relu}, residual {res}, batch {batch}, pixels {px:?}: max abs diff / max |out| = {e}", c.name);
        }
    }
}

#[test]
fn conv_rejects_bad_arguments() {
    let Some(k) = kernels() else { return };
    let c = conv_step(2, 3, 5, 3, 1, false, false);
    let (w, b, x) = (vec![0.1; 3 * 2 * 9], vec![0.0; 3], vec![1.0; 2 * 25]);
    let e = k.conv2d(&c, &w, &b, &x[1..], None, 1, None).unwrap_err().to_string();
    assert!(e.contains("x") && e.contains("expected 50"), "{e}");
    let e = k.conv2d(&c, &w[1..], &b, &x, None, 1, None).unwrap_err().to_string();
    assert!(e.contains("weight"), "{e}");
    let mut wn = w.clone();
    wn[4] = f32::NAN;
    let e = k.conv2d(&c, &wn, &b, &x, None, 1, None).unwrap_err().to_string();
    assert!(e.contains("finite"), "{e}");
    let e = k.conv2d(&conv_step(2, 3, 5, 5, 1, false, false), &vec![0.0; 150], &b, &x, None, 1, None).unwrap_err().to_string();
    assert!(e.contains("kernel side 5"), "{e}");
    let e = k.conv2d(&c, &w, &b, &x, None, 1, Some(4)).unwrap_err().to_string();
    assert!(e.contains("8 or 16"), "{e}");
}

#[test]
fn upsample_add_matches_candle() {
    let Some(k) = kernels() else { return };
    let mut rng = StdRng::seed_from_u64(2);
    for &(batch, ch, n) in &[(2, 5, 7), (1, 1, 1), (3, 24, 8)] {
        let x = rand_vec(&mut rng, batch * ch * n * n, -1.0, 1.0);
        let s = rand_vec(&mut rng, batch * ch * 4 * n * n, -1.0, 1.0);
        let want = tensor(&x, &[batch, ch, n, n]).upsample_nearest2d(2 * n, 2 * n).unwrap().add(&tensor(&s, &[batch, ch, 2 * n, 2 * n])).unwrap();
        let got = k.upsample2_add(&x, &s, batch, ch, n).unwrap();
        let e = max_abs(&got, &values(&want));
        assert!(e <= 1e-6, "upsample {batch}x{ch}x{n}: max abs diff {e}");
    }
}

/// The GPU decode of every (b, k < keypoints) map of heat (B, channels, n, n) against
/// detect::heatmap::decode.
fn check_decode(k: &ConvKernels, heat: &[f32], batch: usize, channels: usize, keypoints: usize, n: usize, what: &str) {
    let got = k.decode(heat, batch, channels, keypoints, n).unwrap();
    assert_eq!(got.len(), batch * keypoints);
    for b in 0..batch {
        for kp in 0..keypoints {
            let map = &heat[(b * channels + kp) * n * n..][..n * n];
            let want = decode(map, n);
            let g = got[b * keypoints + kp];
            let (ex, ey) = ((g[0] as f64 - want.p.x).abs(), (g[1] as f64 - want.p.y).abs());
            assert!(ex <= 1e-5 && ey <= 1e-5, "{what}: map ({b}, {kp}): gpu ({}, {}), cpu ({}, {})", g[0], g[1], want.p.x, want.p.y);
            assert!((g[2] - want.confidence).abs() <= 1e-6, "{what}: map ({b}, {kp}): confidence {} vs {}", g[2], want.confidence);
        }
    }
}

#[test]
fn decode_matches_the_cpu_decode() {
    let Some(k) = kernels() else { return };
    let mut rng = StdRng::seed_from_u64(3);
    // random maps, some with negative values and values above 1
    for &(batch, channels, keypoints, n) in &[(3, 6, 5, 13), (2, 18, 17, 64), (1, 2, 2, 1), (1, 3, 3, 2)] {
        let heat = rand_vec(&mut rng, batch * channels * n * n, -0.2, 1.3);
        check_decode(k, &heat, batch, channels, keypoints, n, "random");
    }
    // few distinct values: ties everywhere, the first maximum must win; flat neighbours
    let (batch, channels, n) = (2, 9, 16);
    let heat: Vec<f32> = (0..batch * channels * n * n).map(|_| rng.random_range(0..4) as f32 / 4.0).collect();
    check_decode(k, &heat, batch, channels, channels, n, "quantised");
    // nearly flat peaks: curvatures of ~1e-4 in the log heat
    let (batch, channels, n) = (2, 12, 24);
    let heat: Vec<f32> = (0..batch * channels * n * n).map(|_| 0.5 + rng.random_range(0.0..1e-4)).collect();
    check_decode(k, &heat, batch, channels, channels, n, "flat");
    let mut heat = vec![0f32; channels * n * n];
    for (i, m) in heat.chunks_exact_mut(n * n).enumerate() {
        draw_gaussian(m, n, DVec2::new(3.0 + 1.7 * i as f64, 20.0 - 1.3 * i as f64), 30.0 + 10.0 * i as f64);
    }
    check_decode(k, &heat, 1, channels, channels, n, "wide gaussian");
    // all zero (every map ties at 0) and all below the log clamp
    check_decode(k, &vec![0.0; 2 * 3 * 9 * 9], 2, 3, 3, 9, "zeros");
    check_decode(k, &vec![1e-8; 3 * 9 * 9], 1, 3, 3, 9, "tiny");
}

#[test]
fn decode_matches_on_gaussian_peaks_and_borders() {
    let Some(k) = kernels() else { return };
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
    check_decode(k, &heat, 1, centres.len(), centres.len(), n, "gaussian");
    // the same peaks scaled and with a little noise, as a network's output looks
    let noisy: Vec<f32> = heat.iter().map(|v| 0.8 * v + rng.random_range(-0.01..0.01)).collect();
    check_decode(k, &noisy, 4, 8, 7, n, "noisy gaussian");
}

fn rand_tensor(rng: &mut StdRng, shape: &[usize], lo: f32, hi: f32) -> Tensor {
    tensor(&rand_vec(rng, shape.iter().product(), lo, hi), shape)
}

/// A DetectorNet of `cfg` with random weights, batch-norm affines and running statistics
/// (moved by training-mode forwards), folded.
fn random_program(cfg: &DetectorNetConfig, seed: u64, train_batch: usize) -> Program {
    let mut rng = StdRng::seed_from_u64(seed);
    let vm = VarMap::new();
    let net = DetectorNet::new(cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
    {
        let data = vm.data().lock().unwrap();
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
            var.set(&rand_tensor(&mut rng, var.dims(), lo, hi)).unwrap();
        }
    }
    let s = cfg.input;
    for _ in 0..3 {
        // offset inputs, so that the batch means are far from 0
        net.forward(&rand_tensor(&mut rng, &[train_batch, 4, s, s], -0.2, 1.0), true).unwrap();
    }
    let p = net.fold().unwrap();
    // the statistics moved: the folded biases are not just the batch norms' betas
    let moved = p.weights.iter().flatten().any(|(_, b)| values(b).iter().any(|v| v.abs() > 0.25));
    assert!(moved, "folded biases all within the betas' range: running statistics did not move");
    p
}

fn compare_network(cfg: &DetectorNetConfig, batch: usize, seed: u64, train_batch: usize) -> (GpuDetector, Program) {
    let ctx = ctx().unwrap();
    let program = random_program(cfg, seed, train_batch);
    let gpu = GpuDetector::new(ctx, &program).unwrap();
    let mut rng = StdRng::seed_from_u64(seed + 100);
    let s = cfg.input;
    let x = rand_vec(&mut rng, batch * 4 * s * s, -0.5, 0.5);
    let want = values(&program.forward(&tensor(&x, &[batch, 4, s, s])).unwrap());
    let (got, dec) = gpu.forward_decoded(&x, batch).unwrap();
    let (k, n) = (cfg.keypoints, cfg.heat_size());
    assert_eq!(got.len(), batch * (k + 1) * n * n);
    let scale = want.iter().fold(0f32, |m, v| m.max(v.abs()));
    assert!(scale > 0.05, "reference output is degenerate (max |out| {scale})");
    let e = max_abs(&got, &want);
    eprintln!("{cfg:?} batch {batch}: max |out| {scale:.3}, max abs diff {e:.2e}");
    assert!(e <= 1e-3, "{cfg:?} batch {batch}: max abs diff {e}");
    // forward alone gives the same maps; the decode is the CPU decode of those maps
    assert_eq!(gpu.forward(&x, batch).unwrap(), got);
    assert_eq!(dec.len(), batch * k);
    for b in 0..batch {
        for kp in 0..k {
            let pk = decode(&got[(b * (k + 1) + kp) * n * n..][..n * n], n);
            let d = dec[b * k + kp];
            assert!((d[0] as f64 - pk.p.x).abs() <= 1e-5 && (d[1] as f64 - pk.p.y).abs() <= 1e-5 && (d[2] - pk.confidence).abs() <= 1e-6, "map ({b}, {kp}): {d:?} vs {pk:?}");
        }
    }
    (gpu, program)
}

fn tiny() -> DetectorNetConfig {
    DetectorNetConfig { input: 32, stem: 4, widths: [8, 8, 16], keypoints: 17, head: 20 }
}

#[test]
fn tiny_network_matches_program_forward_and_reuses_plans() {
    if ctx().is_none() {
        return;
    }
    let cfg = tiny();
    let (gpu, program) = compare_network(&cfg, 3, 5, 4);
    // a second batch size, then the first again: plans are per batch size and reused
    let mut rng = StdRng::seed_from_u64(6);
    let s = cfg.input;
    let (xa, xb) = (rand_vec(&mut rng, 3 * 4 * s * s, -0.5, 0.5), rand_vec(&mut rng, 4 * s * s, -0.5, 0.5));
    let first = gpu.forward(&xa, 3).unwrap();
    let one = gpu.forward(&xb, 1).unwrap();
    let want = values(&program.forward(&tensor(&xb, &[1, 4, s, s])).unwrap());
    assert!(max_abs(&one, &want) <= 1e-3);
    assert_eq!(gpu.forward(&xa, 3).unwrap(), first);
    // batch b of a batched run is the same crop run alone
    let alone = gpu.forward(&xa[2 * 4 * s * s..], 1).unwrap();
    let per = first.len() / 3;
    assert!(max_abs(&alone, &first[2 * per..]) <= 1e-5);
    assert!(gpu.forward(&[], 0).unwrap().is_empty());
    assert!(!gpu.describe().is_empty());
}

#[test]
fn compact_network_matches_program_forward() {
    if ctx().is_none() {
        return;
    }
    compare_network(&DetectorNetConfig::compact(17), 1, 7, 2);
}

#[test]
fn bad_inputs_and_programs_are_errors() {
    let Some(ctx) = ctx() else { return };
    let cfg = tiny();
    let program = random_program(&cfg, 8, 2);
    let gpu = GpuDetector::new(ctx.clone(), &program).unwrap();
    let e = gpu.forward(&vec![0.0; 4 * 32 * 32 - 1], 1).unwrap_err().to_string();
    assert!(e.contains("input has 4095 values, expected 4096"), "{e}");
    let e = gpu.forward_decoded(&vec![0.0; 4 * 32 * 32], 2).unwrap_err().to_string();
    assert!(e.contains("expected 8192"), "{e}");

    // a non-finite weight names its step
    let mut bad = program.clone();
    let (w, b) = bad.weights[2].clone().unwrap();
    let mut wv = values(&w);
    wv[1] = f32::INFINITY;
    bad.weights[2] = Some((tensor(&wv, w.dims()), b.clone()));
    let e = GpuDetector::new(ctx.clone(), &bad).err().unwrap().to_string();
    assert!(e.contains("step 2 (stage1.block.a)") && e.contains("finite"), "{e}");
    // a weight of the wrong shape
    let mut bad = program.clone();
    bad.weights[0] = Some((Tensor::zeros((4, 4, 1, 1), DType::F32, &Device::Cpu).unwrap(), Tensor::zeros(4, DType::F32, &Device::Cpu).unwrap()));
    let e = GpuDetector::new(ctx.clone(), &bad).err().unwrap().to_string();
    assert!(e.contains("step 0 (stem)") && e.contains("weight shape"), "{e}");
    // steps that do not chain
    let mut bad = program.clone();
    if let Step::Conv(c) = &mut bad.steps[1] {
        c.input = 5;
    }
    let e = GpuDetector::new(ctx.clone(), &bad).err().unwrap().to_string();
    assert!(e.contains("step 1 (stage1.down)") && e.contains("buffer 5"), "{e}");
    let mut bad = program;
    bad.weights.pop();
    assert!(GpuDetector::new(ctx, &bad).is_err());
}

#[test]
#[ignore]
fn detector_forward_speed() {
    let Some(ctx) = ctx() else { return };
    let cfg = DetectorNetConfig::compact(17);
    let program = random_program(&cfg, 9, 2);
    let mut gpu = GpuDetector::new(ctx, &program).unwrap();
    eprintln!("device: {}; compact(17): {:.3} GFLOP per crop", gpu.describe(), cfg.flops() as f64 / 1e9);
    let mut rng = StdRng::seed_from_u64(10);
    let s = cfg.input;
    // ROBOKEYGEN_SPEED_BATCHES=1,16 (the default); ROBOKEYGEN_SPEED_PIXELS=1 also times
    // every conv at 8 and at 16 pixels per invocation, interleaved with the default
    let batches: Vec<usize> = std::env::var("ROBOKEYGEN_SPEED_BATCHES").ok().map(|v| v.split(',').filter_map(|b| b.trim().parse().ok()).collect()).unwrap_or_else(|| vec![1, 16]);
    let variants: Vec<Option<usize>> = if std::env::var("ROBOKEYGEN_SPEED_PIXELS").is_ok_and(|v| v == "1") { vec![None, Some(8), Some(16)] } else { vec![None] };
    for batch in batches {
        let x = rand_vec(&mut rng, batch * 4 * s * s, -0.5, 0.5);
        let reps = if batch == 1 { 10 } else { 2 };
        let mut times = vec![Vec::new(); variants.len()];
        for _round in 0..3 {
            for (v, px) in variants.iter().enumerate() {
                gpu.set_pixels(*px).unwrap();
                gpu.forward(&x, batch).unwrap();
                let t = std::time::Instant::now();
                for _ in 0..reps {
                    gpu.forward(&x, batch).unwrap();
                }
                times[v].push(t.elapsed().as_secs_f64() / reps as f64);
            }
        }
        for (v, px) in variants.iter().enumerate() {
            times[v].sort_by(f64::total_cmp);
            let dt = times[v][1];
            let crops = batch as f64 / dt;
            let name = px.map_or("default".to_string(), |p| format!("{p} px"));
            eprintln!("compact(17) batch {batch}, {name}: {:.1} ms per forward (median of 3), {crops:.1} crops/s, {:.2} GFLOP/s", dt * 1e3, crops * cfg.flops() as f64 / 1e9);
        }
        gpu.set_pixels(None).unwrap();
        let t = std::time::Instant::now();
        for _ in 0..reps {
            gpu.forward_decoded(&x, batch).unwrap();
        }
        eprintln!("  forward_decoded: {:.1} crops/s", (batch * reps) as f64 / t.elapsed().as_secs_f64());
    }
}
