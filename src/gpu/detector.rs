//! The keypoint detector (nn::detector::Program, the batch norms folded) on the device:
//! its weights uploaded once, and per batch size a plan of conv2d / upsample2_add
//! dispatches of `shaders/conv.wgsl` over the program's numbered buffers, recorded into one
//! command buffer per forward (no read-back between steps), with the heatmap decode
//! (detect::heatmap::decode) as an optional last dispatch.
//!
//! conv.wgsl has its own bind-group layout ("conv", [`SLOTS`]) and pipeline cache here,
//! keyed by entry point and specialisation constants, as render.wgsl has in render::raster.

use super::device::{GpuContext, Readback};
use super::kernels::grid_1d;
use super::pipelines::Slot;
use crate::nn::detector::{ConvStep, DetectorNetConfig, Program, Step};
use anyhow::{anyhow, bail, Context, Result};
use bytemuck::{Pod, Zeroable};
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// The bindings of layout "conv", in the order of conv.wgsl's `@binding`s: x, weights,
/// bias, add (residual or skip), y, params.
pub const SLOTS: [Slot; 6] = [Slot::Read, Slot::Read, Slot::Read, Slot::Read, Slot::ReadWrite, Slot::Uniform];

/// conv.wgsl's CB (output channels per invocation).
const CB: usize = 8;
/// Batch-size plans kept at once (a plan holds every buffer of its batch size).
const MAX_PLANS: usize = 8;

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct ConvParams {
    cin: u32,
    cout: u32,
    coutp: u32,
    n_in: u32,
    n_out: u32,
    blocks_x: u32,
    _pad: [u32; 2],
}

/// conv.wgsl's UpParams (a: planes, b: n_in) and DecodeParams (a: n, b: keypoints,
/// c: channels).
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct SmallParams {
    a: u32,
    b: u32,
    c: u32,
    _pad: u32,
}

type Key = (&'static str, Vec<(&'static str, u32)>);

/// conv.wgsl on one device: its layout, module and pipelines, and one-shot helpers that
/// upload, run one kernel and read back (tests).
pub struct ConvKernels {
    ctx: Arc<GpuContext>,
    group0: wgpu::BindGroupLayout,
    layout: wgpu::PipelineLayout,
    module: wgpu::ShaderModule,
    pipelines: Mutex<HashMap<Key, Arc<wgpu::ComputePipeline>>>,
}

/// One recorded dispatch: pipeline, bind group (its uniform kept alive inside), grid.
struct Dispatch {
    pipeline: Arc<wgpu::ComputePipeline>,
    bind: wgpu::BindGroup,
    workgroups: [u32; 3],
}

impl Dispatch {
    fn record(&self, pass: &mut wgpu::ComputePass<'_>) {
        if self.workgroups.contains(&0) {
            return;
        }
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, &self.bind, &[]);
        pass.dispatch_workgroups(self.workgroups[0], self.workgroups[1], self.workgroups[2]);
    }
}

/// One conv's weights on the device: (Cin, k, k, Coutp) and (Coutp), Cout padded to CB.
struct ConvWeights {
    w: wgpu::Buffer,
    b: wgpu::Buffer,
    coutp: usize,
}

