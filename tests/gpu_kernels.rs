//! Every WGSL kernel against its candle (or plain Rust) reference on random inputs of
//! awkward sizes (not multiples of the 64 x 64 x 16 matmul tile). Runs on lavapipe in CI;
//! skips when no adapter exists unless ROBOKEYGEN_REQUIRE_GPU=1.

use candle_core::{Device, Module, Tensor};
use rand::{rngs::StdRng, Rng, SeedableRng};
use robokeygen::gpu::{kernels, Act, GpuContext, MatmulKernel};
use std::sync::OnceLock;

fn ctx() -> Option<&'static GpuContext> {
    static CTX: OnceLock<Option<GpuContext>> = OnceLock::new();
    CTX.get_or_init(|| robokeygen::gpu::context_or_skip("gpu_kernels").unwrap()).as_ref()
}

fn rand_vec(rng: &mut StdRng, n: usize, scale: f32) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-scale..scale)).collect()
}

/// max |a - b| / (1 + |b|)
fn max_rel(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs() / (1.0 + y.abs())).fold(0.0, f32::max)
}

fn candle_linear(x: &[f32], w: &[f32], b: Option<&[f32]>, m: usize, n: usize, k: usize) -> Tensor {
    let d = Device::Cpu;
    let w = Tensor::from_vec(w.to_vec(), (n, k), &d).unwrap();
    let b = b.map(|b| Tensor::from_vec(b.to_vec(), n, &d).unwrap());
    let lin = candle_nn::Linear::new(w, b);
    lin.forward(&Tensor::from_vec(x.to_vec(), (m, k), &d).unwrap()).unwrap()
}

#[test]
fn linear_matches_candle_at_awkward_sizes() {
    let Some(ctx) = ctx() else { return };
    let mut rng = StdRng::seed_from_u64(1);
    for &(m, n, k, bias, act) in &[(1, 1, 1, true, Act::None), (7, 13, 5, true, Act::None), (65, 70, 17, false, Act::None), (130, 51, 99, true, Act::Silu), (33, 129, 64, true, Act::Gelu), (200, 3, 300, true, Act::None), (70, 300, 132, true, Act::Gelu), (33, 129, 8, false, Act::Silu), (5, 1, 4, true, Act::None)] {
        let x = rand_vec(&mut rng, m * k, 1.0);
        let w = rand_vec(&mut rng, n * k, 0.5);
        let b = rand_vec(&mut rng, n, 0.5);
        let bo = bias.then_some(&b[..]);
        let r = candle_linear(&x, &w, bo, m, n, k);
        let r = match act {
            Act::None => r,
            Act::Silu => r.silu().unwrap(),
            Act::Gelu => r.gelu().unwrap(),
        };
        let want: Vec<f32> = r.flatten_all().unwrap().to_vec1().unwrap();
        // Vec4 runs where K % 4 == 0 (Regs otherwise)
        for kernel in MatmulKernel::ALL {
            let got = kernels::linear_with(ctx, kernel, &x, &w, bo, m, n, k, act).unwrap();
            let e = max_rel(&got, &want);
            assert!(e < 1e-5, "linear {kernel:?} {m}x{n}x{k} {act:?}: max rel err {e}");
        }
    }
}

#[test]
fn groupnorm_matches_groupnorm1d() {
    use candle_nn::{VarBuilder, VarMap};
    let Some(ctx) = ctx() else { return };
    let mut rng = StdRng::seed_from_u64(2);
    for &(rows, channels, groups, silu) in &[(1, 8, 1, false), (37, 96, 8, true), (5, 130, 13, false), (70, 64, 32, true)] {
        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, candle_core::DType::F32, &Device::Cpu);
        let gn = robokeygen::nn::layers::GroupNorm1d::new(groups, channels, vb.clone()).unwrap();
        let gamma = rand_vec(&mut rng, channels, 2.0);
        let beta = rand_vec(&mut rng, channels, 1.0);
        for (name, v) in [("weight", &gamma), ("bias", &beta)] {
            vm.data().lock().unwrap()[name].set(&Tensor::from_vec(v.clone(), channels, &Device::Cpu).unwrap()).unwrap();
        }
        // offsets and scales per row so that the mean matters
        let x: Vec<f32> = (0..rows * channels).map(|i| rng.random_range(-3.0f32..3.0) * (1 + i % 3) as f32 + (i / channels) as f32).collect();
        let mut r = gn.forward(&Tensor::from_vec(x.clone(), (rows, channels), &Device::Cpu).unwrap()).unwrap();
        if silu {
            r = r.silu().unwrap();
        }
        let want: Vec<f32> = r.flatten_all().unwrap().to_vec1().unwrap();
        let got = kernels::groupnorm(ctx, &x, &gamma, &beta, rows, channels, groups, silu).unwrap();
        let e = max_rel(&got, &want);
        assert!(e < 1e-5, "groupnorm {rows}x{channels}/{groups}: max rel err {e}");
    }
}

