//! `train-detector`, `detect`, `eval-2d`: the 2D keypoint stage.

use super::train::CommonTrain;
use anyhow::Result;
use robokeygen::nn::detector::DetectorNetConfig;
use robokeygen::train::detector::{train_detector as run_detector, DetectorTraining};
use robokeygen::train::detector_data::DetectorAugment;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct TrainDetectorArgs {
    #[command(flatten)]
    pub common: CommonTrain,
    /// DREAM folders of rendered crops (`robokeygen synth --crop 160`), repeatable.
    #[arg(long, required = true)]
    pub data: Vec<PathBuf>,
    /// Network input side (a multiple of 16).
    #[arg(long, default_value_t = 128)]
    pub input: usize,
    /// Channels at input/2, then at /4, /8, /16.
    #[arg(long, default_value_t = 24)]
    pub stem: usize,
    #[arg(long, value_delimiter = ',', default_values_t = [32, 64, 128])]
    pub widths: Vec<usize>,
    #[arg(long, default_value_t = 0.5)]
    pub mask_weight: f64,
}

pub fn train_detector(a: TrainDetectorArgs) -> Result<()> {
    let robot = a.common.robot.load()?;
    let widths: [usize; 3] = a.widths.as_slice().try_into().map_err(|_| anyhow::anyhow!("--widths: expected three numbers, e.g. 32,64,128"))?;
    let arch = DetectorNetConfig { input: a.input, stem: a.stem, widths, keypoints: robot.keypoints.len() };
    let t = DetectorTraining { arch, data: a.data.clone(), augment: DetectorAugment::default(), mask_weight: a.mask_weight, opts: a.common.options() };
    let cfg = run_detector(&robot, &t, &a.common.out)?;
    outln!("detector: {} steps, final loss {:.5}, {:.0} s -> {}", cfg.training.steps, cfg.training.final_loss, cfg.training.wall_s, a.common.out.display());
    Ok(())
}