impl ConvWeights {
    /// Checks `w` (Cout, Cin, k, k) and `b` (Cout) against `c` and uploads them transposed.
    fn new(ctx: &GpuContext, c: &ConvStep, w: &[f32], b: &[f32], what: &str) -> Result<ConvWeights> {
        check_conv(c, what)?;
        let (cin, cout, k) = (c.cin, c.cout, c.k);
        if w.len() != cout * cin * k * k {
            bail!("{what}: weight has {} values, expected {cout} x {cin} x {k} x {k} (Cout, Cin, k, k)", w.len());
        }
        if b.len() != cout {
            bail!("{what}: bias has {} values, expected {cout} (Cout)", b.len());
        }
        if let Some(i) = w.iter().position(|v| !v.is_finite()) {
            bail!("{what}: weight value {i} is {}; expected finite values", w[i]);
        }
        if let Some(i) = b.iter().position(|v| !v.is_finite()) {
            bail!("{what}: bias value {i} is {}; expected finite values", b[i]);
        }
        let coutp = cout.div_ceil(CB) * CB;
        let mut wt = vec![0f32; cin * k * k * coutp];
        for co in 0..cout {
            for ci in 0..cin {
                for t in 0..k * k {
                    wt[(ci * k * k + t) * coutp + co] = w[(co * cin + ci) * k * k + t];
                }
            }
        }
        let mut bp = vec![0f32; coutp];
        bp[..cout].copy_from_slice(b);
        Ok(ConvWeights { w: ctx.upload(&wt, &format!("{what} weight"))?, b: ctx.upload(&bp, &format!("{what} bias"))?, coutp })
    }
}

/// conv.wgsl's PX, output pixels per invocation along a row: 16 where rows are long enough
/// (the weights, most of the loads, shared by twice the pixels), else 8.
pub fn pixels_per_invocation(n_out: usize) -> usize {
    if n_out >= 16 {
        16
    } else {
        8
    }
}

fn check_pixels(pixels: Option<usize>) -> Result<()> {
    match pixels {
        None | Some(8) | Some(16) => Ok(()),
        Some(p) => bail!("conv2d: {p} pixels per invocation; conv.wgsl computes 8 or 16"),
    }
}

fn check_conv(c: &ConvStep, what: &str) -> Result<()> {
    if c.k != 1 && c.k != 3 {
        bail!("{what}: kernel side {}; conv.wgsl runs 1 or 3", c.k);
    }
    if c.stride != 1 && c.stride != 2 {
        bail!("{what}: stride {}; conv.wgsl runs 1 or 2", c.stride);
    }
    if c.cin == 0 || c.cout == 0 || c.size_in == 0 {
        bail!("{what}: cin {}, cout {}, size_in {}: expected all >= 1", c.cin, c.cout, c.size_in);
    }
    Ok(())
}

fn check_len(what: &str, got: usize, want: usize, shape: &str) -> Result<()> {
    if got != want {
        bail!("{what}: {got} values, expected {want} {shape}");
    }
    Ok(())
}