#[test]
fn silu_and_gelu_match_candle() {
    let Some(ctx) = ctx() else { return };
    let mut rng = StdRng::seed_from_u64(3);
    let mut x = rand_vec(&mut rng, 1001, 6.0);
    x.extend_from_slice(&[0.0, -0.0, 1e-6, -1e-6, 0.3, -0.62, 0.63, 20.0, -20.0, 60.0, -60.0, 100.0, -100.0, -90.0]);
    let t = Tensor::from_vec(x.clone(), x.len(), &Device::Cpu).unwrap();
    for (act, want) in [(Act::Silu, t.silu().unwrap()), (Act::Gelu, t.gelu().unwrap())] {
        let want: Vec<f32> = want.to_vec1().unwrap();
        let got = kernels::activation(ctx, &x, act).unwrap();
        let e = max_rel(&got, &want);
        assert!(e < 2e-6, "{act:?}: max rel err {e}");
        assert!(got.iter().all(|v| v.is_finite()), "{act:?}: non-finite output");
    }
}

#[test]
fn time_embedding_matches_reference() {
    let Some(ctx) = ctx() else { return };
    let mut rng = StdRng::seed_from_u64(4);
    let mut t: Vec<f32> = (0..37).map(|_| rng.random_range(0.0f32..1.0)).collect();
    t.extend_from_slice(&[0.0, 1.0, 1e-3, 0.5]);
    for dim in [2usize, 32, 46] {
        let want: Vec<f32> = robokeygen::nn::layers::time_embedding(&Tensor::from_vec(t.clone(), t.len(), &Device::Cpu).unwrap(), dim, &Device::Cpu)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let got = kernels::time_embedding(ctx, &t, dim).unwrap();
        // arguments reach 999 rad: one ulp of the argument is 6e-5 there, so compare
        // absolutely at the level of the reference's own rounding
        let e = got.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(e < 2e-6, "time embedding dim {dim}: max abs err {e}");
    }
}

#[test]
fn philox_words_are_bit_exact() {
    let Some(ctx) = ctx() else { return };
    for &(seed, stream, blocks) in &[(0u64, 0u64, 5usize), (7, 3, 1000), (0xDEAD_BEEF_0123_4567, u64::MAX - 5, 333), (1 << 40, 1024 * 99 + 20, 70)] {
        let got = kernels::philox_raw(ctx, seed, stream, blocks).unwrap();
        let key = [seed as u32, (seed >> 32) as u32];
        for b in 0..blocks {
            let want = robokeygen::diffusion::philox4x32([b as u32, 0, stream as u32, (stream >> 32) as u32], key);
            assert_eq!(&got[4 * b..4 * b + 4], &want, "seed {seed} stream {stream} block {b}");
        }
    }
    // Random123's known answer
    assert_eq!(kernels::philox_raw(ctx, 0, 0, 1).unwrap(), vec![0x6627e8d5, 0xe169c58d, 0xbc57ac4c, 0x9b00dbd8]);
}

#[test]
fn normals_match_noise_stream() {
    let Some(ctx) = ctx() else { return };
    let mut same = 0usize;
    let mut total = 0usize;
    let mut worst = 0f32;
    for &(seed, stream, n) in &[(0u64, 0u64, 4001usize), (7, 3 * 1024 + 5, 511), (u64::MAX, 12345678901, 1030)] {
        let want = robokeygen::diffusion::NoiseStream::new(seed, stream).fill(n);
        let got = kernels::normals(ctx, seed, stream, n).unwrap();
        assert_eq!(got.len(), n);
        for (a, b) in got.iter().zip(&want) {
            same += (a.to_bits() == b.to_bits()) as usize;
            worst = worst.max((a - b).abs());
        }
        total += n;
    }
    eprintln!("normals: {same} of {total} bit-identical to NoiseStream, max abs diff {worst:e}");
    // The Philox words and the uniforms are exact; log/sin/cos are the shader's own
    // (about 1 ulp, as libm's), so a few ulp of |z| < 6 is the bound, and most values
    // come out bit-identical (83% on lavapipe).
    assert!(worst < 3e-6, "max abs diff {worst}");
    assert!(same * 10 > total * 7, "only {same} of {total} bit-identical");
}

