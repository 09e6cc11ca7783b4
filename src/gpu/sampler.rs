//! DDIM over frames x K candidates on the device (diffusion::ddim_sample), recorded into
//! one command buffer per run: condition and time projections, the start noise, every
//! step's network and fused update, then the candidates' mean and spread; one read-back
//! at the end. Buffers and bind groups are made once per (frames, K, steps) and reused.

use super::device::{GpuContext, Readback};
use super::kernels::{ddim_ops, reduce_ops, step_entry, stream_bases, DdimOps, DdimParams, Op, RowMap, StepTable};
use super::score::{GpuScoreNet, NetPlan};
use crate::diffusion::{DdimConfig, VpSchedule};
use crate::nn::cond::COND_PER_POINT;
use crate::nn::score::LiftConfig;
use crate::weights::{paths, read_config};
use anyhow::{bail, Context, Result};
use std::collections::HashMap;
use std::path::Path;
use std::sync::{Arc, Mutex};

/// What one run returns.
#[derive(Debug, Clone)]
pub struct GpuSamples {
    /// (F K, 3N) normalised candidates, frame f's in rows f K .. f K + K.
    pub candidates: Vec<f32>,
    /// (F, 3N) the candidates' mean per frame, metres (camera frame).
    pub mean_m: Vec<f32>,
    /// (F) mean over candidates and points of |X_k - mean|, metres.
    pub spread_m: Vec<f32>,
}

struct SamplerPlan {
    net: NetPlan,
    prev: wgpu::Buffer,
    streams: wgpu::Buffer,
    ddim: DdimOps,
    steps: StepTable,
    mean: wgpu::Buffer,
    spread: wgpu::Buffer,
    reduce: [Op; 2],
    rb_x: Readback,
    rb_mean: Readback,
    rb_spread: Readback,
}

/// The score network and the de-normalisation of one weights file, and plans per shape.
pub struct GpuSampler {
    pub net: GpuScoreNet,
    pub norm_mean: [f64; 3],
    pub norm_std: [f64; 3],
    plans: Mutex<HashMap<(usize, usize, usize), SamplerPlan>>,
}

/// Plans kept at once (a plan holds every buffer of its batch shape).
const MAX_PLANS: usize = 8;

impl GpuSampler {
    pub fn new(net: GpuScoreNet, norm_mean: [f64; 3], norm_std: [f64; 3]) -> GpuSampler {
        GpuSampler { net, norm_mean, norm_std, plans: Mutex::new(HashMap::new()) }
    }

    /// `dir/lift.json` + `dir/lift.safetensors`, as LiftModels::load reads them.
    pub fn load(ctx: Arc<GpuContext>, dir: &Path) -> Result<(GpuSampler, LiftConfig)> {
        let (lj, ls) = paths(dir, "lift");
        let cfg: LiftConfig = read_config(&lj)?;
        let net = GpuScoreNet::from_safetensors(ctx, &cfg.arch, &ls)?;
        Ok((GpuSampler::new(net, cfg.norm_mean, cfg.norm_std), cfg))
    }

    /// Normalised candidates (F K, 3N), as `ddim_sample` returns them.
    pub fn sample(&self, cond: &[f32], frames: &[u64], init: Option<&[f32]>, cfg: &DdimConfig, sched: &VpSchedule) -> Result<Vec<f32>> {
        Ok(self.sample_reduced(cond, frames, init, cfg, sched)?.candidates)
    }

