//! The score network (nn::score::ScoreNet) on the device: its weights, read from the same
//! safetensors names as the candle model, and a forward plan of linear / group-norm
//! dispatches whose buffers are made once per batch size.
//!
//! Per sub-layer: a = Linear_h(h) + tproj[time row] + cproj[cond row] (one fused matmul),
//! then GroupNorm + SiLU (fused; the second sub-layer of a block adds into h, the residual).
//! The time and condition projections are a separate "prep" part of the plan: in the
//! sampler every row of a step shares one time (so they are computed for the steps' times
//! only) and every candidate of a frame its condition (computed once per run, CondCache).

use super::device::{GpuContext, Readback};
use super::kernels::{self, groupnorm_op, linear_op, time_embed_op, Act, LinearArgs, Op, RowMap, StepTable};
use crate::nn::cond::COND_PER_POINT;
use crate::nn::score::ScoreNetConfig;
use anyhow::{bail, Context, Result};
use candle_core::{DType, Tensor};
use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

struct SubWeights {
    lin_h_w: wgpu::Buffer,
    lin_h_b: wgpu::Buffer,
    lin_t_w: wgpu::Buffer,
    lin_c_w: wgpu::Buffer,
    norm_w: wgpu::Buffer,
    norm_b: wgpu::Buffer,
    in_dim: usize,
}

/// The score network's weights on one device.
pub struct GpuScoreNet {
    pub cfg: ScoreNetConfig,
    ctx: Arc<GpuContext>,
    time_w: wgpu::Buffer,
    time_b: wgpu::Buffer,
    cond_w: wgpu::Buffer,
    cond_b: wgpu::Buffer,
    subs: Vec<SubWeights>,
    out_w: wgpu::Buffer,
    out_b: wgpu::Buffer,
    freqs: wgpu::Buffer,
}

/// Every tensor of a ScoreNet of `cfg`: name and shape.
pub fn expected_tensors(cfg: &ScoreNetConfig) -> Vec<(String, Vec<usize>)> {
    let (n3, h, e) = (3 * cfg.points, cfg.hidden, cfg.time_dim);
    let mut v = vec![
        ("time.weight".to_string(), vec![e, e]),
        ("time.bias".to_string(), vec![e]),
        ("cond.weight".to_string(), vec![h, COND_PER_POINT * cfg.points]),
        ("cond.bias".to_string(), vec![h]),
        ("out.weight".to_string(), vec![n3, h]),
        ("out.bias".to_string(), vec![n3]),
    ];
    for (name, in_dim) in sub_names(cfg) {
        v.push((format!("{name}.lin_h.weight"), vec![h, in_dim]));
        v.push((format!("{name}.lin_h.bias"), vec![h]));
        v.push((format!("{name}.lin_t.weight"), vec![h, e]));
        v.push((format!("{name}.lin_c.weight"), vec![h, h]));
        v.push((format!("{name}.norm.weight"), vec![h]));
        v.push((format!("{name}.norm.bias"), vec![h]));
    }
    v
}

/// Sub-layer prefixes in order, with their input widths.
fn sub_names(cfg: &ScoreNetConfig) -> Vec<(String, usize)> {
    let mut v = vec![("input".to_string(), 3 * cfg.points)];
    for b in 0..cfg.blocks {
        for s in 0..2 {
            v.push((format!("block{b}.sub{s}"), cfg.hidden));
        }
    }
    v
}

/// Uploads exactly the `expected` (name, shape) tensors, checking each one's presence,
/// shape, dtype and finiteness, and that nothing else is there; `origin` names the file.
pub(crate) fn upload_tensors(ctx: &GpuContext, tensors: &HashMap<String, Tensor>, expected: &[(String, Vec<usize>)], origin: &str) -> Result<HashMap<String, wgpu::Buffer>> {
    let mut bufs = HashMap::new();
    for (name, shape) in expected {
        let t = tensors.get(name).with_context(|| format!("{origin}: tensor {name:?} is missing; expected shape {shape:?}"))?;
        if t.dims() != shape.as_slice() {
            bail!("{origin}: tensor {name:?}: shape {:?}, expected {shape:?} from the config", t.dims());
        }
        if t.dtype() != DType::F32 {
            bail!("{origin}: tensor {name:?}: dtype {:?}, expected F32", t.dtype());
        }
        let v: Vec<f32> = t.flatten_all()?.to_vec1()?;
        if v.iter().any(|x| !x.is_finite()) {
            bail!("{origin}: tensor {name:?}: contains non-finite values");
        }
        bufs.insert(name.clone(), ctx.upload(&v, name)?);
    }
    if let Some(extra) = tensors.keys().find(|k| !expected.iter().any(|(n, _)| n == *k)) {
        bail!("{origin}: tensor {extra:?} is not part of the architecture in the config");
    }
    Ok(bufs)
}

