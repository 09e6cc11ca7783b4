//! The trained lifting models of one robot, loaded from a weights folder.

use crate::infer::angles::AngleInfer;
use crate::infer::score::ScoreInfer;
use crate::nn::angles::{AngleConfig, AngleFrame, AngleNet, AngleNetConfig};
use crate::nn::regress::{RegressConfig, RegressNet};
use crate::nn::score::{LiftConfig, ScoreNet, ScoreNetConfig};
use crate::robot::RobotModel;
use crate::weights::{inference_vb, paths, read_config};
use anyhow::{bail, Result};
use candle_core::{DType, Device};
use candle_nn::{VarBuilder, VarMap};
use std::path::{Path, PathBuf};

/// Where the score network and the sampler run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Backend {
    /// On the CPU: the DDIM sampler on flat buffers (`infer::score`, checked against
    /// candle, the reference), the ODE sampler and the angle network in candle.
    Cpu,
    /// The WGSL kernels through wgpu.
    Gpu,
    /// `gpu` when a hardware adapter exists (software adapters such as lavapipe are for
    /// tests), else `cpu`, saying which on stderr.
    Auto,
}

pub struct LiftModels {
    /// The score network in candle: the reference, and the ODE sampler's.
    pub score: ScoreNet,
    /// The same weights flat, for the CPU DDIM sampler (`diffusion::ddim_sample_flat`).
    pub score_flat: ScoreInfer,
    /// The same score network on the GPU, when the GPU backend was chosen.
    pub gpu: Option<crate::gpu::GpuSampler>,
    /// The same angle network on the GPU, when the GPU backend was chosen.
    pub gpu_angles: Option<crate::gpu::GpuAngleNet>,
    pub lift_cfg: LiftConfig,
    pub angles: AngleNet,
    /// The same angle network flat, for the CPU lifter.
    pub angles_flat: AngleInfer,
    pub angle_cfg: AngleConfig,
    pub angle_frame: AngleFrame,
    pub device: Device,
    /// The regression baseline, when it replaces the diffusion sampler (one answer per
    /// frame instead of K candidates; the angle network and fitting behind it unchanged).
    pub regress: Option<(RegressNet, RegressConfig)>,
}

/// The shipped weights of the built-in Panda.
pub fn builtin_weights_dir() -> PathBuf {
    crate::util::data_root().join("weights/panda")
}

impl LiftModels {
    /// Randomly initialised models of the given sizes (benchmarks of architectures that
    /// were never trained, e.g. the paper's).
    pub fn random(robot: &RobotModel, arch: ScoreNetConfig, angle_arch: AngleNetConfig) -> Result<LiftModels> {
        Self::random_on(robot, arch, angle_arch, Backend::Cpu)
    }

    /// As [`LiftModels::random`], the sampler on the chosen backend (the same random
    /// weights on both).
    pub fn random_on(robot: &RobotModel, arch: ScoreNetConfig, angle_arch: AngleNetConfig, backend: Backend) -> Result<LiftModels> {
        let device = Device::Cpu;
        let points: Vec<Vec<String>> = robot.keypoints.points.iter().map(|p| p.names.clone()).collect();
        let (score, vm) = build_net(&device, None, |vb| ScoreNet::new(&arch, vb))?;
        let score_flat = ScoreInfer::from_tensors(&arch, &crate::weights::varmap_tensors(&vm), Path::new("random weights"))?;
        let (norm_mean, norm_std) = ([0.0, 0.0, 2.0], [0.2, 0.2, 0.6]);
        let ctx = gpu_context(backend)?;
        let gpu = match &ctx {
            Some(ctx) => Some(crate::gpu::GpuSampler::new(crate::gpu::GpuScoreNet::from_varmap(ctx.clone(), &arch, &vm)?, norm_mean, norm_std)),
            None => None,
        };
        let (angles, vm) = build_net(&device, None, |vb| AngleNet::new(&angle_arch, vb))?;
        let angles_flat = AngleInfer::from_tensors(&angle_arch, &crate::weights::varmap_tensors(&vm), Path::new("random weights"))?;
        let gpu_angles = ctx.map(|ctx| crate::gpu::GpuAngleNet::from_varmap(ctx, &angle_arch, &vm)).transpose()?;
        let lift_cfg = LiftConfig {
            kind: "lift".into(),
            points: points.clone(),
            arch,
            norm_mean,
            norm_std,
            schedule: Default::default(),
            cond: Default::default(),
            training: Default::default(),
        };
        let angle_cfg = AngleConfig { kind: "angles".into(), points, joints: robot.chain.dof_names(), arch: angle_arch, training: Default::default() };
        Ok(LiftModels { score, score_flat, gpu, gpu_angles, lift_cfg, angles, angles_flat, angle_cfg, angle_frame: AngleFrame::new(robot), device, regress: None })
    }

    /// Loads `dir/lift.{json,safetensors}` and `dir/angles.{json,safetensors}` and checks
    /// that they were made for `robot`'s keypoints and joints.
    pub fn load(dir: &Path, robot: &RobotModel) -> Result<LiftModels> {
        Self::load_mixed(dir, dir, robot)
    }

