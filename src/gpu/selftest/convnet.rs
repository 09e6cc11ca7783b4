//! A pretrained-feature network on the device (gpu::convnet, shaders/convnet.wgsl) against
//! the CPU forward of nn/convnet.rs: every layer type at random weights on a non-square
//! input at batch 2, and the converted MoveNet features (weights/movenet).

use super::{max_abs, rand_vec, Check, Size};
use crate::gpu::{GpuContext, GpuConvNet};
use crate::nn::convnet::{ConvNet, ConvNetConfig, Nhwc};
use anyhow::Result;
use rand::{rngs::StdRng, SeedableRng};
use std::collections::HashMap;
use std::sync::Arc;

/// `net` on `x`, GPU against CPU, as one case: max |difference| within `rel` of the
/// output's RMS (f32 sums in another order).
fn compare(c: &mut Check, ctx: &Arc<GpuContext>, net: &ConvNet, x: Nhwc, what: &str, rel: f64) -> Result<()> {
    let gpu = GpuConvNet::new(ctx.clone(), net)?.forward(&x)?;
    let cpu = net.forward(x);
    c.require(format!("{what}: shape"), (gpu.n, gpu.h, gpu.w, gpu.c) == (cpu.n, cpu.h, cpu.w, cpu.c), || format!("{:?} against {:?}", (gpu.n, gpu.h, gpu.w, gpu.c), (cpu.n, cpu.h, cpu.w, cpu.c)));
    let rms = (cpu.data.iter().map(|v| (*v as f64).powi(2)).sum::<f64>() / cpu.data.len().max(1) as f64).sqrt();
    c.case(what, max_abs(&gpu.data, &cpu.data), rel * rms.max(1e-3));
    Ok(())
}

/// The example graph (every layer type) with random weights.
pub fn example_net(seed: u64) -> Result<ConvNet> {
    let cfg = ConvNetConfig::example();
    let pass = crate::train::backprop::convnet::ConvNetBackprop::new(&cfg);
    let mut rng = StdRng::seed_from_u64(seed);
    let flat = rand_vec(&mut rng, pass.layout.len(), -0.5, 0.5);
    let weights: HashMap<String, Vec<f32>> = pass.layout.tensors(&flat)?.into_iter().map(|(k, t)| Ok((k, t.flatten_all()?.to_vec1::<f32>()?))).collect::<Result<_>>()?;
    ConvNet::new(cfg, weights, "the example network")
}

pub fn all(ctx: &Arc<GpuContext>, size: Size) -> Result<Vec<Check>> {
    let mut c = Check::new("convnet: example graph");
    let net = example_net(7)?;
    let mut rng = StdRng::seed_from_u64(8);
    for (n, h, w) in [(2, 12, 8), (1, 4, 4)] {
        let x = Nhwc { n, h, w, c: 3, data: rand_vec(&mut rng, n * h * w * 3, -1.0, 1.0) };
        compare(&mut c, ctx, &net, x, &format!("batch {n} at {h}x{w}"), 1e-5)?;
    }
    let mut m = Check::new("convnet: MoveNet features");
    let movenet = ConvNet::load(&crate::util::data_root().join("weights/movenet"), "movenet-lightning-features")?;
    let sizes: &[(usize, usize)] = if size == Size::Full { &[(1, 64), (2, 128)] } else { &[(1, 64)] };
    for &(n, s) in sizes {
        let mut img = Vec::new();
        for _ in 0..n {
            img.extend(crate::nn::convnet::reference_image(s));
        }
        let x = Nhwc { n, h: s, w: s, c: 3, data: img.iter().enumerate().map(|(i, &p)| p as f32 * movenet.cfg.input.scale[i % 3] + movenet.cfg.input.offset[i % 3]).collect() };
        compare(&mut m, ctx, &movenet, x, &format!("batch {n} at {s}x{s}"), 1e-4)?;
    }
    Ok(vec![c, m])
}