impl ConvKernels {
    pub fn new(ctx: Arc<GpuContext>) -> Result<ConvKernels> {
        let device = &ctx.device;
        let entries: Vec<wgpu::BindGroupLayoutEntry> = SLOTS
            .iter()
            .enumerate()
            .map(|(i, s)| wgpu::BindGroupLayoutEntry {
                binding: i as u32,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Buffer {
                    ty: match s {
                        Slot::Read => wgpu::BufferBindingType::Storage { read_only: true },
                        Slot::ReadWrite => wgpu::BufferBindingType::Storage { read_only: false },
                        Slot::Uniform | Slot::UniformDynamic => wgpu::BufferBindingType::Uniform,
                    },
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            })
            .collect();
        let group0 = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor { label: Some("conv"), entries: &entries });
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor { label: Some("conv"), bind_group_layouts: &[Some(&group0)], immediate_size: 0 });
        let src = super::shaders::source("conv.wgsl")?;
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor { label: Some("conv.wgsl"), source: wgpu::ShaderSource::Wgsl(src.into()) });
        if let Some(e) = pollster::block_on(scope.pop()) {
            bail!("shaders/conv.wgsl: does not compile on {}: {e}", ctx.info.name);
        }
        Ok(ConvKernels { ctx, group0, layout, module, pipelines: Mutex::new(HashMap::new()) })
    }

    /// The pipeline of `entry` with the given overrides (made on first use).
    fn pipeline(&self, entry: &'static str, constants: &[(&'static str, u32)]) -> Result<Arc<wgpu::ComputePipeline>> {
        let key: Key = (entry, constants.to_vec());
        let mut cache = self.pipelines.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(p) = cache.get(&key) {
            return Ok(p.clone());
        }
        let device = &self.ctx.device;
        let consts: Vec<(&str, f64)> = constants.iter().map(|(n, v)| (*n, *v as f64)).collect();
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let p = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(entry),
            layout: Some(&self.layout),
            module: &self.module,
            entry_point: Some(entry),
            compilation_options: wgpu::PipelineCompilationOptions { constants: &consts, zero_initialize_workgroup_memory: false },
            cache: None,
        });
        if let Some(e) = pollster::block_on(scope.pop()) {
            bail!("shaders/conv.wgsl: entry point {entry:?} with {constants:?}: cannot make the pipeline: {e}");
        }
        let p = Arc::new(p);
        cache.insert(key, p.clone());
        Ok(p)
    }

    /// A dispatch of `entry` over `buffers` (x, weights, bias, add, y; None: the dummy)
    /// with `params` as the uniform.
    fn dispatch<P: Pod>(&self, label: &str, entry: &'static str, constants: &[(&'static str, u32)], buffers: [Option<&wgpu::Buffer>; 5], params: &P, workgroups: [u32; 3]) -> Result<Dispatch> {
        let ctx = &self.ctx;
        let max = ctx.limits.max_compute_workgroups_per_dimension;
        if workgroups.iter().any(|&w| w > max) {
            bail!("{label}: {workgroups:?} workgroups exceed the device's {max} per dimension; use a smaller batch");
        }
        let pipeline = self.pipeline(entry, constants)?;
        let pb = ctx.uniform(params, label);
        let mut entries: Vec<wgpu::BindGroupEntry> = buffers.iter().enumerate().map(|(i, b)| wgpu::BindGroupEntry { binding: i as u32, resource: b.unwrap_or(&ctx.dummy).as_entire_binding() }).collect();
        entries.push(wgpu::BindGroupEntry { binding: 5, resource: pb.as_entire_binding() });
        let bind = ctx.device.create_bind_group(&wgpu::BindGroupDescriptor { label: Some(label), layout: &self.group0, entries: &entries });
        Ok(Dispatch { pipeline, bind, workgroups })
    }

    /// y (B, Cout, n_out, n_out) = [relu](conv(x (B, Cin, n, n)) + bias [+ residual]);
    /// `pixels`: conv.wgsl's PX (None: [`pixels_per_invocation`]).
    #[allow(clippy::too_many_arguments)]
    fn conv_op(&self, label: &str, c: &ConvStep, w: &ConvWeights, x: &wgpu::Buffer, residual: Option<&wgpu::Buffer>, y: &wgpu::Buffer, batch: usize, pixels: Option<usize>) -> Result<Dispatch> {
        let n_out = c.size_out();
        let px = pixels.unwrap_or_else(|| pixels_per_invocation(n_out));
        check_pixels(Some(px))?;
        let blocks_x = n_out.div_ceil(px);
        let p = ConvParams { cin: c.cin as u32, cout: c.cout as u32, coutp: w.coutp as u32, n_in: c.size_in as u32, n_out: n_out as u32, blocks_x: blocks_x as u32, _pad: [0; 2] };
        let constants = [("K", c.k as u32), ("PX", px as u32), ("RELU", c.relu as u32), ("RESIDUAL", residual.is_some() as u32), ("STRIDE", c.stride as u32)];
        let grid = [(n_out * blocks_x).div_ceil(64) as u32, (w.coutp / CB) as u32, batch as u32];
        self.dispatch(label, "conv2d", &constants, [Some(x), Some(&w.w), Some(&w.b), residual, Some(y)], &p, grid)
    }

    /// y (planes, 2n, 2n) = nearest x2 of x (planes, n, n) + skip (planes, 2n, 2n).
    fn upsample_op(&self, label: &str, x: &wgpu::Buffer, skip: &wgpu::Buffer, y: &wgpu::Buffer, planes: usize, n: usize) -> Result<Dispatch> {
        let p = SmallParams { a: planes as u32, b: n as u32, c: 0, _pad: 0 };
        self.dispatch(label, "upsample2_add", &[], [Some(x), None, None, Some(skip), Some(y)], &p, grid_1d(planes * 4 * n * n))
    }

    /// out (B, K, 3) = decode of the first `keypoints` maps of heat (B, channels, n, n).
    fn decode_op(&self, label: &str, heat: &wgpu::Buffer, out: &wgpu::Buffer, batch: usize, channels: usize, keypoints: usize, n: usize) -> Result<Dispatch> {
        let p = SmallParams { a: n as u32, b: keypoints as u32, c: channels as u32, _pad: 0 };
        self.dispatch(label, "heat_decode", &[], [Some(heat), None, None, None, Some(out)], &p, [keypoints as u32, batch as u32, 1])
    }

    fn run(&self, op: &Dispatch, out: &wgpu::Buffer, len: usize, doing: &str) -> Result<Vec<f32>> {
        let ctx = &self.ctx;
        let rb = Readback::new(ctx, len, doing);
        let mut enc = ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some(doing) });
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some(doing), timestamp_writes: None });
            op.record(&mut pass);
        }
        rb.record(&mut enc, out);
        ctx.submit_wait(enc, doing)?;
        rb.read(ctx)
    }

    /// One conv of `c` (its cin, cout, k, stride, size_in, relu; `residual` replaces
    /// c.residual) on x (B, Cin, n, n) with w (Cout, Cin, k, k), b (Cout): (B, Cout, n', n').
    /// `pixels`: output pixels per invocation, 8 or 16 (None: as the detector chooses).
    #[allow(clippy::too_many_arguments)]
    pub fn conv2d(&self, c: &ConvStep, w: &[f32], b: &[f32], x: &[f32], residual: Option<&[f32]>, batch: usize, pixels: Option<usize>) -> Result<Vec<f32>> {
        let what = format!("conv2d {:?}", c.name);
        let wb = ConvWeights::new(&self.ctx, c, w, b, &what)?;
        let (n, m) = (c.size_in, c.size_out());
        check_len(&format!("{what} x"), x.len(), batch * c.cin * n * n, "(B, Cin, n, n)")?;
        let xb = self.ctx.upload(x, "conv x")?;
        let rb = match residual {
            Some(r) => {
                check_len(&format!("{what} residual"), r.len(), batch * c.cout * m * m, "(B, Cout, n', n')")?;
                Some(self.ctx.upload(r, "conv residual")?)
            }
            None => None,
        };
        let yb = self.ctx.storage(batch * c.cout * m * m, "conv y")?;
        let op = self.conv_op(&what, c, &wb, &xb, rb.as_ref(), &yb, batch, pixels)?;
        self.run(&op, &yb, batch * c.cout * m * m, &what)
    }

    /// Nearest x2 of x (B, C, n, n) plus skip (B, C, 2n, 2n).
    pub fn upsample2_add(&self, x: &[f32], skip: &[f32], batch: usize, channels: usize, n: usize) -> Result<Vec<f32>> {
        let planes = batch * channels;
        check_len("upsample2_add x", x.len(), planes * n * n, "(B, C, n, n)")?;
        check_len("upsample2_add skip", skip.len(), planes * 4 * n * n, "(B, C, 2n, 2n)")?;
        let (xb, sb) = (self.ctx.upload(x, "upsample x")?, self.ctx.upload(skip, "upsample skip")?);
        let yb = self.ctx.storage(planes * 4 * n * n, "upsample y")?;
        let op = self.upsample_op("upsample2_add", &xb, &sb, &yb, planes, n)?;
        self.run(&op, &yb, planes * 4 * n * n, "upsample2_add")
    }

    /// detect::heatmap::decode of the first `keypoints` of the `channels` maps (n x n) of
    /// each batch item: (B K) of [x, y, confidence].
    pub fn decode(&self, heat: &[f32], batch: usize, channels: usize, keypoints: usize, n: usize) -> Result<Vec<[f32; 3]>> {
        if keypoints > channels || n == 0 {
            bail!("heatmap decode: {keypoints} keypoints of {channels} maps of side {n}: expected keypoints <= channels and n >= 1");
        }
        check_len("heatmap decode heat", heat.len(), batch * channels * n * n, "(B, channels, n, n)")?;
        let hb = self.ctx.upload(heat, "decode heat")?;
        let ob = self.ctx.storage(batch * keypoints * 3, "decoded")?;
        let op = self.decode_op("heatmap decode", &hb, &ob, batch, channels, keypoints, n)?;
        let v = self.run(&op, &ob, batch * keypoints * 3, "heatmap decode")?;
        Ok(v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
    }
}

