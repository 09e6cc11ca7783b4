//! One recorded dispatch per kernel call ([`Op`]), builders for every kernel (their bind
//! groups and parameter buffers made once, when a plan is built), the sampler's step
//! table, and one-shot helpers that upload, run one kernel and read back (tests, benches).

use super::device::{GpuContext, MatmulKernel, Readback};
use super::pipelines::{Family, STEP_STRIDE};
use anyhow::{bail, Result};
use bytemuck::{Pod, Zeroable};
use std::sync::Arc;

/// Activation fused into a kernel (linear.wgsl's `ACT`, math.wgsl's `activate`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Act {
    None = 0,
    Silu = 1,
    Gelu = 2,
    /// max(v, 0) and clamp(v, 0, 6): the pretrained networks' 1x1 convolutions.
    Relu = 3,
    Relu6 = 4,
}

/// One dispatch: pipeline, group 0, workgroup counts; group 1 (the step table) is bound
/// at record time when the family has it.
pub struct Op {
    pub label: &'static str,
    pipeline: Arc<wgpu::ComputePipeline>,
    bind: wgpu::BindGroup,
    uses_step: bool,
    workgroups: [u32; 3],
}

impl Op {
    pub(crate) fn new(ctx: &GpuContext, label: &'static str, family: Family, entry: &'static str, constants: &[(&'static str, u32)], buffers: &[&wgpu::Buffer], workgroups: [u32; 3]) -> Result<Op> {
        let pipeline = ctx.pipelines.get(&ctx.device, family, entry, constants)?;
        let slots = family.slots();
        if buffers.len() != slots.len() {
            bail!("{label}: {} buffers for the {} bindings of {}", buffers.len(), slots.len(), family.shader());
        }
        let entries: Vec<wgpu::BindGroupEntry> = buffers.iter().enumerate().map(|(i, b)| wgpu::BindGroupEntry { binding: i as u32, resource: b.as_entire_binding() }).collect();
        let bind = ctx.device.create_bind_group(&wgpu::BindGroupDescriptor { label: Some(label), layout: ctx.pipelines.group0(family), entries: &entries });
        let max = ctx.limits.max_compute_workgroups_per_dimension;
        if workgroups.iter().any(|&w| w > max) {
            bail!("{label}: {workgroups:?} workgroups exceed the device's {max} per dimension; use a smaller batch");
        }
        Ok(Op { label, pipeline, bind, uses_step: family.uses_step(), workgroups })
    }

    /// Records the dispatch; `step` selects the step table's entry.
    pub fn record(&self, pass: &mut wgpu::ComputePass<'_>, steps: &StepTable, step: usize) {
        if self.workgroups.contains(&0) {
            return;
        }
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, &self.bind, &[]);
        if self.uses_step {
            pass.set_bind_group(1, &steps.bind, &[(step.min(steps.len - 1) as u64 * STEP_STRIDE) as u32]);
        }
        pass.dispatch_workgroups(self.workgroups[0], self.workgroups[1], self.workgroups[2]);
    }
}

/// Workgroups for `n` invocations of a 64-wide kernel; beyond 65535 workgroups the rest
/// folds into y (WGSL `flat_index`).
pub fn grid_1d(n: usize) -> [u32; 3] {
    let wg = n.div_ceil(64);
    if wg == 0 {
        return [0, 1, 1];
    }
    let x = wg.min(65535);
    [x as u32, wg.div_ceil(x) as u32, 1]
}

/// One sampler step's coefficients (ddim.wgsl `DdimStep`; linear.wgsl reads `index`).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, Pod, Zeroable)]
pub struct StepEntry {
    pub index: u32,
    pub noise_step: u32,
    pub use_noise: u32,
    pub _pad0: u32,
    pub m_eps: f32,
    pub inv_sqrt_ab: f32,
    pub sqrt_abn: f32,
    pub c1: f32,
    pub c2: f32,
    pub _pad1: [u32; 3],
}

/// A uniform buffer of entries 256 bytes apart, bound with a dynamic offset.
pub struct StepTable {
    pub buffer: wgpu::Buffer,
    bind: wgpu::BindGroup,
    len: usize,
}

impl StepTable {
    pub fn new(ctx: &GpuContext, len: usize) -> StepTable {
        let len = len.max(1);
        let buffer = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("step table"),
            size: len as u64 * STEP_STRIDE,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let bind = ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("step table"),
            layout: ctx.pipelines.step_layout(),
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding { buffer: &buffer, offset: 0, size: wgpu::BufferSize::new(STEP_STRIDE) }),
            }],
        });
        let t = StepTable { buffer, bind, len };
        t.write(ctx, &[StepEntry::default()]);
        t
    }

    /// Writes `entries` from entry 0 (at most `len`).
    pub fn write(&self, ctx: &GpuContext, entries: &[StepEntry]) {
        let n = entries.len().min(self.len);
        let mut bytes = vec![0u8; n * STEP_STRIDE as usize];
        for (i, e) in entries[..n].iter().enumerate() {
            let s = i * STEP_STRIDE as usize;
            bytes[s..s + std::mem::size_of::<StepEntry>()].copy_from_slice(bytemuck::bytes_of(e));
        }
        if !bytes.is_empty() {
            ctx.queue.write_buffer(&self.buffer, 0, &bytes);
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        false
    }
}

