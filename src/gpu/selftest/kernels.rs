//! Every kernel of the score network and the sampler against its candle (or plain Rust)
//! reference, at sizes that are not multiples of the 64 x 64 x 16 matmul tile.

use super::{max_abs, max_rel, rand_vec, tensor, values, Check};
use crate::gpu::{kernels, Act, GpuContext, MatmulKernel};
use anyhow::Result;
use candle_core::{Device, Module, Tensor};
use rand::{rngs::StdRng, Rng, SeedableRng};

pub fn all(ctx: &GpuContext) -> Result<Vec<Check>> {
    Ok(vec![linear(ctx)?, groupnorm(ctx)?, activations(ctx)?, time_embedding(ctx)?, philox(ctx)?, normals(ctx)?, ddim_update(ctx)?, reduce_candidates(ctx)?])
}

fn candle_linear(x: &[f32], w: &[f32], b: Option<&[f32]>, m: usize, n: usize, k: usize) -> Result<Tensor> {
    let lin = candle_nn::Linear::new(tensor(w, &[n, k])?, b.map(|b| tensor(b, &[n])).transpose()?);
    Ok(lin.forward(&tensor(x, &[m, k])?)?)
}

/// linear (+ bias, + activation) with every matmul kernel; error max |a - b| / (1 + |b|).
pub fn linear(ctx: &GpuContext) -> Result<Check> {
    let mut c = Check::new("linear (every matmul kernel)");
    let mut rng = StdRng::seed_from_u64(1);
    for &(m, n, k, bias, act) in &[(1, 1, 1, true, Act::None), (7, 13, 5, true, Act::None), (65, 70, 17, false, Act::None), (130, 51, 99, true, Act::Silu), (33, 129, 64, true, Act::Gelu), (200, 3, 300, true, Act::None), (70, 300, 132, true, Act::Gelu), (33, 129, 8, false, Act::Silu), (5, 1, 4, true, Act::None), (97, 24, 16, true, Act::Relu6), (40, 33, 7, true, Act::Relu)] {
        let x = rand_vec(&mut rng, m * k, -1.0, 1.0);
        let w = rand_vec(&mut rng, n * k, -0.5, 0.5);
        let b = rand_vec(&mut rng, n, -0.5, 0.5);
        let bo = bias.then_some(&b[..]);
        let r = candle_linear(&x, &w, bo, m, n, k)?;
        let r = match act {
            Act::None => r,
            Act::Silu => r.silu()?,
            Act::Gelu => r.gelu()?,
            Act::Relu => r.relu()?,
            Act::Relu6 => r.clamp(0f32, 6f32)?,
        };
        let want = values(&r)?;
        // Vec4 runs where K % 4 == 0 (Regs otherwise)
        for kernel in MatmulKernel::ALL {
            let got = kernels::linear_with(ctx, kernel, &x, &w, bo, m, n, k, act)?;
            c.case(format!("{kernel:?} {m}x{n}x{k} {act:?}"), max_rel(&got, &want), 1e-5);
        }
    }
    Ok(c)
}

/// group norm (+ SiLU) against nn::layers::GroupNorm1d.
pub fn groupnorm(ctx: &GpuContext) -> Result<Check> {
    use candle_nn::{VarBuilder, VarMap};
    let mut c = Check::new("groupnorm");
    let mut rng = StdRng::seed_from_u64(2);
    for &(rows, channels, groups, silu) in &[(1, 8, 1, false), (37, 96, 8, true), (5, 130, 13, false), (70, 64, 32, true)] {
        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, candle_core::DType::F32, &Device::Cpu);
        let gn = crate::nn::layers::GroupNorm1d::new(groups, channels, vb)?;
        let gamma = rand_vec(&mut rng, channels, -2.0, 2.0);
        let beta = rand_vec(&mut rng, channels, -1.0, 1.0);
        for (name, v) in [("weight", &gamma), ("bias", &beta)] {
            vm.data().lock().expect("varmap lock")[name].set(&tensor(v, &[channels])?)?;
        }
        // offsets and scales per row so that the mean matters
        let x: Vec<f32> = (0..rows * channels).map(|i| rng.random_range(-3.0f32..3.0) * (1 + i % 3) as f32 + (i / channels) as f32).collect();
        let mut r = gn.forward(&tensor(&x, &[rows, channels])?)?;
        if silu {
            r = r.silu()?;
        }
        let got = kernels::groupnorm(ctx, &x, &gamma, &beta, rows, channels, groups, silu)?;
        c.case(format!("{rows}x{channels}/{groups} silu {silu}"), max_rel(&got, &values(&r)?), 1e-5);
    }
    Ok(c)
}

