//! A [`ConvNet`] on the device (`shaders/convnet.wgsl`): its weights uploaded once, one
//! plan per batch size (every value's buffer and one recorded dispatch per layer), one
//! command buffer per forward, the last value read back. Checked against the CPU forward
//! of `nn/convnet.rs` in tests/gpu_convnet.rs.
//!
//! A 1x1 stride-1 convolution is a product of the (pixels, C_in) activation with the
//! (C_out, C_in) weights, so it runs as linear.wgsl's tiled matmul (the adapter's kernel,
//! bias and activation fused): those layers hold nearly all of MobileNetV2's FLOPs, and
//! convnet.wgsl's one-output-per-invocation form spends two loads per multiply-add.

use super::device::{GpuContext, Readback};
use super::kernels::{grid_1d, linear_op, run_ops, LinearArgs, Op, StepTable};
use super::pipelines::Family;
use crate::nn::convnet::{out_size, Act, ConvNet, ConvNetConfig, Layer, Nhwc};
use anyhow::{bail, Context, Result};
use bytemuck::{Pod, Zeroable};
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// convnet.wgsl's `Params`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct Params {
    n: u32,
    h_in: u32,
    w_in: u32,
    c_in: u32,
    h_out: u32,
    w_out: u32,
    c_out: u32,
    k: u32,
    stride: u32,
    pad_top: u32,
    pad_left: u32,
    act: u32,
    has_bias: u32,
    total: u32,
    _pad: [u32; 2],
}

struct Plan {
    /// Value i's buffer (value 0: the input).
    values: Vec<wgpu::Buffer>,
    ops: Vec<Op>,
    _params: Vec<wgpu::Buffer>,
    steps: StepTable,
    rb: Readback,
    out_shape: (usize, usize, usize),
}

const MAX_PLANS: usize = 4;

pub struct GpuConvNet {
    pub cfg: ConvNetConfig,
    ctx: Arc<GpuContext>,
    /// Per layer: (weights, bias) buffers (conv and depthwise layers).
    weights: Vec<Option<(wgpu::Buffer, Option<wgpu::Buffer>)>>,
    plans: Mutex<HashMap<(usize, usize, usize), Plan>>,
}

fn act_code(a: Act) -> u32 {
    match a {
        Act::None => 0,
        Act::Relu => 1,
        Act::Relu6 => 2,
    }
}

/// The activation as linear.wgsl fuses it.
fn linear_act(a: Act) -> super::kernels::Act {
    match a {
        Act::None => super::kernels::Act::None,
        Act::Relu => super::kernels::Act::Relu,
        Act::Relu6 => super::kernels::Act::Relu6,
    }
}

impl GpuConvNet {
    pub fn new(ctx: Arc<GpuContext>, net: &ConvNet) -> Result<GpuConvNet> {
        let mut weights = Vec::new();
        for l in &net.cfg.layers {
            weights.push(match l {
                Layer::Conv { name, .. } | Layer::Depthwise { name, .. } => {
                    let w = ctx.upload(&net.weights[&format!("{name}.w")], name)?;
                    let b = net.weights.get(&format!("{name}.b")).map(|b| ctx.upload(b, name)).transpose()?;
                    Some((w, b))
                }
                _ => None,
            });
        }
        ctx.check("uploading the network's weights")?;
        Ok(GpuConvNet { cfg: net.cfg.clone(), ctx, weights, plans: Mutex::new(HashMap::new()) })
    }

    pub fn describe(&self) -> String {
        self.ctx.describe()
    }

    /// The last value for input `x` (NHWC, normalised as the network expects).
    pub fn forward(&self, x: &Nhwc) -> Result<Nhwc> {
        if x.c != 3 || x.data.len() != x.pixels() * 3 || x.pixels() == 0 {
            bail!("GPU network input: {}x{}x{}x{} with {} values; expected N x H x W x 3", x.n, x.h, x.w, x.c, x.data.len());
        }
        let key = (x.n, x.h, x.w);
        let mut plans = self.plans.lock().unwrap_or_else(|e| e.into_inner());
        if !plans.contains_key(&key) {
            if plans.len() >= MAX_PLANS {
                plans.clear();
            }
            let plan = self.plan(key).and_then(|p| self.ctx.check("allocating the network's buffers").map(|_| p));
            plans.insert(key, plan.with_context(|| format!("GPU network: buffers for {} images of {}x{}: use a smaller batch", x.n, x.h, x.w))?);
        }
        let plan = &plans[&key];
        self.ctx.write(&plan.values[0], &x.data);
        let ops: Vec<&Op> = plan.ops.iter().collect();
        let last = plan.values.last().expect("a network has layers");
        run_ops(&self.ctx, &ops, &plan.steps, 0, &[(last, &plan.rb)], "network forward")?;
        let (h, w, c) = plan.out_shape;
        Ok(Nhwc { n: x.n, h, w, c, data: plan.rb.read(&self.ctx)? })
    }