/// Which row of an added (R, N) tensor output row r reads:
/// (div == 0 ? 0 : r / div) + per_step * step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RowMap {
    pub div: u32,
    pub per_step: u32,
}

impl RowMap {
    /// Row r reads row r.
    pub const SAME: RowMap = RowMap { div: 1, per_step: 0 };
    /// Every row reads the current step's row.
    pub const STEP: RowMap = RowMap { div: 0, per_step: 1 };
    /// Rows r reads row r / k (frames x K candidates reading their frame's row).
    pub fn every(k: usize) -> RowMap {
        RowMap { div: k as u32, per_step: 0 }
    }
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct LinearParams {
    m: u32,
    n: u32,
    k: u32,
    flags: u32,
    a1_div: u32,
    a1_step: u32,
    a2_div: u32,
    a2_step: u32,
}

/// y (M, N) = act(x (M, K) W^T + bias + add1 + add2) with W (N, K).
pub struct LinearArgs<'a> {
    pub x: &'a wgpu::Buffer,
    pub w: &'a wgpu::Buffer,
    pub bias: Option<&'a wgpu::Buffer>,
    pub add1: Option<(&'a wgpu::Buffer, RowMap)>,
    pub add2: Option<(&'a wgpu::Buffer, RowMap)>,
    pub y: &'a wgpu::Buffer,
    pub m: usize,
    pub n: usize,
    pub k: usize,
    pub act: Act,
}

pub fn linear_op(ctx: &GpuContext, label: &'static str, a: &LinearArgs) -> Result<Op> {
    linear_op_with(ctx, ctx.matmul, label, a)
}

/// [`linear_op`] with a chosen matmul kernel (Vec4 runs Regs where K % 4 != 0).
pub fn linear_op_with(ctx: &GpuContext, kernel: MatmulKernel, label: &'static str, a: &LinearArgs) -> Result<Op> {
    let flags = a.bias.is_some() as u32 | (a.add1.is_some() as u32) << 1 | (a.add2.is_some() as u32) << 2;
    let r1 = a.add1.map(|x| x.1).unwrap_or(RowMap::SAME);
    let r2 = a.add2.map(|x| x.1).unwrap_or(RowMap::SAME);
    let p = LinearParams { m: a.m as u32, n: a.n as u32, k: a.k as u32, flags, a1_div: r1.div, a1_step: r1.per_step, a2_div: r2.div, a2_step: r2.per_step };
    let pb = ctx.uniform(&p, label);
    let d = &ctx.dummy;
    let bufs = [a.x, a.w, a.bias.unwrap_or(d), a.add1.map(|x| x.0).unwrap_or(d), a.add2.map(|x| x.0).unwrap_or(d), a.y, &pb];
    let kernel = kernel.for_k(a.k);
    let (tr, tc) = kernel.tile();
    Op::new(ctx, label, Family::Linear, kernel.entry(), &[("ACT", a.act as u32)], &bufs, [a.n.div_ceil(tc) as u32, a.m.div_ceil(tr) as u32, 1])
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct GroupNormParams {
    rows: u32,
    channels: u32,
    groups: u32,
    flags: u32,
    inv_n: f32,
    eps: f32,
    _pad: [u32; 2],
}

/// GroupNorm1d epsilon.
pub const GROUPNORM_EPS: f64 = 1e-5;

/// out (B, C) = [out +] [silu](groupnorm(x)); `accumulate` adds into out.
#[allow(clippy::too_many_arguments)]
pub fn groupnorm_op(ctx: &GpuContext, label: &'static str, x: &wgpu::Buffer, gamma: &wgpu::Buffer, beta: &wgpu::Buffer, out: &wgpu::Buffer, rows: usize, channels: usize, groups: usize, silu: bool, accumulate: bool) -> Result<Op> {
    if groups == 0 || channels % groups != 0 {
        bail!("{label}: groups {groups} does not divide channels {channels}");
    }
    let p = GroupNormParams {
        rows: rows as u32,
        channels: channels as u32,
        groups: groups as u32,
        flags: silu as u32 | (accumulate as u32) << 1,
        inv_n: (1.0 / (channels / groups) as f64) as f32,
        eps: GROUPNORM_EPS as f32,
        _pad: [0; 2],
    };
    let pb = ctx.uniform(&p, label);
    Op::new(ctx, label, Family::GroupNorm, "groupnorm", &[], &[x, gamma, beta, out, &pb], grid_1d(rows * groups))
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct CountParams {
    n: u32,
    _pad: [u32; 3],
}

/// out (n) = act(x (n)), act SiLU or GELU.
pub fn act_op(ctx: &GpuContext, label: &'static str, x: &wgpu::Buffer, out: &wgpu::Buffer, n: usize, act: Act) -> Result<Op> {
    let entry = match act {
        Act::Silu => "silu",
        Act::Gelu => "gelu",
        Act::None | Act::Relu | Act::Relu6 => bail!("{label}: act.wgsl has no {act:?} kernel"),
    };
    let pb = ctx.uniform(&CountParams { n: n as u32, _pad: [0; 3] }, label);
    Op::new(ctx, label, Family::Act, entry, &[], &[x, out, &pb], grid_1d(n))
}

/// The frequencies of `time_embedding(.., dim, ..)`, computed as the reference does.
pub fn time_freqs(dim: usize) -> Vec<f32> {
    let half = dim / 2;
    let denom = (half.max(2) - 1) as f64;
    (0..half).map(|k| (-(k as f64) * 10000f64.ln() / denom).exp() as f32).collect()
}

/// out (T, 2 half) = sinusoidal embedding of t (T); `freqs` from [`time_freqs`].
pub fn time_embed_op(ctx: &GpuContext, label: &'static str, t: &wgpu::Buffer, freqs: &wgpu::Buffer, out: &wgpu::Buffer, rows: usize, half: usize) -> Result<Op> {
    let pb = ctx.uniform(&[rows as u32, half as u32, 0, 0], label);
    Op::new(ctx, label, Family::TimeEmbed, "time_embed", &[], &[t, freqs, out, &pb], grid_1d(rows * half))
}

/// ddim.wgsl's parameters, rewritten before each run.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, Pod, Zeroable)]
pub struct DdimParams {
    pub seed: [u32; 2],
    pub per_frame: u32,
    pub frames: u32,
    pub blocks_per_frame: u32,
    pub init_mode: u32,
    pub init_a: f32,
    pub init_b: f32,
}

/// The init and step dispatches of ddim.wgsl over `frames` frames of `per_frame` elements.
pub struct DdimOps {
    pub init: Op,
    pub step: Op,
    pub params: wgpu::Buffer,
}

#[allow(clippy::too_many_arguments)]
pub fn ddim_ops(ctx: &GpuContext, x: &wgpu::Buffer, eps: &wgpu::Buffer, prev: &wgpu::Buffer, streams: &wgpu::Buffer, frames: usize, per_frame: usize) -> Result<DdimOps> {
    let bpf = per_frame.div_ceil(4);
    let p = DdimParams { per_frame: per_frame as u32, frames: frames as u32, blocks_per_frame: bpf as u32, ..Default::default() };
    let params = ctx.uniform(&p, "ddim params");
    let bufs = [x, eps, prev, streams, &params];
    let init = Op::new(ctx, "ddim init", Family::Ddim, "ddim_init", &[], &bufs, grid_1d(frames * bpf))?;
    let step = Op::new(ctx, "ddim step", Family::Ddim, "ddim_step", &[], &bufs, grid_1d(frames * bpf))?;
    Ok(DdimOps { init, step, params })
}

/// (lo, hi) of stream_id(frame, 0) = 1024 frame for each frame.
pub fn stream_bases(frames: &[u64]) -> Vec<[u32; 2]> {
    frames.iter().map(|&f| crate::diffusion::stream_id(f, 0)).map(|s| [s as u32, (s >> 32) as u32]).collect()
}

/// ddim.wgsl's coefficients of the step t -> t', made as `ddim_sample` makes them.
pub fn step_entry(index: usize, ab: f64, abn: f64, eta: f64) -> StepEntry {
    let (c1, c2) = crate::diffusion::noise_coefs(ab, abn, eta);
    StepEntry {
        index: index as u32,
        noise_step: index as u32 + 1,
        use_noise: (c1 > 0.0) as u32,
        m_eps: (1.0 - ab).sqrt() as f32,
        inv_sqrt_ab: (1.0 / ab.sqrt()) as f32,
        sqrt_abn: abn.sqrt() as f32,
        c1: c1 as f32,
        c2: c2 as f32,
        ..Default::default()
    }
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct ReduceParams {
    frames: u32,
    k: u32,
    points: u32,
    _pad: u32,
    norm_mean: [f32; 4],
    norm_std: [f32; 4],
}

/// mean (F, 3N) and spread (F) in metres of x (F K, 3N) normalised.
#[allow(clippy::too_many_arguments)]
pub fn reduce_ops(ctx: &GpuContext, x: &wgpu::Buffer, mean: &wgpu::Buffer, spread: &wgpu::Buffer, frames: usize, k: usize, points: usize, norm_mean: [f64; 3], norm_std: [f64; 3]) -> Result<[Op; 2]> {
    let f4 = |v: [f64; 3]| [v[0] as f32, v[1] as f32, v[2] as f32, 0.0];
    let p = ReduceParams { frames: frames as u32, k: k as u32, points: points as u32, _pad: 0, norm_mean: f4(norm_mean), norm_std: f4(norm_std) };
    let pb = ctx.uniform(&p, "reduce params");
    let bufs = [x, mean, spread, &pb];
    Ok([
        Op::new(ctx, "candidate mean", Family::Reduce, "cand_mean", &[], &bufs, grid_1d(frames * 3 * points))?,
        Op::new(ctx, "candidate spread", Family::Reduce, "cand_spread", &[], &bufs, grid_1d(frames))?,
    ])
}

// ---------------------------------------------------------------- one-shot helpers

/// Records `ops` into one compute pass (steps `step`), copies `out` to read-backs, runs.
pub fn run_ops(ctx: &GpuContext, ops: &[&Op], steps: &StepTable, step: usize, out: &[(&wgpu::Buffer, &Readback)], doing: &str) -> Result<()> {
    let mut enc = ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some(doing) });
    {
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some(doing), timestamp_writes: None });
        for op in ops {
            op.record(&mut pass, steps, step);
        }
    }
    for (b, r) in out {
        r.record(&mut enc, b);
    }
    ctx.submit_wait(enc, doing)
}

fn check_len(what: &str, got: usize, want: usize) -> Result<()> {
    if got != want {
        bail!("{what}: {got} values, expected {want}");
    }
    Ok(())
}

/// y = act(x W^T + b) for x (m, k), w (n, k), b (n).
#[allow(clippy::too_many_arguments)]
pub fn linear(ctx: &GpuContext, x: &[f32], w: &[f32], b: Option<&[f32]>, m: usize, n: usize, k: usize, act: Act) -> Result<Vec<f32>> {
    linear_with(ctx, ctx.matmul, x, w, b, m, n, k, act)
}

/// [`linear`] with a chosen matmul kernel.
#[allow(clippy::too_many_arguments)]
pub fn linear_with(ctx: &GpuContext, kernel: MatmulKernel, x: &[f32], w: &[f32], b: Option<&[f32]>, m: usize, n: usize, k: usize, act: Act) -> Result<Vec<f32>> {
    check_len("linear x", x.len(), m * k)?;
    check_len("linear w", w.len(), n * k)?;
    if let Some(b) = b {
        check_len("linear bias", b.len(), n)?;
    }
    let (xb, wb) = (ctx.upload(x, "x")?, ctx.upload(w, "w")?);
    let bb = b.map(|b| ctx.upload(b, "bias")).transpose()?;
    let yb = ctx.storage(m * n, "y")?;
    let op = linear_op_with(ctx, kernel, "linear", &LinearArgs { x: &xb, w: &wb, bias: bb.as_ref(), add1: None, add2: None, y: &yb, m, n, k, act })?;
    let rb = Readback::new(ctx, m * n, "y");
    run_ops(ctx, &[&op], &StepTable::new(ctx, 1), 0, &[(&yb, &rb)], "linear")?;
    rb.read(ctx)
}

/// GroupNorm1d (+ SiLU) of x (rows, channels).
#[allow(clippy::too_many_arguments)]
pub fn groupnorm(ctx: &GpuContext, x: &[f32], gamma: &[f32], beta: &[f32], rows: usize, channels: usize, groups: usize, silu: bool) -> Result<Vec<f32>> {
    check_len("groupnorm x", x.len(), rows * channels)?;
    check_len("groupnorm gamma", gamma.len(), channels)?;
    check_len("groupnorm beta", beta.len(), channels)?;
    let (xb, gb, bb) = (ctx.upload(x, "x")?, ctx.upload(gamma, "gamma")?, ctx.upload(beta, "beta")?);
    let ob = ctx.storage(x.len(), "out")?;
    let op = groupnorm_op(ctx, "groupnorm", &xb, &gb, &bb, &ob, rows, channels, groups, silu, false)?;
    let rb = Readback::new(ctx, x.len(), "out");
    run_ops(ctx, &[&op], &StepTable::new(ctx, 1), 0, &[(&ob, &rb)], "groupnorm")?;
    rb.read(ctx)
}

/// SiLU or GELU of every element.
pub fn activation(ctx: &GpuContext, x: &[f32], act: Act) -> Result<Vec<f32>> {
    let xb = ctx.upload(x, "x")?;
    let ob = ctx.storage(x.len(), "out")?;
    let op = act_op(ctx, "activation", &xb, &ob, x.len(), act)?;
    let rb = Readback::new(ctx, x.len(), "out");
    run_ops(ctx, &[&op], &StepTable::new(ctx, 1), 0, &[(&ob, &rb)], "activation")?;
    rb.read(ctx)
}

/// `time_embedding(t, dim)`: (T, 2 (dim / 2)).
pub fn time_embedding(ctx: &GpuContext, t: &[f32], dim: usize) -> Result<Vec<f32>> {
    let half = dim / 2;
    let (tb, fb) = (ctx.upload(t, "t")?, ctx.upload(&time_freqs(dim), "freqs")?);
    let ob = ctx.storage(t.len() * 2 * half, "temb")?;
    let op = time_embed_op(ctx, "time embedding", &tb, &fb, &ob, t.len(), half)?;
    let rb = Readback::new(ctx, t.len() * 2 * half, "temb");
    run_ops(ctx, &[&op], &StepTable::new(ctx, 1), 0, &[(&ob, &rb)], "time embedding")?;
    rb.read(ctx)
}

fn noise_run(ctx: &GpuContext, seed: u64, stream: u64, n: usize, raw: bool) -> Result<(wgpu::Buffer, wgpu::Buffer, Op)> {
    let p: [u32; 8] = [seed as u32, (seed >> 32) as u32, stream as u32, (stream >> 32) as u32, n as u32, 0, 0, 0];
    let pb = ctx.uniform(&p, "noise params");
    let (fb, ub) = if raw { (ctx.storage(4, "normals")?, ctx.storage(4 * n, "words")?) } else { (ctx.storage(n, "normals")?, ctx.storage(4, "words")?) };
    let blocks = if raw { n } else { n.div_ceil(4) };
    let op = Op::new(ctx, "noise", Family::Noise, if raw { "philox_raw" } else { "fill_normal" }, &[], &[&fb, &ub, &pb], grid_1d(blocks))?;
    Ok((fb, ub, op))
}

/// philox4x32([b, 0, stream_lo, stream_hi], [seed_lo, seed_hi]) for b < blocks, flattened.
pub fn philox_raw(ctx: &GpuContext, seed: u64, stream: u64, blocks: usize) -> Result<Vec<u32>> {
    let (_f, ub, op) = noise_run(ctx, seed, stream, blocks, true)?;
    let rb = Readback::new(ctx, 4 * blocks, "words");
    run_ops(ctx, &[&op], &StepTable::new(ctx, 1), 0, &[(&ub, &rb)], "philox")?;
    rb.read(ctx)
}

/// `NoiseStream::new(seed, stream).fill(n)` on the device.
pub fn normals(ctx: &GpuContext, seed: u64, stream: u64, n: usize) -> Result<Vec<f32>> {
    let (fb, _u, op) = noise_run(ctx, seed, stream, n, false)?;
    let rb = Readback::new(ctx, n, "normals");
    run_ops(ctx, &[&op], &StepTable::new(ctx, 1), 0, &[(&fb, &rb)], "normals")?;
    rb.read(ctx)
}

/// One DDIM update of x (F K, 3N) in place given eps, as the sampler's step `entry` does
/// it (frame f's noise from stream stream_id(frames[f], entry.noise_step)).
pub fn ddim_update(ctx: &GpuContext, x: &[f32], eps: &[f32], frames: &[u64], seed: u64, entry: &StepEntry) -> Result<Vec<f32>> {
    check_len("ddim eps", eps.len(), x.len())?;
    if frames.is_empty() || x.len() % frames.len() != 0 {
        bail!("ddim x: {} values do not split into {} frames", x.len(), frames.len());
    }
    let per_frame = x.len() / frames.len();
    let (xb, eb, sb) = (ctx.upload(x, "x")?, ctx.upload(eps, "eps")?, ctx.upload(&stream_bases(frames), "streams")?);
    let ops = ddim_ops(ctx, &xb, &eb, &ctx.dummy, &sb, frames.len(), per_frame)?;
    let p = DdimParams { seed: [seed as u32, (seed >> 32) as u32], per_frame: per_frame as u32, frames: frames.len() as u32, blocks_per_frame: per_frame.div_ceil(4) as u32, ..Default::default() };
    ctx.write(&ops.params, &[p]);
    let steps = StepTable::new(ctx, 1);
    steps.write(ctx, &[*entry]);
    let rb = Readback::new(ctx, x.len(), "x");
    run_ops(ctx, &[&ops.step], &steps, 0, &[(&xb, &rb)], "ddim update")?;
    rb.read(ctx)
}

/// Per frame of x (F K, 3N) normalised: the candidates' mean (F, 3N) and spread (F), metres.
pub fn reduce_candidates(ctx: &GpuContext, x: &[f32], frames: usize, k: usize, points: usize, norm_mean: [f64; 3], norm_std: [f64; 3]) -> Result<(Vec<f32>, Vec<f32>)> {
    check_len("candidates", x.len(), frames * k * 3 * points)?;
    let xb = ctx.upload(x, "x")?;
    let (mb, sb) = (ctx.storage(frames * 3 * points, "mean")?, ctx.storage(frames, "spread")?);
    let ops = reduce_ops(ctx, &xb, &mb, &sb, frames, k, points, norm_mean, norm_std)?;
    let (rm, rs) = (Readback::new(ctx, frames * 3 * points, "mean"), Readback::new(ctx, frames, "spread"));
    run_ops(ctx, &[&ops[0], &ops[1]], &StepTable::new(ctx, 1), 0, &[(&mb, &rm), (&sb, &rs)], "candidate reduction")?;
    Ok((rm.read(ctx)?, rs.read(ctx)?))
}