impl GpuScoreNet {
    /// Uploads the tensors of a ScoreNet of `cfg` (names as in nn::score), checking each
    /// name, shape and dtype; `origin` names where they came from in errors.
    pub fn from_tensors(ctx: Arc<GpuContext>, cfg: &ScoreNetConfig, tensors: &HashMap<String, Tensor>, origin: &str) -> Result<GpuScoreNet> {
        if cfg.groups == 0 || cfg.hidden % cfg.groups != 0 {
            bail!("{origin}: arch.groups {} does not divide arch.hidden {}", cfg.groups, cfg.hidden);
        }
        if cfg.time_dim % 2 != 0 || cfg.time_dim < 2 {
            bail!("{origin}: arch.time_dim {}: expected an even number >= 2", cfg.time_dim);
        }
        let mut bufs = upload_tensors(&ctx, tensors, &expected_tensors(cfg), origin)?;
        let mut take = |n: &str| bufs.remove(n).expect("checked above");
        let subs = sub_names(cfg)
            .into_iter()
            .map(|(p, in_dim)| SubWeights {
                lin_h_w: take(&format!("{p}.lin_h.weight")),
                lin_h_b: take(&format!("{p}.lin_h.bias")),
                lin_t_w: take(&format!("{p}.lin_t.weight")),
                lin_c_w: take(&format!("{p}.lin_c.weight")),
                norm_w: take(&format!("{p}.norm.weight")),
                norm_b: take(&format!("{p}.norm.bias")),
                in_dim,
            })
            .collect();
        let freqs = ctx.upload(&kernels::time_freqs(cfg.time_dim), "time freqs")?;
        let net = GpuScoreNet {
            cfg: cfg.clone(),
            time_w: take("time.weight"),
            time_b: take("time.bias"),
            cond_w: take("cond.weight"),
            cond_b: take("cond.bias"),
            out_w: take("out.weight"),
            out_b: take("out.bias"),
            subs,
            freqs,
            ctx,
        };
        net.ctx.check("uploading the score network")?;
        Ok(net)
    }

    /// Reads a safetensors file (e.g. weights/ROBOT/lift.safetensors).
    pub fn from_safetensors(ctx: Arc<GpuContext>, cfg: &ScoreNetConfig, path: &Path) -> Result<GpuScoreNet> {
        let f = path.display().to_string();
        let tensors = crate::weights::read_safetensors(path)?;
        Self::from_tensors(ctx, cfg, &tensors, &f)
    }

    /// The variables of a candle VarMap the ScoreNet was built from.
    pub fn from_varmap(ctx: Arc<GpuContext>, cfg: &ScoreNetConfig, vm: &candle_nn::VarMap) -> Result<GpuScoreNet> {
        Self::from_tensors(ctx, cfg, &crate::weights::varmap_tensors(vm), "varmap")
    }

    pub fn context(&self) -> &Arc<GpuContext> {
        &self.ctx
    }

    /// Predicted epsilon (B, 3N) for x (B, 3N) at times t (B) given the condition (B, 3N):
    /// ScoreNet::forward without dropout, one command buffer.
    pub fn forward(&self, x: &[f32], t: &[f32], cond: &[f32]) -> Result<Vec<f32>> {
        let n3 = 3 * self.cfg.points;
        let b = t.len();
        if x.len() != b * n3 || cond.len() != b * COND_PER_POINT * self.cfg.points {
            bail!("score forward: x has {} values and cond {}, expected {} each for {b} rows of {n3}", x.len(), cond.len(), b * n3);
        }
        if b == 0 {
            return Ok(Vec::new());
        }
        let plan = NetPlan::new(self, b, b, RowMap::SAME, b, RowMap::SAME)?;
        let ctx = &self.ctx;
        ctx.write(&plan.x, x);
        ctx.write(&plan.t, t);
        ctx.write(&plan.cond, cond);
        let rb = Readback::new(ctx, b * n3, "eps");
        let steps = StepTable::new(ctx, 1);
        let ops: Vec<&Op> = plan.prep.iter().chain(&plan.step).collect();
        kernels::run_ops(ctx, &ops, &steps, 0, &[(&plan.eps, &rb)], "score network forward")?;
        rb.read(ctx)
    }
}