    /// The candidates, their per-frame mean and spread (metres), from one command buffer.
    /// `cond` is (F, 3N); `frames[f]` is frame f's identity (its noise streams); `init`
    /// (F K, 3N) normalised starts online mode at `cfg.t_start`, None starts from noise.
    pub fn sample_reduced(&self, cond: &[f32], frames: &[u64], init: Option<&[f32]>, cfg: &DdimConfig, sched: &VpSchedule) -> Result<GpuSamples> {
        let points = self.net.cfg.points;
        let n3 = 3 * points;
        let (f, k) = (frames.len(), cfg.k);
        if cond.len() != f * COND_PER_POINT * points {
            bail!("gpu sampler: cond has {} values, expected {} ({f} frames x {})", cond.len(), f * COND_PER_POINT * points, COND_PER_POINT * points);
        }
        if k == 0 {
            bail!("gpu sampler: k = 0 candidates per frame; expected at least 1");
        }
        if let Some(p) = init {
            if p.len() != f * k * n3 {
                bail!("gpu sampler: init has {} values, expected {} ({f} frames x {k} candidates x {n3})", p.len(), f * k * n3);
            }
        }
        if !(cfg.t_start > 0.0 && cfg.t_start <= 1.0) {
            bail!("gpu sampler: t_start {}: expected a time in (0, 1]", cfg.t_start);
        }
        if f == 0 {
            return Ok(GpuSamples { candidates: Vec::new(), mean_m: Vec::new(), spread_m: Vec::new() });
        }
        let ctx = self.net.context();
        let mut plans = self.plans.lock().unwrap_or_else(|e| e.into_inner());
        let key = (f, k, cfg.steps);
        if !plans.contains_key(&key) {
            if plans.len() >= MAX_PLANS {
                plans.clear();
            }
            let plan = self.plan(f, k, cfg.steps).and_then(|p| ctx.check("allocating the sampler's buffers").map(|_| p));
            plans.insert(key, plan.with_context(|| format!("GPU sampler: buffers for a batch of {f} frames x {k} candidates ({} rows): use a smaller --batch or --k", f * k))?);
        }
        let plan = &plans[&key];

        // Per-run values: condition, times, frames, seed, start, step coefficients.
        let ts = crate::diffusion::time_grid(cfg);
        ctx.write(&plan.net.cond, cond);
        let times: Vec<f32> = ts[..cfg.steps].iter().map(|&t| t as f32).collect();
        ctx.write(&plan.net.t, &times);
        ctx.write(&plan.streams, &stream_bases(frames));
        let ab0 = sched.alpha_bar(cfg.t_start);
        let per_frame = k * n3;
        let params = DdimParams {
            seed: [cfg.seed as u32, (cfg.seed >> 32) as u32],
            per_frame: per_frame as u32,
            frames: f as u32,
            blocks_per_frame: per_frame.div_ceil(4) as u32,
            init_mode: init.is_some() as u32,
            init_a: ab0.sqrt() as f32,
            init_b: (1.0 - ab0).sqrt() as f32,
        };
        ctx.write(&plan.ddim.params, &[params]);
        if let Some(p) = init {
            ctx.write(&plan.prev, p);
        }
        let entries: Vec<_> = (0..cfg.steps).map(|i| step_entry(i, sched.alpha_bar(ts[i]), sched.alpha_bar(ts[i + 1]), cfg.eta)).collect();
        plan.steps.write(ctx, &entries);

        let mut enc = ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("gpu sampler") });
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("gpu sampler"), timestamp_writes: None });
            for op in &plan.net.prep {
                op.record(&mut pass, &plan.steps, 0);
            }
            plan.ddim.init.record(&mut pass, &plan.steps, 0);
            for i in 0..cfg.steps {
                for op in &plan.net.step {
                    op.record(&mut pass, &plan.steps, i);
                }
                plan.ddim.step.record(&mut pass, &plan.steps, i);
            }
            for op in &plan.reduce {
                op.record(&mut pass, &plan.steps, 0);
            }
        }
        plan.rb_x.record(&mut enc, &plan.net.x);
        plan.rb_mean.record(&mut enc, &plan.mean);
        plan.rb_spread.record(&mut enc, &plan.spread);
        ctx.submit_wait(enc, "sampling on the GPU")?;
        Ok(GpuSamples { candidates: plan.rb_x.read(ctx)?, mean_m: plan.rb_mean.read(ctx)?, spread_m: plan.rb_spread.read(ctx)? })
    }

    fn plan(&self, f: usize, k: usize, steps: usize) -> Result<SamplerPlan> {
        let ctx = self.net.context();
        let points = self.net.cfg.points;
        let (b, n3) = (f * k, 3 * points);
        let net = NetPlan::new(&self.net, b, steps.max(1), RowMap::STEP, f, RowMap::every(k))?;
        let prev = ctx.storage(b * n3, "prev")?;
        let streams = ctx.storage(2 * f, "streams")?;
        let ddim = ddim_ops(ctx, &net.x, &net.eps, &prev, &streams, f, k * n3)?;
        let mean = ctx.storage(f * n3, "mean")?;
        let spread = ctx.storage(f, "spread")?;
        let reduce = reduce_ops(ctx, &net.x, &mean, &spread, f, k, points, self.norm_mean, self.norm_std)?;
        Ok(SamplerPlan {
            steps: StepTable::new(ctx, steps.max(1)),
            rb_x: Readback::new(ctx, b * n3, "candidates"),
            rb_mean: Readback::new(ctx, f * n3, "mean"),
            rb_spread: Readback::new(ctx, f, "spread"),
            net,
            prev,
            streams,
            ddim,
            mean,
            spread,
            reduce,
        })
    }
}
