//! The GPU joint-angle network against candle's AngleNet::forward on the shipped Panda
//! weights, at awkward row counts.

use super::{rand_vec, tensor, values, Check};
use crate::gpu::{GpuAngleNet, GpuContext};
use crate::lift::builtin_weights_dir;
use crate::nn::angles::{AngleConfig, AngleNet};
use crate::robot::{PackageMap, RobotModel};
use crate::weights::{load_into, paths, read_config};
use anyhow::{bail, Result};
use candle_core::{DType, Device};
use candle_nn::{VarBuilder, VarMap};
use rand::{rngs::StdRng, SeedableRng};
use std::sync::Arc;

pub fn all(ctx: &Arc<GpuContext>) -> Result<Vec<Check>> {
    Ok(vec![forward(ctx)?])
}

/// The shipped angle network in candle, and 3N for the built-in Panda.
pub fn candle_net() -> Result<(AngleNet, usize)> {
    let robot = RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default())?;
    let (aj, as_) = paths(&builtin_weights_dir(), "angles");
    let cfg: AngleConfig = read_config(&aj)?;
    if cfg.arch.points != robot.keypoints.len() {
        bail!("{}: arch.points {}, expected the Panda's {} keypoints", aj.display(), cfg.arch.points, robot.keypoints.len());
    }
    let vm = VarMap::new();
    let net = AngleNet::new(&cfg.arch, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu))?;
    load_into(&vm, &as_)?;
    Ok((net, 3 * robot.keypoints.len()))
}

pub fn reference(net: &AngleNet, x: &[f32], rows: usize, n3: usize) -> Result<Vec<f32>> {
    values(&net.forward(&tensor(x, &[rows, n3])?)?)
}

/// Base-frame points in metres, as AngleFrame::input makes them (the Panda reaches ~1 m).
pub fn rand_input(rng: &mut StdRng, rows: usize, n3: usize) -> Vec<f32> {
    rand_vec(rng, rows * n3, -1.0, 1.0)
}

/// Rows 1, 7, 33, 70; error max |a - b| / max |b|.
pub fn forward(ctx: &Arc<GpuContext>) -> Result<Check> {
    let mut c = Check::new("angle network forward (shipped weights)");
    let (net, n3) = candle_net()?;
    let gpu = GpuAngleNet::load(ctx.clone(), &builtin_weights_dir())?;
    c.require("config", gpu.cfg == net.cfg, || format!("GPU config {:?}, candle config {:?}", gpu.cfg, net.cfg));
    let mut rng = StdRng::seed_from_u64(1);
    for rows in [1, 7, 33, 70] {
        let x = rand_input(&mut rng, rows, n3);
        let want = reference(&net, &x, rows, n3)?;
        let got = gpu.forward(&x, rows)?;
        c.case(format!("rows {rows}"), super::rel_to_scale(&got, &want, 0.1)?, 1e-4);
    }
    Ok(c)
}
