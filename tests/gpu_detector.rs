//! The keypoint detector on the device (gpu::detector, shaders/conv.wgsl) against its
//! references (robokeygen::gpu::selftest::detector, which `robokeygen selftest gpu` runs
//! too): each kernel against candle or detect::heatmap::decode at awkward sizes, and the
//! whole folded network against Program::forward (a tiny config at batch 3, the shipped
//! compact config at batch 1); plan reuse and bad arguments. Runs on lavapipe in CI; skips
//! when no adapter exists unless ROBOKEYGEN_REQUIRE_GPU=1. `cargo test --release --test
//! gpu_detector -- --ignored --nocapture` prints the forward's crops/s
//! (ROBOKEYGEN_SPEED_BATCHES=1,16, ROBOKEYGEN_SPEED_PIXELS=1).

use candle_core::{DType, Device, Tensor};
use rand::{rngs::StdRng, SeedableRng};
use robokeygen::gpu::detector::ConvKernels;
use robokeygen::gpu::selftest::detector::{self as checks, conv_step, random_program, tiny};
use robokeygen::gpu::selftest::{max_abs, rand_vec};
use robokeygen::gpu::{GpuContext, GpuDetector};
use robokeygen::nn::detector::{DetectorNetConfig, Step};
use std::sync::{Arc, OnceLock};

fn ctx() -> Option<Arc<GpuContext>> {
    static CTX: OnceLock<Option<Arc<GpuContext>>> = OnceLock::new();
    CTX.get_or_init(|| robokeygen::gpu::context_or_skip("gpu_detector").unwrap().map(Arc::new)).clone()
}

fn kernels() -> Option<&'static ConvKernels> {
    static K: OnceLock<Option<ConvKernels>> = OnceLock::new();
    K.get_or_init(|| ctx().map(|c| ConvKernels::new(c).unwrap())).as_ref()
}

fn tensor(v: &[f32], shape: &[usize]) -> Tensor {
    Tensor::from_vec(v.to_vec(), shape, &Device::Cpu).unwrap()
}

fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1().unwrap()
}

#[test]
fn conv_matches_candle_at_awkward_sizes() {
    let Some(k) = kernels() else { return };
    checks::conv(k).unwrap().assert_passed();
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
    checks::upsample_add(k).unwrap().assert_passed();
}

#[test]
fn decode_matches_the_cpu_decode() {
    let Some(k) = kernels() else { return };
    checks::decode_random(k).unwrap().assert_passed();
}

#[test]
fn decode_matches_on_gaussian_peaks_and_borders() {
    let Some(k) = kernels() else { return };
    checks::decode_gaussians(k).unwrap().assert_passed();
}

#[test]
fn tiny_network_matches_program_forward_and_reuses_plans() {
    let Some(ctx) = ctx() else { return };
    let cfg = tiny();
    let (c, gpu, program) = checks::network(&ctx, &cfg, 3, 5, 4).unwrap();
    eprintln!("{}", c.line());
    c.assert_passed();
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
    let Some(ctx) = ctx() else { return };
    let (c, _, _) = checks::network(&ctx, &DetectorNetConfig::compact(17), 1, 7, 2).unwrap();
    eprintln!("{}", c.line());
    c.assert_passed();
}

#[test]
fn bad_inputs_and_programs_are_errors() {
    let Some(ctx) = ctx() else { return };
    let cfg = tiny();
    let program = random_program(&cfg, 8, 2).unwrap();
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
    let program = random_program(&cfg, 9, 2).unwrap();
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