    /// The score network of `lift_dir` with the angle network of `angles_dir` (models
    /// trained for an ablation share the shipped angle network).
    pub fn load_mixed(lift_dir: &Path, angles_dir: &Path, robot: &RobotModel) -> Result<LiftModels> {
        let device = Device::Cpu;
        let (lj, ls) = paths(lift_dir, "lift");
        let lift_cfg: LiftConfig = read_config(&lj)?;
        check_points(&lj, &lift_cfg.points, lift_cfg.arch.points, robot)?;
        check_norm(&lj, &lift_cfg.norm_std)?;
        if lift_cfg.arch.hidden % lift_cfg.arch.groups != 0 || lift_cfg.arch.groups == 0 {
            bail!("{}: arch.groups: expected a divisor of arch.hidden", lj.display());
        }
        let (score, vm) = build_net(&device, Some(&ls), |vb| ScoreNet::new(&lift_cfg.arch, vb))?;
        let score_flat = ScoreInfer::from_tensors(&lift_cfg.arch, &crate::weights::varmap_tensors(&vm), &ls)?;
        let (aj, as_) = paths(angles_dir, "angles");
        let angle_cfg: AngleConfig = read_config(&aj)?;
        check_points(&aj, &angle_cfg.points, angle_cfg.arch.points, robot)?;
        if angle_cfg.joints != robot.chain.dof_names() || angle_cfg.arch.dof != robot.dof() {
            bail!("{}: joints: the model predicts {:?}, the robot estimates {:?}", aj.display(), angle_cfg.joints, robot.chain.dof_names());
        }
        let (angles, vm) = build_net(&device, Some(&as_), |vb| AngleNet::new(&angle_cfg.arch, vb))?;
        let angles_flat = AngleInfer::from_tensors(&angle_cfg.arch, &crate::weights::varmap_tensors(&vm), &as_)?;
        Ok(LiftModels { score, score_flat, gpu: None, gpu_angles: None, lift_cfg, angles, angles_flat, angle_cfg, angle_frame: AngleFrame::new(robot), device, regress: None })
    }

    /// Puts the regression baseline of `dir/regress.{json,safetensors}` in the sampler's
    /// place.
    pub fn with_regressor(mut self, dir: &Path, robot: &RobotModel) -> Result<LiftModels> {
        let (rj, rs) = paths(dir, "regress");
        let cfg: RegressConfig = read_config(&rj)?;
        check_points(&rj, &cfg.points, cfg.arch.points, robot)?;
        check_norm(&rj, &cfg.norm_std)?;
        let (net, _) = build_net(&self.device, Some(&rs), |vb| RegressNet::new(&cfg.arch, vb))?;
        self.regress = Some((net, cfg));
        self.gpu = None;
        Ok(self)
    }

    /// Loads as [`LiftModels::load`] and puts the sampler on the chosen backend.
    pub fn load_on(dir: &Path, robot: &RobotModel, backend: Backend) -> Result<LiftModels> {
        Self::load_on_context(dir, robot, gpu_context(backend)?)
    }

    /// As [`LiftModels::load_on`] with the context already chosen (None: the CPU), so that
    /// several stages can share one device.
    pub fn load_on_context(dir: &Path, robot: &RobotModel, ctx: Option<std::sync::Arc<crate::gpu::GpuContext>>) -> Result<LiftModels> {
        let mut m = LiftModels::load(dir, robot)?;
        if let Some(ctx) = ctx {
            m.gpu = Some(crate::gpu::GpuSampler::load(ctx.clone(), dir)?.0);
            m.gpu_angles = Some(crate::gpu::GpuAngleNet::load(ctx, dir)?);
        }
        Ok(m)
    }
}

/// A network from its weights file (built straight from the file's tensors, so a config
/// asking for a huge network fails at its first tensor instead of allocating it), or
/// freshly initialised when there is no file (built again on detached copies for
/// inference). The VarMap comes back for uploads to the GPU.
fn build_net<T>(device: &Device, weights: Option<&Path>, make: impl Fn(VarBuilder) -> candle_core::Result<T>) -> Result<(T, VarMap)> {
    match weights {
        Some(path) => crate::weights::build_from_file(path, device, make),
        None => {
            let vm = VarMap::new();
            make(VarBuilder::from_varmap(&vm, DType::F32, device))?;
            Ok((make(inference_vb(&vm, device))?, vm))
        }
    }
}

/// A weights config must name the robot's model points, in order.
fn check_points(path: &Path, points: &[Vec<String>], arch_points: usize, robot: &RobotModel) -> Result<()> {
    let names: Vec<Vec<String>> = robot.keypoints.points.iter().map(|p| p.names.clone()).collect();
    if points != names.as_slice() || arch_points != names.len() {
        bail!("{}: points: the model was made for keypoints {:?}, the robot has {:?}", path.display(), points, names);
    }
    Ok(())
}

fn check_norm(path: &Path, std: &[f64; 3]) -> Result<()> {
    if std.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
        bail!("{}: norm_std: expected three finite numbers > 0", path.display());
    }
    Ok(())
}

/// The GPU context the backend choice asks for (None: the CPU), saying which on stderr.
pub fn gpu_context(backend: Backend) -> Result<Option<std::sync::Arc<crate::gpu::GpuContext>>> {
    let ctx = match backend {
        Backend::Cpu => return Ok(None),
        Backend::Gpu => crate::gpu::GpuContext::new()?,
        Backend::Auto => match crate::gpu::GpuContext::new() {
            Ok(ctx) if ctx.info.device_type != wgpu::DeviceType::Cpu => ctx,
            Ok(ctx) => {
                eprintln!("backend: cpu (the only adapter, {}, is a software one)", ctx.info.name);
                return Ok(None);
            }
            Err(_) => {
                eprintln!("backend: cpu (no GPU adapter found)");
                return Ok(None);
            }
        },
    };
    eprintln!("backend: gpu ({})", ctx.info.name);
    Ok(Some(std::sync::Arc::new(ctx)))
}
