//! Kernel benchmarks on whichever adapter `GpuContext::new` picks (WGPU_BACKEND,
//! WGPU_ADAPTER_NAME): the matmul's GFLOP/s with the adapter's default kernel (tiled on
//! GPUs, vec4 on CPU adapters; `ROBOKEYGEN_MATMUL=tiled|regs|vec4` forces one; criterion's
//! "elem/s" is FLOP/s here) at a few sizes, and the whole sampler at K = 10 (elem/s =
//! frames per second). `ROBOKEYGEN_BENCH_FRAMES=1,16,256` sets the sampler's batch sizes
//! (default 1, since lavapipe is slow), `ROBOKEYGEN_BENCH_ARCH=paper` the paper's network.
//!
//! cargo bench --bench kernels

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use robokeygen::diffusion::{DdimConfig, VpSchedule};
use robokeygen::gpu::kernels::{linear_op, Act, LinearArgs, StepTable};
use robokeygen::gpu::{context_or_skip, GpuContext, GpuSampler, GpuScoreNet};
use robokeygen::nn::score::{ScoreNet, ScoreNetConfig};
use std::sync::Arc;
use std::time::Duration;

fn run_once(ctx: &GpuContext, op: &robokeygen::gpu::kernels::Op, steps: &StepTable) {
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    {
        let mut pass = enc.begin_compute_pass(&Default::default());
        op.record(&mut pass, steps, 0);
    }
    ctx.submit_wait(enc, "bench").unwrap();
}

fn matmul(c: &mut Criterion) {
    let Some(ctx) = context_or_skip("bench kernels").unwrap() else { return };
    eprintln!("device: {}", ctx.describe());
    let mut g = c.benchmark_group("matmul");
    g.sample_size(10).warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(5));
    for &(m, n, k) in &[(256usize, 256usize, 256usize), (1024, 1024, 1024), (2560, 512, 512), (2560, 1024, 1024)] {
        let x = ctx.upload(&vec![0.5f32; m * k], "x").unwrap();
        let w = ctx.upload(&vec![0.25f32; n * k], "w").unwrap();
        let b = ctx.upload(&vec![0.0f32; n], "b").unwrap();
        let y = ctx.storage(m * n, "y").unwrap();
        let op = linear_op(&ctx, "bench", &LinearArgs { x: &x, w: &w, bias: Some(&b), add1: None, add2: None, y: &y, m, n, k, act: Act::None }).unwrap();
        let steps = StepTable::new(&ctx, 1);
        g.throughput(Throughput::Elements((2 * m * n * k) as u64));
        g.bench_function(format!("{m}x{n}x{k}"), |bch| bch.iter(|| run_once(&ctx, &op, &steps)));
    }
    g.finish();
}

fn sampler(c: &mut Criterion) {
    let Some(ctx) = context_or_skip("bench kernels").unwrap() else { return };
    let ctx = Arc::new(ctx);
    let paper = std::env::var("ROBOKEYGEN_BENCH_ARCH").is_ok_and(|a| a == "paper");
    // the shipped network's size (train-lift's defaults) or the paper's
    let cfg = if paper { ScoreNetConfig::paper(17) } else { ScoreNetConfig { points: 17, hidden: 512, time_dim: 128, blocks: 2, groups: 32, dropout: 0.0 } };
    let vm = candle_nn::VarMap::new();
    ScoreNet::new(&cfg, candle_nn::VarBuilder::from_varmap(&vm, candle_core::DType::F32, &candle_core::Device::Cpu)).unwrap();
    let net = GpuScoreNet::from_varmap(ctx.clone(), &cfg, &vm).unwrap();
    let s = GpuSampler::new(net, [0.0, 0.0, 2.0], [0.2, 0.2, 0.6]);
    let frames: Vec<usize> = std::env::var("ROBOKEYGEN_BENCH_FRAMES").ok().map(|v| v.split(',').filter_map(|x| x.trim().parse().ok()).collect()).unwrap_or_else(|| vec![1]);
    let mut g = c.benchmark_group(if paper { "sampler_paper_k10_20steps" } else { "sampler_k10_20steps" });
    g.sample_size(10).warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(5));
    let dc = DdimConfig { steps: 20, eta: 1.0, k: 10, t_start: 1.0, seed: 0 };
    for f in frames {
        let cond = vec![0.1f32; f * 3 * cfg.points];
        let ids: Vec<u64> = (0..f as u64).collect();
        let gflop = 2.0 * cfg.macs() as f64 * (f * dc.k * dc.steps) as f64 / 1e9;
        eprintln!("sampler: {f} frames = {gflop:.2} GFLOP per run");
        g.throughput(Throughput::Elements(f as u64));
        g.bench_function(format!("frames{f}"), |b| b.iter(|| s.sample(&cond, &ids, None, &dc, &VpSchedule::default()).unwrap()));
    }
    g.finish();
}

criterion_group!(benches, matmul, sampler);
criterion_main!(benches);
