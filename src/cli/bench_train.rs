//! `bench train`: steps/s, samples/s and GFLOP/s of a trainer, and where a step's time
//! goes. Runs a short training into a scratch folder; the weights are thrown away.

use super::train::EngineArg;
use super::RobotArgs;
use anyhow::{bail, Result};
use robokeygen::data::synth::CameraRig;
use robokeygen::diffusion::VpSchedule;
use robokeygen::nn::detector::DetectorNetConfig;
use robokeygen::nn::score::ScoreNetConfig;
use robokeygen::train::backprop::score::ScoreBackprop;
use robokeygen::train::bench::TrainBench;
use robokeygen::train::detector::{train_detector, DetectorLoss, DetectorTraining};
use robokeygen::train::detector_data::DetectorAugment;
use robokeygen::train::lift::{train_lift, LiftTraining};
use robokeygen::train::TrainOptions;
use std::path::PathBuf;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum NetArg {
    Lift,
    Detector,
}

#[derive(clap::Args, Debug)]
pub struct BenchTrainArgs {
    #[arg(long, value_enum)]
    pub net: NetArg,
    /// Batch size (default: 1024 lift, 16 detector, as the shipped weights were trained).
    #[arg(long)]
    pub batch: Option<usize>,
    /// Steps timed, after one warm-up step.
    #[arg(long, default_value_t = 10)]
    pub steps: usize,
    /// The score network's size: `shipped` (hidden 512, time 128, 2 blocks) or `paper`
    /// (hidden 1024, time 512, 2 blocks).
    #[arg(long, default_value = "shipped")]
    pub arch: String,
    /// The trainer's engine.
    #[arg(long, value_enum, default_value_t = EngineArg::Backprop)]
    pub engine: EngineArg,
    /// Detector: DREAM folders of crops (`robokeygen synth --crop 160 ...`).
    #[arg(long)]
    pub data: Vec<PathBuf>,
    /// Detector: time the network of this detector on pretrained features instead of the
    /// compact one (e.g. weights/panda/detector.safetensors, the shipped one), at its input size.
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// One JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub robot: RobotArgs,
}

pub fn run(a: BenchTrainArgs) -> Result<()> {
    let robot = a.robot.load()?;
    let scratch = std::env::temp_dir().join(format!("robokeygen-bench-train-{}", std::process::id()));
    let opts = |batch: usize| TrainOptions { command: "bench train".into(), ..TrainOptions::with_defaults(a.steps + 1, batch, 1e-3, 0, scratch.join("work"), usize::MAX) };
    let engine = format!("{:?}", a.engine).to_lowercase();
    let result = match a.net {
        NetArg::Lift => {
            let arch = match a.arch.as_str() {
                "shipped" => ScoreNetConfig { points: robot.keypoints.len(), hidden: 512, time_dim: 128, blocks: 2, groups: 32, dropout: 0.0 },
                "paper" => ScoreNetConfig { dropout: 0.0, ..ScoreNetConfig::paper(robot.keypoints.len()) },
                other => bail!("--arch {other:?}: expected shipped or paper"),
            };
            let batch = a.batch.unwrap_or(1024);
            let flops = ScoreBackprop::new(&arch).flops_per_step(batch);
            let t = LiftTraining { arch, schedule: VpSchedule::default(), rig: CameraRig::default(), augment: Default::default(), cond: Default::default(), opts: opts(batch), engine: a.engine.engine(), init: None, validation: None, loss_weight: Default::default() };
            train_lift(&robot, &t, &scratch.join("out")).map(|r| TrainBench::new("lift", &engine, batch, &r.profile, flops))
        }
        NetArg::Detector => {
            if a.data.is_empty() {
                bail!("bench train --net detector: give --data DIR, a folder of crops (robokeygen synth --crop 160 --frames 64 --out DIR)");
            }
            let batch = a.batch.unwrap_or(16);
            let k = robot.keypoints.len();
            let mut arch = DetectorNetConfig::compact(k);
            let pretrained = match &a.init {
                Some(file) => Some(super::detect::convnet_detector(file)?.ok_or_else(|| anyhow::anyhow!("--init {}: a compact detector; expected one on pretrained features", file.display()))?),
                None => None,
            };
            if let Some(net) = &pretrained {
                arch.input = net.cfg.input.height;
                arch.heat_stride = super::detect::heat_stride(net, arch.input, k)?;
            }
            let flops = 3.0 * pretrained.as_ref().map_or(arch.flops(), |n| n.flops()) as f64 * batch as f64;
            // the loss settings of the shipped detector's last run
            let loss = DetectorLoss { heat_sigma: 2.0, peak_weight: 10.0, mask_weight: 0.5, coord_weight: 0.5, dist_weight: 0.0 };
            let t = DetectorTraining { arch, data: a.data.clone(), augment: DetectorAugment { zoom_out: 0.25, ..Default::default() }, loss, init: None, opts: opts(batch), engine: a.engine.engine(), validation: None, pretrained, freeze_layers: 0 };
            train_detector(&robot, &t, &scratch.join("out")).map(|r| TrainBench::new("detector", &engine, batch, &r.profile, flops))
        }
    };
    let _ = std::fs::remove_dir_all(&scratch);
    let b = result?;
    if a.json {
        outln!("{}", serde_json::to_string(&b)?);
    } else {
        outln!("{}", b.text());
    }
    Ok(())
}