/// The buffers and dispatches of one batch size.
struct Plan {
    /// Indexed like the program's buffers: 0 the input (B, 4, S, S), the last step's the
    /// output (B, K + 1, S/2, S/2).
    bufs: Vec<wgpu::Buffer>,
    ops: Vec<Dispatch>,
    decode: Dispatch,
    /// (B, K, 3)
    decoded: wgpu::Buffer,
    rb_heat: Readback,
    rb_decoded: Readback,
}

/// The detector's folded weights on one device, and plans per batch size.
pub struct GpuDetector {
    pub cfg: DetectorNetConfig,
    ctx: Arc<GpuContext>,
    kernels: ConvKernels,
    steps: Vec<Step>,
    /// Indexed like `steps`; None for upsample steps.
    weights: Vec<Option<ConvWeights>>,
    /// Per program buffer: the largest (channels x side x side) written to it.
    buffer_len: Vec<usize>,
    out: usize,
    /// conv.wgsl's PX for every conv (None: by row length).
    pixels: Option<usize>,
    plans: Mutex<HashMap<usize, Plan>>,
}

fn step_name(i: usize, s: &Step) -> String {
    match s {
        Step::Conv(c) => format!("detector step {i} ({})", c.name),
        Step::Upsample2 { .. } => format!("detector step {i} (upsample)"),
    }
}

