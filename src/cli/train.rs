//! `train-lift`, `train-angles`.

use super::{command_line, RobotArgs};
use anyhow::Result;
use robokeygen::data::synth::CameraRig;
use robokeygen::diffusion::VpSchedule;
use robokeygen::nn::angles::AngleNetConfig;
use robokeygen::nn::cond::CondSpace;
use robokeygen::nn::regress::RegressNetConfig;
use robokeygen::nn::score::ScoreNetConfig;
use robokeygen::train::regress::{train_regress as run_regress, RegressTraining};
use robokeygen::train::angles::{train_angles as run_angles, AngleTraining};
use robokeygen::train::batch::CondAugment;
use robokeygen::train::lift::{train_lift as run_lift, LiftTraining, LiftValidation, LossWeight};
use robokeygen::train::Engine;
use robokeygen::train::TrainOptions;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct CommonTrain {
    #[command(flatten)]
    pub robot: RobotArgs,
    #[arg(long, default_value_t = 6000)]
    pub steps: usize,
    #[arg(long, default_value_t = 1024)]
    pub batch: usize,
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Where the weights go (NAME.safetensors + NAME.json).
    #[arg(long, default_value = "weights/panda")]
    pub out: PathBuf,
    /// Checkpoints and loss log.
    #[arg(long, default_value = "runs/train")]
    pub work_dir: PathBuf,
    #[arg(long, default_value_t = 250)]
    pub ckpt_every: usize,
    /// Continue from the checkpoint in --work-dir.
    #[arg(long)]
    pub resume: bool,
    /// Stop after this many steps (at most --steps), writing the weights as at the end,
    /// while the learning rate follows the schedule of --steps: a run longer than a session
    /// stops here and goes on later with --resume (same command, without --stop-at).
    #[arg(long)]
    pub stop_at: Option<usize>,
    /// Threads for candle's CPU kernels (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Decay of the weights' moving average (the shipped weights are the average). Step s
    /// uses min(d, (1 + s) / (10 + s)): a warm-up that averages about the last ninth of the
    /// steps, until that is more than the 1 / (1 - d) steps d keeps (the paper: 0.9999,
    /// which the warm-up governs for the first 90,000 steps).
    #[arg(long, default_value_t = 0.999, value_parser = decay)]
    pub ema_decay: f64,
}

/// A network on pretrained features to train (train-detector, train-segmenter).
#[derive(clap::Args, Debug)]
pub struct BackboneArgs {
    /// Train on pretrained features: DIR/NAME of a converted network (e.g.
    /// weights/movenet/movenet-lightning-features, scripts/fetch-movenet.sh) gets a new 1x1
    /// head (the detector's K + 1 maps, the segmenter's one) and is trained whole (RGB
    /// input; --stem, --widths and --head unused). With --init, the config beside the file
    /// says whether it is one.
    #[arg(long, value_name = "DIR/NAME")]
    pub backbone: Option<PathBuf>,
    /// Append a branch of this many channels that gives the maps at half the stride, from
    /// the backbone's finer features (`ConvNet::with_fine_head`; it starts as the old maps
    /// up-sampled). For a network on pretrained features; 0: none.
    #[arg(long, default_value_t = 0)]
    pub fine_head: usize,
    /// Keep the first N layers of the network on pretrained features as they start (e.g.
    /// 62: MoveNet's whole MobileNetV2 trunk, so that features learnt from real photographs
    /// are not re-learnt from renders); their backward pass is skipped. 0: train every layer.
    #[arg(long, default_value_t = 0, value_name = "N")]
    pub freeze_layers: usize,
}

impl BackboneArgs {
    /// `--freeze-layers`, refused without a network on pretrained features to freeze.
    pub fn frozen_prefix(&self, pretrained: bool) -> Result<usize> {
        if self.freeze_layers > 0 && !pretrained {
            anyhow::bail!("--freeze-layers {}: only a network on pretrained features (--backbone, or an --init trained on one) has layers to keep", self.freeze_layers);
        }
        Ok(self.freeze_layers)
    }

    /// `net` with the fine branch when one is asked for (unchanged if it has one).
    pub fn with_fine_head(&self, net: robokeygen::nn::convnet::ConvNet, seed: u64) -> Result<robokeygen::nn::convnet::ConvNet> {
        if self.fine_head == 0 {
            return Ok(net);
        }
        net.with_fine_head(self.fine_head, seed.wrapping_add(1))
    }
}

/// A decay in [0, 1).
fn decay(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(d) if (0.0..1.0).contains(&d) => Ok(d),
        _ => Err(format!("expected a number in [0, 1), e.g. 0.999; got {s}")),
    }
}