/// SiLU and GELU, with the extremes where naive formulas overflow.
pub fn activations(ctx: &GpuContext) -> Result<Check> {
    let mut c = Check::new("silu, gelu");
    let mut rng = StdRng::seed_from_u64(3);
    let mut x = rand_vec(&mut rng, 1001, -6.0, 6.0);
    x.extend_from_slice(&[0.0, -0.0, 1e-6, -1e-6, 0.3, -0.62, 0.63, 20.0, -20.0, 60.0, -60.0, 100.0, -100.0, -90.0]);
    let t = tensor(&x, &[x.len()])?;
    for (act, want) in [(Act::Silu, t.silu()?), (Act::Gelu, t.gelu()?)] {
        let got = kernels::activation(ctx, &x, act)?;
        c.case(format!("{act:?}"), max_rel(&got, &values(&want)?), 2e-6);
        c.require(format!("{act:?} finite"), got.iter().all(|v| v.is_finite()), || "non-finite output".into());
    }
    Ok(c)
}

/// The sinusoidal time embedding; absolute error, since its arguments reach 999 rad where
/// one ulp of the argument is 6e-5.
pub fn time_embedding(ctx: &GpuContext) -> Result<Check> {
    let mut c = Check::new("time embedding");
    let mut rng = StdRng::seed_from_u64(4);
    let mut t: Vec<f32> = (0..37).map(|_| rng.random_range(0.0f32..1.0)).collect();
    t.extend_from_slice(&[0.0, 1.0, 1e-3, 0.5]);
    for dim in [2usize, 32, 46] {
        let want = values(&crate::nn::layers::time_embedding(&tensor(&t, &[t.len()])?, dim, &Device::Cpu)?)?;
        let got = kernels::time_embedding(ctx, &t, dim)?;
        c.case(format!("dim {dim}"), max_abs(&got, &want), 2e-6);
    }
    Ok(c)
}

/// The Philox words, bit for bit (error: words that differ), and Random123's known answer.
pub fn philox(ctx: &GpuContext) -> Result<Check> {
    let mut c = Check::new("philox4x32 (bit-exact)");
    for &(seed, stream, blocks) in &[(0u64, 0u64, 5usize), (7, 3, 1000), (0xDEAD_BEEF_0123_4567, u64::MAX - 5, 333), (1 << 40, 1024 * 99 + 20, 70)] {
        let got = kernels::philox_raw(ctx, seed, stream, blocks)?;
        let key = [seed as u32, (seed >> 32) as u32];
        let want: Vec<u32> = (0..blocks).flat_map(|b| crate::diffusion::philox4x32([b as u32, 0, stream as u32, (stream >> 32) as u32], key)).collect();
        let differ = if got.len() == want.len() { got.iter().zip(&want).filter(|(a, b)| a != b).count() } else { want.len() };
        c.case(format!("seed {seed} stream {stream}, {blocks} blocks"), differ as f64, 0.0);
    }
    let known = kernels::philox_raw(ctx, 0, 0, 1)?;
    c.require("Random123 known answer", known == [0x6627e8d5, 0xe169c58d, 0xbc57ac4c, 0x9b00dbd8], || format!("got {known:x?}"));
    Ok(c)
}