fn tensor_values(t: &candle_core::Tensor, what: &str) -> Result<Vec<f32>> {
    t.to_dtype(candle_core::DType::F32).and_then(|t| t.flatten_all()).and_then(|t| t.to_vec1::<f32>()).map_err(|e| anyhow!("{what}: cannot read the tensor: {e}"))
}

impl GpuDetector {
    /// Checks `program` (step shapes chain, weight shapes, finite values) and uploads its
    /// weights.
    pub fn new(ctx: Arc<GpuContext>, program: &Program) -> Result<GpuDetector> {
        let cfg = &program.cfg;
        cfg.check()?;
        if program.steps.is_empty() || program.steps.len() != program.weights.len() {
            bail!("detector program: {} steps and {} weight entries; expected the same number, at least one", program.steps.len(), program.weights.len());
        }
        let kernels = ConvKernels::new(ctx.clone())?;
        let nbuf = program.buffers();
        // (channels, side) of each buffer as last written
        let mut shape: Vec<Option<(usize, usize)>> = vec![None; nbuf];
        let mut buffer_len = vec![0usize; nbuf];
        shape[0] = Some((4, cfg.input));
        buffer_len[0] = 4 * cfg.input * cfg.input;
        let read = |shape: &Vec<Option<(usize, usize)>>, b: usize, want: (usize, usize), role: &str, what: &str| -> Result<()> {
            match shape[b] {
                Some(s) if s == want => Ok(()),
                Some(s) => bail!("{what}: {role} buffer {b} holds {} x {} x {}, expected {} x {} x {} (channels, side, side)", s.0, s.1, s.1, want.0, want.1, want.1),
                None => bail!("{what}: {role} buffer {b} is read before any step writes it"),
            }
        };
        let mut weights = Vec::with_capacity(program.steps.len());
        for (i, (step, w)) in program.steps.iter().zip(&program.weights).enumerate() {
            let what = step_name(i, step);
            match (step, w) {
                (Step::Conv(c), Some((wt, bt))) => {
                    check_conv(c, &what)?;
                    read(&shape, c.input, (c.cin, c.size_in), "input", &what)?;
                    if let Some(r) = c.residual {
                        read(&shape, r, (c.cout, c.size_out()), "residual", &what)?;
                    }
                    if c.output == c.input || Some(c.output) == c.residual {
                        bail!("{what}: writes buffer {} that it also reads", c.output);
                    }
                    let want = [c.cout, c.cin, c.k, c.k];
                    if wt.dims() != want {
                        bail!("{what}: weight shape {:?}, expected {want:?} (Cout, Cin, k, k)", wt.dims());
                    }
                    if bt.dims() != [c.cout] {
                        bail!("{what}: bias shape {:?}, expected [{}] (Cout)", bt.dims(), c.cout);
                    }
                    let (wv, bv) = (tensor_values(wt, &format!("{what} weight"))?, tensor_values(bt, &format!("{what} bias"))?);
                    weights.push(Some(ConvWeights::new(&ctx, c, &wv, &bv, &what)?));
                }
                (Step::Upsample2 { input, output, add, channels, size_in }, None) => {
                    read(&shape, *input, (*channels, *size_in), "input", &what)?;
                    read(&shape, *add, (*channels, 2 * size_in), "skip", &what)?;
                    if output == input || output == add {
                        bail!("{what}: writes buffer {output} that it also reads");
                    }
                    weights.push(None);
                }
                (Step::Conv(_), None) => bail!("{what}: a conv step without weights"),
                (Step::Upsample2 { .. }, Some(_)) => bail!("{what}: an upsample step with weights"),
            }
            let (c, s) = step.output_shape();
            shape[step.output()] = Some((c, s));
            buffer_len[step.output()] = buffer_len[step.output()].max(c * s * s);
        }
        let last = program.steps.last().expect("checked non-empty");
        let out = last.output();
        let want = (cfg.keypoints + 1, cfg.heat_size());
        if last.output_shape() != want {
            bail!("detector program: the last step writes {:?} (channels, side), expected {want:?}: K + 1 maps at S / 2", last.output_shape());
        }
        ctx.check("uploading the detector")?;
        Ok(GpuDetector { cfg: cfg.clone(), ctx, kernels, steps: program.steps.clone(), weights, buffer_len, out, pixels: None, plans: Mutex::new(HashMap::new()) })
    }

