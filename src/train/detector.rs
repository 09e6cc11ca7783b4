//! Training the keypoint detector on rendered crops: heatmap MSE (summed over pixels,
//! averaged over keypoints) plus binary cross-entropy on the robot mask.

use super::detector_data::{detector_batch, load_crops, prior_sigma, DetectorAugment, HEAT_SIGMA};
use super::loop_::{train, TrainOptions};
use crate::nn::detector::{DetectorNet, DetectorNetConfig};
use crate::nn::weights::{paths, save_tensors, write_config, DetectorConfig};
use crate::robot::RobotModel;
use anyhow::Result;
use candle_core::{DType, Device, Tensor, D};
use candle_nn::{VarBuilder, VarMap};
use std::path::{Path, PathBuf};

pub struct DetectorTraining {
    pub arch: DetectorNetConfig,
    /// DREAM folders of crops (`robokeygen synth --crop SIZE`).
    pub data: Vec<PathBuf>,
    pub augment: DetectorAugment,
    /// Weight of the mask loss.
    pub mask_weight: f64,
    pub opts: TrainOptions,
}

/// The loss of one batch: heatmaps (B, K, H, H) and mask (B, 1, H, H) against targets.
pub fn detector_loss(out: &Tensor, heat: &Tensor, mask: &Tensor, keypoints: usize, mask_weight: f64) -> candle_core::Result<Tensor> {
    let pred_heat = out.narrow(1, 0, keypoints)?;
    let logit = out.narrow(1, keypoints, 1)?;
    let l_heat = (pred_heat - heat)?.sqr()?.sum(D::Minus1)?.sum(D::Minus1)?.mean_all()?;
    // BCE with logits, stable: max(z, 0) - z y + ln(1 + exp(-|z|))
    let bce = ((logit.relu()? - (&logit * mask)?)? + (logit.abs()?.neg()?.exp()? + 1.0)?.log()?)?.mean_all()?;
    l_heat + (bce * mask_weight)?
}

/// Trains and writes `out_dir/detector.safetensors` (EMA weights) and `out_dir/detector.json`.
pub fn train_detector(robot: &RobotModel, t: &DetectorTraining, out_dir: &Path) -> Result<DetectorConfig> {
    t.arch.check()?;
    let dev = Device::Cpu;
    let mut data = Vec::new();
    for dir in &t.data {
        let mut d = load_crops(robot, dir)?;
        let base = data.len();
        d.iter_mut().for_each(|s| s.prev = s.prev.map(|p| p + base));
        data.append(&mut d);
    }
    eprintln!("train-detector: {} crops from {} folder(s), {:.3} GFLOP per crop", data.len(), t.data.len(), t.arch.flops() as f64 / 1e9);
    let varmap = VarMap::new();
    let net = DetectorNet::new(&t.arch, VarBuilder::from_varmap(&varmap, DType::F32, &dev))?;
    let (b, s, h, k) = (t.opts.batch, t.arch.input, t.arch.heat_size(), t.arch.keypoints);
    let outcome = train(&varmap, "detector", &t.opts, |_, rng| {
        let (x, heat, mask) = detector_batch(&data, &t.arch, &t.augment, b, rng)?;
        let x = Tensor::from_vec(x, (b, 4, s, s), &dev)?;
        let heat = Tensor::from_vec(heat, (b, k, h, h), &dev)?;
        let mask = Tensor::from_vec(mask, (b, 1, h, h), &dev)?;
        Ok(detector_loss(&net.forward(&x, true)?, &heat, &mask, k, t.mask_weight)?)
    })?;
    let cfg = DetectorConfig {
        kind: "detector".into(),
        points: robot.keypoints.points.iter().map(|p| p.names.clone()).collect(),
        arch: t.arch.clone(),
        prior_sigma: prior_sigma(t.arch.input),
        heat_sigma: HEAT_SIGMA,
        training: outcome.record,
    };
    let (pj, ps) = paths(out_dir, "detector");
    save_tensors(&outcome.ema, &ps)?;
    write_config(&pj, &cfg)?;
    Ok(cfg)
}
