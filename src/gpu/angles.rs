//! The joint-angle network (nn::angles::AngleNet) on the device: its weights, read from
//! the same safetensors names as the candle model (`fc{i}.weight`, `fc{i}.bias`), and a
//! forward plan of linear dispatches with GELU fused into every layer but the last
//! (candle's `gelu`, the tanh approximation: math.wgsl `gelu_f`).
//!
//! Returns the raw outputs (rows, dof); the tanh mapping into the joint limits
//! (AngleFrame::joints) stays on the CPU. Buffers, bind groups and the read-back are made
//! once per row count and reused; each forward is one command buffer.

use super::device::{GpuContext, Readback};
use super::kernels::{linear_op, Act, LinearArgs, Op, StepTable};
use crate::nn::angles::{AngleConfig, AngleNetConfig};
use crate::weights::{paths, read_config};
use anyhow::{bail, Context, Result};
use candle_core::Tensor;
use std::collections::HashMap;
use std::path::Path;
use std::sync::{Arc, Mutex};

/// One Linear layer on the device.
struct LayerWeights {
    /// (out, in): candle's Linear weight layout.
    w: wgpu::Buffer,
    /// (out)
    b: wgpu::Buffer,
    in_dim: usize,
    out_dim: usize,
}

/// The buffers and dispatches of one row count.
struct AnglePlan {
    /// (rows, 3N) network input.
    x: wgpu::Buffer,
    /// (rows, dof) raw outputs.
    y: wgpu::Buffer,
    /// Layer i: y_i = act(x_i W_i^T + b_i), x_0 = x, x_{i+1} = y_i, y_last = y.
    ops: Vec<Op>,
    /// (rows, hidden[i]) activations between layers, kept alive for the bind groups.
    _hidden: Vec<wgpu::Buffer>,
    /// linear.wgsl binds a step table (group 1); one default entry here.
    steps: StepTable,
    rb: Readback,
}

/// Row-count plans kept at once (a plan holds every buffer of its row count).
const MAX_PLANS: usize = 8;

/// The joint-angle network's weights on one device, and plans per row count.
pub struct GpuAngleNet {
    pub cfg: AngleNetConfig,
    ctx: Arc<GpuContext>,
    layers: Vec<LayerWeights>,
    plans: Mutex<HashMap<usize, AnglePlan>>,
}

/// Layer widths: 3N, hidden..., dof.
fn dims(cfg: &AngleNetConfig) -> Vec<usize> {
    let mut d = vec![3 * cfg.points];
    d.extend(&cfg.hidden);
    d.push(cfg.dof);
    d
}

/// Every tensor of an AngleNet of `cfg`: name and shape.
pub fn expected_tensors(cfg: &AngleNetConfig) -> Vec<(String, Vec<usize>)> {
    dims(cfg)
        .windows(2)
        .enumerate()
        .flat_map(|(i, w)| [(format!("fc{i}.weight"), vec![w[1], w[0]]), (format!("fc{i}.bias"), vec![w[1]])])
        .collect()
}

impl GpuAngleNet {
    /// `dir/angles.json` + `dir/angles.safetensors`, as LiftModels::load reads them.
    pub fn load(ctx: Arc<GpuContext>, weights_dir: &Path) -> Result<GpuAngleNet> {
        let (aj, as_) = paths(weights_dir, "angles");
        let cfg: AngleConfig = read_config(&aj)?;
        if cfg.arch.points != cfg.points.len() {
            bail!("{}: arch.points is {}, but points lists {} model points", aj.display(), cfg.arch.points, cfg.points.len());
        }
        if cfg.arch.dof != cfg.joints.len() {
            bail!("{}: arch.dof is {}, but joints lists {} joints", aj.display(), cfg.arch.dof, cfg.joints.len());
        }
        let f = as_.display().to_string();
        let tensors = crate::weights::read_safetensors(&as_)?;
        Self::from_tensors(ctx, &cfg.arch, &tensors, &f).with_context(|| format!("loading the angle network of {}", aj.display()))
    }