/// The reference update of diffusion::ddim_sample for one step, elementwise, with the
/// candle expression order: affine(x, m, 0) products, then sums.
fn ddim_ref(x: &[f32], eps: &[f32], frames: &[u64], seed: u64, e: &kernels::StepEntry) -> Vec<f32> {
    let per_frame = x.len() / frames.len();
    let mut z = Vec::new();
    for &f in frames {
        z.extend(robokeygen::diffusion::NoiseStream::new(seed, robokeygen::diffusion::stream_id(f, e.noise_step as usize)).fill(per_frame));
    }
    (0..x.len())
        .map(|i| {
            let x0 = (x[i] - eps[i] * e.m_eps) * e.inv_sqrt_ab;
            let mut v = x0 * e.sqrt_abn + eps[i] * e.c2;
            if e.use_noise != 0 {
                v += z[i] * e.c1;
            }
            v
        })
        .collect()
}

#[test]
fn ddim_update_matches_reference() {
    let Some(ctx) = ctx() else { return };
    let mut rng = StdRng::seed_from_u64(5);
    let sched = robokeygen::diffusion::VpSchedule::default();
    let frames = [3u64, 0, 1 << 33, 77];
    let per_frame = 3 * 51 + 2; // not a multiple of 4: the last Philox block is cut
    for (i, (t, tn, eta)) in [(1.0, 0.95, 1.0), (0.3, 0.0, 1.0), (0.5, 0.25, 0.0)].into_iter().enumerate() {
        let x = rand_vec(&mut rng, frames.len() * per_frame, 2.0);
        let eps = rand_vec(&mut rng, frames.len() * per_frame, 2.0);
        let e = kernels::step_entry(i * 3, sched.alpha_bar(t), sched.alpha_bar(tn), eta);
        let want = ddim_ref(&x, &eps, &frames, 42, &e);
        let got = kernels::ddim_update(ctx, &x, &eps, &frames, 42, &e).unwrap();
        let err = max_rel(&got, &want);
        assert!(err < 1e-5, "step t={t} -> {tn}, eta {eta}: max rel err {err}");
    }
}

#[test]
fn candidate_mean_and_spread_match_reference() {
    let Some(ctx) = ctx() else { return };
    let mut rng = StdRng::seed_from_u64(6);
    let (f, k, n) = (5, 7, 17);
    let (mean, std) = ([0.1, -0.2, 2.0], [0.2, 0.3, 0.6]);
    let x = rand_vec(&mut rng, f * k * 3 * n, 2.0);
    let (gm, gs) = kernels::reduce_candidates(ctx, &x, f, k, n, mean, std).unwrap();
    for fi in 0..f {
        let pts = |ki: usize, p: usize| -> [f64; 3] { std::array::from_fn(|a| x[(fi * k + ki) * 3 * n + 3 * p + a] as f64 * std[a] + mean[a]) };
        let m: Vec<[f64; 3]> = (0..n).map(|p| std::array::from_fn(|a| (0..k).map(|ki| pts(ki, p)[a]).sum::<f64>() / k as f64)).collect();
        for p in 0..n {
            for a in 0..3 {
                let d = (gm[fi * 3 * n + 3 * p + a] as f64 - m[p][a]).abs();
                assert!(d < 1e-5, "frame {fi} point {p} axis {a}: mean off by {d}");
            }
        }
        let s: f64 = (0..k).map(|ki| (0..n).map(|p| (0..3).map(|a| (pts(ki, p)[a] - m[p][a]).powi(2)).sum::<f64>().sqrt()).sum::<f64>() / n as f64).sum::<f64>() / k as f64;
        assert!((gs[fi] as f64 - s).abs() < 1e-5, "frame {fi}: spread {} vs {s}", gs[fi]);
    }
}

#[test]
fn device_loss_is_an_error_and_a_new_context_works() {
    if ctx().is_none() {
        return;
    }
    let lost = GpuContext::new().unwrap();
    lost.device.destroy();
    let e = kernels::linear(&lost, &[1.0], &[1.0], None, 1, 1, 1, Act::None).unwrap_err().to_string();
    assert!(e.contains("lost"), "{e}");
    eprintln!("device loss reads: {e}");
    assert!(lost.is_lost());
    let fresh = GpuContext::new().unwrap();
    assert_eq!(kernels::linear(&fresh, &[2.0], &[3.0], None, 1, 1, 1, Act::None).unwrap(), vec![6.0]);
}