    pub fn context(&self) -> &Arc<GpuContext> {
        &self.ctx
    }

    /// For tuning: every conv computes `pixels` (8 or 16) output pixels per invocation
    /// (None: 16 on rows of 16 or more, else 8). Drops the plans made so far.
    pub fn set_pixels(&mut self, pixels: Option<usize>) -> Result<()> {
        check_pixels(pixels)?;
        self.pixels = pixels;
        self.plans.lock().unwrap_or_else(|e| e.into_inner()).clear();
        Ok(())
    }

    /// The adapter the detector runs on.
    pub fn describe(&self) -> String {
        let i = &self.ctx.info;
        format!("{} ({:?}, {:?})", i.name, i.backend, i.device_type)
    }

    /// (B, 4, S, S) row-major -> heatmaps and mask logits (B, K + 1, S/2, S/2):
    /// Program::forward, one command buffer.
    pub fn forward(&self, x: &[f32], batch: usize) -> Result<Vec<f32>> {
        Ok(self.run(x, batch, false)?.0)
    }

    /// [`GpuDetector::forward`] and the decode of its K keypoint maps (not the mask),
    /// (B K) of [x, y, confidence] in heatmap pixels, as detect::heatmap::decode.
    pub fn forward_decoded(&self, x: &[f32], batch: usize) -> Result<(Vec<f32>, Vec<[f32; 3]>)> {
        let (heat, dec) = self.run(x, batch, true)?;
        Ok((heat, dec.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()))
    }