    fn plan(&self, (n, h, w): (usize, usize, usize)) -> Result<Plan> {
        let ctx = &self.ctx;
        // (h, w, c) of every value; value 0 is the input
        let shapes = self.cfg.shapes(h, w);
        let mut values = vec![ctx.storage(n * h * w * 3, "convnet input")?];
        let (mut ops, mut params) = (Vec::new(), Vec::new());
        for (i, (l, wb)) in self.cfg.layers.iter().zip(&self.weights).enumerate() {
            if let (Layer::Conv { input, k: 1, stride: 1, act, cout, .. }, Some((wbuf, bbuf))) = (l, wb) {
                let (hi, wi, ci) = shapes[*input];
                let y = ctx.storage(n * hi * wi * cout, "convnet value")?;
                let args = LinearArgs { x: &values[*input], w: wbuf, bias: bbuf.as_ref(), add1: None, add2: None, y: &y, m: n * hi * wi, n: *cout, k: ci, act: linear_act(*act) };
                ops.push(linear_op(ctx, "convnet 1x1 layer", &args).with_context(|| format!("layer {i}"))?);
                values.push(y);
                continue;
            }
            let (ho, wo, _) = shapes[i + 1];
            let (entry, input, p) = match l {
                Layer::Conv { input, k, stride, pad, act, cout, .. } | Layer::Depthwise { input, k, stride, pad, act, channels: cout, .. } => {
                    let (hi, wi, ci) = shapes[*input];
                    let (pt, pl) = (out_size(hi, *k, *stride, *pad).1, out_size(wi, *k, *stride, *pad).1);
                    let entry = if matches!(l, Layer::Conv { .. }) { "conv_nhwc" } else { "depthwise_nhwc" };
                    let has_bias = wb.as_ref().is_some_and(|(_, b)| b.is_some()) as u32;
                    let p = Params { n: n as u32, h_in: hi as u32, w_in: wi as u32, c_in: ci as u32, h_out: ho as u32, w_out: wo as u32, c_out: *cout as u32, k: *k as u32, stride: *stride as u32, pad_top: pt as u32, pad_left: pl as u32, act: act_code(*act), has_bias, total: (n * ho * wo * cout) as u32, _pad: [0; 2] };
                    (entry, *input, p)
                }
                Layer::Add { a, .. } => {
                    let (hh, ww, c) = shapes[*a];
                    ("add_nhwc", *a, Params { n: n as u32, h_in: hh as u32, w_in: ww as u32, c_in: c as u32, h_out: hh as u32, w_out: ww as u32, c_out: c as u32, total: (n * hh * ww * c) as u32, ..Params::zeroed() })
                }
                Layer::Upsample2 { input } => {
                    let (hi, wi, c) = shapes[*input];
                    ("upsample2_nhwc", *input, Params { n: n as u32, h_in: hi as u32, w_in: wi as u32, c_in: c as u32, h_out: ho as u32, w_out: wo as u32, c_out: c as u32, total: (n * ho * wo * c) as u32, ..Params::zeroed() })
                }
            };
            let total = p.total as usize;
            let y = ctx.storage(total, "convnet value")?;
            let pb = ctx.uniform(&p, "convnet params");
            let dummy = &ctx.dummy;
            let (wbuf, bbuf) = match (l, wb) {
                (Layer::Add { b, .. }, _) => (&values[*b], dummy),
                (_, Some((wbuf, bbuf))) => (wbuf, bbuf.as_ref().unwrap_or(dummy)),
                _ => (dummy, dummy),
            };
            ops.push(Op::new(ctx, "convnet layer", Family::ConvNet, entry, &[], &[&values[input], wbuf, bbuf, &y, &pb], grid_1d(total)).with_context(|| format!("layer {i}"))?);
            params.push(pb);
            values.push(y);
        }
        let out_shape = *shapes.last().expect("a network has layers");
        let rb = Readback::new(ctx, n * out_shape.0 * out_shape.1 * out_shape.2, "convnet out");
        Ok(Plan { values, ops, _params: params, steps: StepTable::new(ctx, 1), rb, out_shape })
    }
}