    /// Uploads the tensors of an AngleNet of `cfg` (names as in nn::angles), checking each
    /// name, shape and dtype; `origin` names where they came from in errors.
    pub fn from_tensors(ctx: Arc<GpuContext>, cfg: &AngleNetConfig, tensors: &HashMap<String, Tensor>, origin: &str) -> Result<GpuAngleNet> {
        if cfg.points == 0 || cfg.dof == 0 || cfg.hidden.contains(&0) {
            bail!("{origin}: arch {cfg:?}: expected points, dof and every hidden width >= 1");
        }
        let mut bufs = super::score::upload_tensors(&ctx, tensors, &expected_tensors(cfg), origin)?;
        let mut take = |n: &str| bufs.remove(n).expect("checked above");
        let layers = dims(cfg)
            .windows(2)
            .enumerate()
            .map(|(i, w)| LayerWeights { w: take(&format!("fc{i}.weight")), b: take(&format!("fc{i}.bias")), in_dim: w[0], out_dim: w[1] })
            .collect();
        ctx.check("uploading the angle network")?;
        Ok(GpuAngleNet { cfg: cfg.clone(), ctx, layers, plans: Mutex::new(HashMap::new()) })
    }

    /// The variables of a candle VarMap the AngleNet was built from.
    pub fn from_varmap(ctx: Arc<GpuContext>, cfg: &AngleNetConfig, vm: &candle_nn::VarMap) -> Result<GpuAngleNet> {
        Self::from_tensors(ctx, cfg, &crate::weights::varmap_tensors(vm), "varmap")
    }

    pub fn context(&self) -> &Arc<GpuContext> {
        &self.ctx
    }

    /// Raw outputs (rows, dof) for x (rows, 3N), row-major: AngleNet::forward, one command
    /// buffer.
    pub fn forward(&self, x: &[f32], rows: usize) -> Result<Vec<f32>> {
        let n3 = 3 * self.cfg.points;
        if x.len() != rows * n3 {
            bail!("angle network forward: x has {} values, expected {} ({rows} rows of 3 x {} points)", x.len(), rows * n3, self.cfg.points);
        }
        if rows == 0 {
            return Ok(Vec::new());
        }
        // held for the whole run: the plan's buffers are shared by every call of its rows
        let mut plans = self.plans.lock().unwrap_or_else(|e| e.into_inner());
        if !plans.contains_key(&rows) {
            if plans.len() >= MAX_PLANS {
                plans.clear();
            }
            let plan = self.plan(rows).and_then(|p| self.ctx.check("allocating the angle network's buffers").map(|_| p));
            plans.insert(rows, plan.with_context(|| format!("GPU angle network: buffers for a batch of {rows} rows: use a smaller --batch or --k"))?);
        }
        let plan = &plans[&rows];
        let ctx = &self.ctx;
        ctx.write(&plan.x, x);
        let ops: Vec<&Op> = plan.ops.iter().collect();
        super::kernels::run_ops(ctx, &ops, &plan.steps, 0, &[(&plan.y, &plan.rb)], "angle network forward")?;
        plan.rb.read(ctx)
    }

    fn plan(&self, rows: usize) -> Result<AnglePlan> {
        let ctx = &self.ctx;
        let last = self.layers.len() - 1;
        // (rows, 3N)
        let x = ctx.storage(rows * 3 * self.cfg.points, "angles x")?;
        // (rows, dof)
        let y = ctx.storage(rows * self.cfg.dof, "angles y")?;
        // (rows, hidden[i]) for each hidden layer
        let hidden: Vec<wgpu::Buffer> = self.cfg.hidden.iter().map(|&h| ctx.storage(rows * h, "angles h")).collect::<Result<_>>()?;
        let mut ops = Vec::with_capacity(self.layers.len());
        for (i, l) in self.layers.iter().enumerate() {
            let input = if i == 0 { &x } else { &hidden[i - 1] };
            let output = if i == last { &y } else { &hidden[i] };
            ops.push(linear_op(ctx, "angle layer", &LinearArgs {
                x: input,     // (rows, in_dim)
                w: &l.w,      // (out_dim, in_dim)
                bias: Some(&l.b), // (out_dim)
                add1: None,
                add2: None,
                y: output,    // (rows, out_dim)
                m: rows,
                n: l.out_dim,
                k: l.in_dim,
                act: if i == last { Act::None } else { Act::Gelu },
            })?);
        }
        Ok(AnglePlan { rb: Readback::new(ctx, rows * self.cfg.dof, "angles out"), steps: StepTable::new(ctx, 1), x, y, ops, _hidden: hidden })
    }
}