    fn run(&self, x: &[f32], batch: usize, decode: bool) -> Result<(Vec<f32>, Vec<f32>)> {
        let s = self.cfg.input;
        if x.len() != batch * 4 * s * s {
            bail!("detector forward: input has {} values, expected {} (batch {batch} x 4 channels x {s} x {s})", x.len(), batch * 4 * s * s);
        }
        if batch == 0 {
            return Ok((Vec::new(), Vec::new()));
        }
        // held for the whole run: the plan's buffers are shared by every call of its batch
        let mut plans = self.plans.lock().unwrap_or_else(|e| e.into_inner());
        if !plans.contains_key(&batch) {
            if plans.len() >= MAX_PLANS {
                plans.clear();
            }
            let plan = self.plan(batch).and_then(|p| self.ctx.check("allocating the detector's buffers").map(|_| p));
            let plan = plan.with_context(|| format!("GPU detector: buffers for a batch of {batch} crops: use a smaller batch"))?;
            plans.insert(batch, plan);
        }
        let plan = &plans[&batch];
        let ctx = &self.ctx;
        ctx.write(&plan.bufs[0], x);
        let doing = "detector forward";
        let mut enc = ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some(doing) });
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some(doing), timestamp_writes: None });
            for op in &plan.ops {
                op.record(&mut pass);
            }
            if decode {
                plan.decode.record(&mut pass);
            }
        }
        plan.rb_heat.record(&mut enc, &plan.bufs[self.out]);
        if decode {
            plan.rb_decoded.record(&mut enc, &plan.decoded);
        }
        ctx.submit_wait(enc, doing)?;
        let heat = plan.rb_heat.read(ctx)?;
        let dec = if decode { plan.rb_decoded.read(ctx)? } else { Vec::new() };
        Ok((heat, dec))
    }

    fn plan(&self, batch: usize) -> Result<Plan> {
        let ctx = &self.ctx;
        let bufs: Vec<wgpu::Buffer> = self.buffer_len.iter().enumerate().map(|(i, &n)| ctx.storage(batch * n, &format!("detector buffer {i}"))).collect::<Result<_>>()?;
        let mut ops = Vec::with_capacity(self.steps.len());
        for (i, (step, w)) in self.steps.iter().zip(&self.weights).enumerate() {
            let what = step_name(i, step);
            ops.push(match (step, w) {
                (Step::Conv(c), Some(w)) => self.kernels.conv_op(&what, c, w, &bufs[c.input], c.residual.map(|r| &bufs[r]), &bufs[c.output], batch, self.pixels)?,
                (Step::Upsample2 { input, output, add, channels, size_in }, None) => self.kernels.upsample_op(&what, &bufs[*input], &bufs[*add], &bufs[*output], batch * channels, *size_in)?,
                _ => bail!("{what}: a step and its weights disagree"),
            });
        }
        let (k, n) = (self.cfg.keypoints, self.cfg.heat_size());
        let decoded = ctx.storage(batch * k * 3, "detector decoded")?;
        let decode = self.kernels.decode_op("detector decode", &bufs[self.out], &decoded, batch, k + 1, k, n)?;
        let rb_heat = Readback::new(ctx, batch * (k + 1) * n * n, "detector heat");
        let rb_decoded = Readback::new(ctx, batch * k * 3, "detector decoded");
        ctx.check("making the detector's buffers")?;
        Ok(Plan { bufs, ops, decode, decoded, rb_heat, rb_decoded })
    }
}