/// The buffers and dispatches of one batch shape: `rows` samples, `time_rows` times
/// (read by row map `time_map`), `cond_rows` conditions (read by `cond_map`).
pub struct NetPlan {
    pub rows: usize,
    /// (rows, 3N) input sample; (rows, 3N) predicted epsilon.
    pub x: wgpu::Buffer,
    pub eps: wgpu::Buffer,
    /// (time_rows) times; (cond_rows, 3N) conditions.
    pub t: wgpu::Buffer,
    pub cond: wgpu::Buffer,
    /// Time embedding, its projections, the condition's projections: run once per run.
    pub prep: Vec<Op>,
    /// x -> eps: run once per step.
    pub step: Vec<Op>,
    _keep: Vec<wgpu::Buffer>,
}

impl NetPlan {
    pub fn new(net: &GpuScoreNet, rows: usize, time_rows: usize, time_map: RowMap, cond_rows: usize, cond_map: RowMap) -> Result<NetPlan> {
        let ctx = &net.ctx;
        let cfg = &net.cfg;
        let (n3, h, e) = (3 * cfg.points, cfg.hidden, cfg.time_dim);
        let nc = COND_PER_POINT * cfg.points;
        let subs = net.subs.len();
        let x = ctx.storage(rows * n3, "x")?;
        let eps = ctx.storage(rows * n3, "eps")?;
        let hb = ctx.storage(rows * h, "h")?;
        let ab = ctx.storage(rows * h, "a")?;
        let cb = ctx.storage(rows * h, "c")?;
        let t = ctx.storage(time_rows, "t")?;
        let temb0 = ctx.storage(time_rows * e, "temb0")?;
        let temb = ctx.storage(time_rows * e, "temb")?;
        let cond = ctx.storage(cond_rows * nc, "cond")?;
        let cemb = ctx.storage(cond_rows * h, "cemb")?;
        let tproj: Vec<wgpu::Buffer> = (0..subs).map(|_| ctx.storage(time_rows * h, "tproj")).collect::<Result<_>>()?;
        let cproj: Vec<wgpu::Buffer> = (0..subs).map(|_| ctx.storage(cond_rows * h, "cproj")).collect::<Result<_>>()?;

        let lin = |label: &'static str, x: &wgpu::Buffer, w: &wgpu::Buffer, bias: Option<&wgpu::Buffer>, y: &wgpu::Buffer, m: usize, n: usize, k: usize, act: Act| {
            linear_op(ctx, label, &LinearArgs { x, w, bias, add1: None, add2: None, y, m, n, k, act })
        };
        let mut prep = vec![
            time_embed_op(ctx, "time embedding", &t, &net.freqs, &temb0, time_rows, e / 2)?,
            lin("time linear", &temb0, &net.time_w, Some(&net.time_b), &temb, time_rows, e, e, Act::Silu)?,
        ];
        for (s, sw) in net.subs.iter().enumerate() {
            prep.push(lin("lin_t", &temb, &sw.lin_t_w, None, &tproj[s], time_rows, h, e, Act::None)?);
        }
        prep.push(lin("cond linear", &cond, &net.cond_w, Some(&net.cond_b), &cemb, cond_rows, h, nc, Act::Silu)?);
        for (s, sw) in net.subs.iter().enumerate() {
            prep.push(lin("lin_c", &cemb, &sw.lin_c_w, None, &cproj[s], cond_rows, h, h, Act::None)?);
        }

        let sub = |s: usize, input: &wgpu::Buffer, out: &wgpu::Buffer, accumulate: bool| -> Result<[Op; 2]> {
            let sw = &net.subs[s];
            let l = linear_op(ctx, "lin_h", &LinearArgs {
                x: input,
                w: &sw.lin_h_w,
                bias: Some(&sw.lin_h_b),
                add1: Some((&tproj[s], time_map)),
                add2: Some((&cproj[s], cond_map)),
                y: &ab,
                m: rows,
                n: h,
                k: sw.in_dim,
                act: Act::None,
            })?;
            let g = groupnorm_op(ctx, "norm", &ab, &sw.norm_w, &sw.norm_b, out, rows, h, cfg.groups, true, accumulate)?;
            Ok([l, g])
        };
        let mut step: Vec<Op> = sub(0, &x, &hb, false)?.into();
        for b in 0..cfg.blocks {
            step.extend(sub(1 + 2 * b, &hb, &cb, false)?);
            step.extend(sub(2 + 2 * b, &cb, &hb, true)?);
        }
        step.push(lin("out", &hb, &net.out_w, Some(&net.out_b), &eps, rows, n3, h, Act::None)?);
        let mut keep = vec![hb, ab, cb, temb0, temb, cemb];
        keep.extend(tproj);
        keep.extend(cproj);
        Ok(NetPlan { rows, x, eps, t, cond, prep, step, _keep: keep })
    }
}