/// The Gaussian noise against diffusion::NoiseStream: the Philox words and the uniforms are
/// exact, log/sin/cos are the shader's own (about 1 ulp, as libm's), so a few ulp of
/// |z| < 6 is the bound, and most values must come out bit-identical (83% on lavapipe).
pub fn normals(ctx: &GpuContext) -> Result<Check> {
    let mut c = Check::new("normals");
    let (mut same, mut total) = (0usize, 0usize);
    for &(seed, stream, n) in &[(0u64, 0u64, 4001usize), (7, 3 * 1024 + 5, 511), (u64::MAX, 12345678901, 1030)] {
        let want = crate::diffusion::NoiseStream::new(seed, stream).fill(n);
        let got = kernels::normals(ctx, seed, stream, n)?;
        c.case(format!("seed {seed} stream {stream}, {n} values"), max_abs(&got, &want), 3e-6);
        same += got.iter().zip(&want).filter(|(a, b)| a.to_bits() == b.to_bits()).count();
        total += n;
    }
    c.require("mostly bit-identical", same * 10 > total * 7, || format!("only {same} of {total} values bit-identical (expected over 70%)"));
    Ok(c)
}

/// The reference update of diffusion::ddim_sample for one step, elementwise, with the
/// candle expression order: affine(x, m, 0) products, then sums.
fn ddim_ref(x: &[f32], eps: &[f32], frames: &[u64], seed: u64, e: &kernels::StepEntry) -> Vec<f32> {
    let per_frame = x.len() / frames.len();
    let mut z = Vec::new();
    for &f in frames {
        z.extend(crate::diffusion::NoiseStream::new(seed, crate::diffusion::stream_id(f, e.noise_step as usize)).fill(per_frame));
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

/// One DDIM step (with and without noise) on frames whose last Philox block is cut.
pub fn ddim_update(ctx: &GpuContext) -> Result<Check> {
    let mut c = Check::new("ddim update");
    let mut rng = StdRng::seed_from_u64(5);
    let sched = crate::diffusion::VpSchedule::default();
    let frames = [3u64, 0, 1 << 33, 77];
    let per_frame = 3 * 51 + 2; // not a multiple of 4: the last Philox block is cut
    for (i, (t, tn, eta)) in [(1.0, 0.95, 1.0), (0.3, 0.0, 1.0), (0.5, 0.25, 0.0)].into_iter().enumerate() {
        let x = rand_vec(&mut rng, frames.len() * per_frame, -2.0, 2.0);
        let eps = rand_vec(&mut rng, frames.len() * per_frame, -2.0, 2.0);
        let e = kernels::step_entry(i * 3, sched.alpha_bar(t), sched.alpha_bar(tn), eta);
        let want = ddim_ref(&x, &eps, &frames, 42, &e);
        let got = kernels::ddim_update(ctx, &x, &eps, &frames, 42, &e)?;
        c.case(format!("t {t} -> {tn}, eta {eta}"), max_rel(&got, &want), 1e-5);
    }
    Ok(c)
}

/// The candidates' mean and spread (metres, de-normalised) against f64 sums.
pub fn reduce_candidates(ctx: &GpuContext) -> Result<Check> {
    let mut c = Check::new("candidate mean and spread");
    let mut rng = StdRng::seed_from_u64(6);
    let (f, k, n) = (5, 7, 17);
    let (mean, std) = ([0.1, -0.2, 2.0], [0.2, 0.3, 0.6]);
    let x = rand_vec(&mut rng, f * k * 3 * n, -2.0, 2.0);
    let (gm, gs) = kernels::reduce_candidates(ctx, &x, f, k, n, mean, std)?;
    for fi in 0..f {
        let pts = |ki: usize, p: usize| -> [f64; 3] { std::array::from_fn(|a| x[(fi * k + ki) * 3 * n + 3 * p + a] as f64 * std[a] + mean[a]) };
        let m: Vec<[f64; 3]> = (0..n).map(|p| std::array::from_fn(|a| (0..k).map(|ki| pts(ki, p)[a]).sum::<f64>() / k as f64)).collect();
        let mean_err = (0..n).flat_map(|p| (0..3).map(move |a| (p, a))).map(|(p, a)| (gm[fi * 3 * n + 3 * p + a] as f64 - m[p][a]).abs()).fold(0.0, f64::max);
        c.case(format!("frame {fi} mean"), mean_err, 1e-5);
        let s: f64 = (0..k).map(|ki| (0..n).map(|p| (0..3).map(|a| (pts(ki, p)[a] - m[p][a]).powi(2)).sum::<f64>().sqrt()).sum::<f64>() / n as f64).sum::<f64>() / k as f64;
        c.case(format!("frame {fi} spread"), (gs[fi] as f64 - s).abs(), 1e-5);
    }
    Ok(c)
}