impl CommonTrain {
    pub fn options(&self) -> TrainOptions {
        if let Some(t) = self.threads {
            std::env::set_var("RAYON_NUM_THREADS", t.to_string());
        }
        TrainOptions {
            resume: self.resume,
            stop_at: self.stop_at,
            command: command_line(),
            ema_decay: self.ema_decay,
            ..TrainOptions::with_defaults(self.steps, self.batch, self.lr, self.seed, self.work_dir.clone(), self.ckpt_every)
        }
    }
}

/// [`CommonTrain::options`] of a run that may start from an earlier run's `NAME.safetensors`
/// (`init`): the runs recorded in its `NAME.json` beside it are carried into the new
/// record, so the weights name their whole chain of commands.
pub fn options_continuing(c: &CommonTrain, init: Option<&std::path::Path>, name: &str) -> Result<TrainOptions> {
    let mut opts = c.options();
    if let Some(json) = init.map(|i| i.with_file_name(format!("{name}.json"))).filter(|j| j.is_file()) {
        opts.started_from = robokeygen::weights::TrainRecord::chain_of(&json)?;
    }
    Ok(opts)
}

#[derive(clap::Args, Debug)]
pub struct TrainLiftArgs {
    #[command(flatten)]
    pub common: CommonTrain,
    #[arg(long, default_value_t = 512)]
    pub hidden: usize,
    #[arg(long, default_value_t = 128)]
    pub time_dim: usize,
    #[arg(long, default_value_t = 2)]
    pub blocks: usize,
    #[arg(long, default_value_t = 0.0)]
    pub dropout: f32,
    #[command(flatten)]
    pub data: LiftData,
    /// Start from an earlier run's lift.safetensors (same architecture), e.g. the weights
    /// a session committed, to continue a run on a new machine.
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// Which implementation computes the steps: the hand-written pass (fast) or candle's
    /// autograd (the reference).
    #[arg(long, value_enum, default_value_t = EngineArg::Backprop)]
    pub engine: EngineArg,
    /// A DREAM keypoint folder never trained on (`robokeygen synth-keypoints`): the EMA
    /// weights' no-refine AUC and ADD (the paper's pipeline, shipped angle network) go to
    /// WORK_DIR/lift.val.jsonl every --val-every steps, with the run's wall and CPU seconds.
    #[arg(long)]
    pub val_data: Option<PathBuf>,
    #[arg(long, default_value_t = 250)]
    pub val_every: usize,
    /// Candidates and DDIM steps of the validation runs.
    #[arg(long, default_value_t = 10)]
    pub val_k: usize,
    #[arg(long, default_value_t = 20)]
    pub val_steps: usize,
    /// The angle network the validation lifts with (a folder holding angles.*); default: the
    /// shipped Panda's. Another robot's run names its own (`train-robot` does).
    #[arg(long)]
    pub val_angles: Option<PathBuf>,
    /// Weight of each sample's noise error by its time: uniform (plain MSE) or the paper's
    /// lambda(t) = beta(t) (normalised to mean 1).
    #[arg(long, value_enum, default_value_t = LossWeight::Uniform)]
    pub loss_weight: LossWeight,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum EngineArg {
    Backprop,
    Candle,
}

impl EngineArg {
    pub fn engine(self) -> Engine {
        match self {
            EngineArg::Backprop => Engine::Backprop,
            EngineArg::Candle => Engine::Candle,
        }
    }
}

/// What the lifting networks are trained on.
#[derive(clap::Args, Debug)]
pub struct LiftData {
    /// Max 2D training noise, pixels per 640 px of width.
    #[arg(long, default_value_t = 3.0)]
    pub noise_px: f64,
    /// Training camera: a preset (e.g. train65, the paper's single camera) or `random`
    /// (random intrinsics over horizontal FOV 50..100 deg, the shipped model).
    #[arg(long, default_value = "random")]
    pub camera: String,
    /// Condition space: NCCS, or raw pixels divided by --pixel-scale (the paper's
    /// "w/o NCCS" ablation).
    #[arg(long, value_enum, default_value_t = CondArg::Nccs)]
    pub cond: CondArg,
    #[arg(long, default_value_t = 640.0)]
    pub pixel_scale: f64,
    /// Share of training samples that keep only the metric (DREAM) keypoints, so that the
    /// network lifts from those alone (the paper trains on full sets only: 0).
    #[arg(long, default_value_t = CondAugment::default().p_metric_only, value_parser = share)]
    pub p_metric_only: f64,
    /// Share of training samples with random keypoint drop (each point dropped with
    /// probability U(0, 0.5)), for occluded or missed points (the paper: 0).
    #[arg(long, default_value_t = CondAugment::default().p_random_drop, value_parser = share)]
    pub p_random_drop: f64,
    /// Probability that a keypoint with a look-alike (robot.json's `twin`) is given at
    /// its twin's projection, as the detector swaps sides (0: never, the shipped model).
    #[arg(long, default_value_t = CondAugment::default().p_twin_swap, value_parser = share)]
    pub p_twin_swap: f64,
}

/// A share in [0, 1].
fn share(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(d) if (0.0..=1.0).contains(&d) => Ok(d),
        _ => Err(format!("expected a share in [0, 1], e.g. 0.3; got {s}")),
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum CondArg {
    Nccs,
    Pixels,
}

impl LiftData {
    pub fn rig(&self) -> Result<CameraRig> {
        CameraRig::from_camera_arg(&self.camera)
    }
    pub fn cond(&self) -> Result<CondSpace> {
        match self.cond {
            CondArg::Nccs => Ok(CondSpace::Nccs),
            CondArg::Pixels if self.pixel_scale.is_finite() && self.pixel_scale > 0.0 => Ok(CondSpace::Pixels { scale: self.pixel_scale }),
            CondArg::Pixels => anyhow::bail!("--pixel-scale {}: expected a number > 0", self.pixel_scale),
        }
    }
    pub fn augment(&self) -> Result<CondAugment> {
        if self.p_metric_only + self.p_random_drop > 1.0 {
            anyhow::bail!("--p-metric-only {} + --p-random-drop {}: expected shares that sum to at most 1", self.p_metric_only, self.p_random_drop);
        }
        Ok(CondAugment { noise_px_max: self.noise_px, p_metric_only: self.p_metric_only, p_random_drop: self.p_random_drop, p_twin_swap: self.p_twin_swap })
    }
}

pub fn train_lift(a: TrainLiftArgs) -> Result<()> {
    let robot = a.common.robot.load()?;
    let arch = ScoreNetConfig { points: robot.keypoints.len(), hidden: a.hidden, time_dim: a.time_dim, blocks: a.blocks, groups: 32, dropout: a.dropout };
    let t = LiftTraining {
        arch,
        schedule: VpSchedule::default(),
        rig: a.data.rig()?,
        augment: a.data.augment()?,
        cond: a.data.cond()?,
        opts: options_continuing(&a.common, a.init.as_deref(), "lift")?,
        engine: a.engine.engine(),
        init: a.init.clone(),
        loss_weight: a.loss_weight,
        validation: a.val_data.clone().map(|data| LiftValidation { data, every: a.val_every, k: a.val_k, steps: a.val_steps, angles: a.val_angles.clone().unwrap_or_else(robokeygen::lift::builtin_weights_dir) }),
    };
    let cfg = run_lift(&robot, &t, &a.common.out)?.cfg;
    outln!("lift: {} steps, final loss {:.5}, {:.0} s -> {}", cfg.training.steps, cfg.training.final_loss, cfg.training.wall_s, a.common.out.display());
    Ok(())
}

#[derive(clap::Args, Debug)]
pub struct TrainAnglesArgs {
    #[command(flatten)]
    pub common: CommonTrain,
    #[arg(long, value_delimiter = ',', default_value = "512,256,128")]
    pub hidden: Vec<usize>,
    /// Max 3D input noise, metres.
    #[arg(long, default_value_t = 0.02)]
    pub noise_m: f64,
}

pub fn train_angles(a: TrainAnglesArgs) -> Result<()> {
    let robot = a.common.robot.load()?;
    let arch = AngleNetConfig { points: robot.keypoints.len(), dof: robot.dof(), hidden: a.hidden.clone() };
    let t = AngleTraining { arch, rig: CameraRig::default(), noise_m_max: a.noise_m, opts: a.common.options() };
    let cfg = run_angles(&robot, &t, &a.common.out)?;
    outln!("angles: {} steps, final loss {:.5}, {:.0} s -> {}", cfg.training.steps, cfg.training.final_loss, cfg.training.wall_s, a.common.out.display());
    Ok(())
}

#[derive(clap::Args, Debug)]
pub struct TrainRegressArgs {
    #[command(flatten)]
    pub common: CommonTrain,
    #[arg(long, default_value_t = 1024)]
    pub hidden: usize,
    #[arg(long, default_value_t = 2)]
    pub blocks: usize,
    #[arg(long, default_value_t = 0.5)]
    pub dropout: f32,
    #[command(flatten)]
    pub data: LiftData,
}

pub fn train_regress(a: TrainRegressArgs) -> Result<()> {
    let robot = a.common.robot.load()?;
    let arch = RegressNetConfig { points: robot.keypoints.len(), hidden: a.hidden, blocks: a.blocks, dropout: a.dropout };
    let t = RegressTraining { arch, rig: a.data.rig()?, augment: a.data.augment()?, cond: a.data.cond()?, opts: a.common.options() };
    let cfg = run_regress(&robot, &t, &a.common.out)?;
    outln!("regress: {} steps, final loss {:.5}, {:.0} s -> {}", cfg.training.steps, cfg.training.final_loss, cfg.training.wall_s, a.common.out.display());
    Ok(())
}
