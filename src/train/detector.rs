//! Training the keypoint detector on rendered crops: heatmap MSE (summed over pixels,
//! averaged over keypoints, the peaks weighted up), binary cross-entropy on the robot mask
//! and a soft-argmax L1 on the coordinates.

use super::detector_data::{detector_batch, load_crops, prior_sigma, DetectorAugment, DetectorBatch};
use super::loop_::{timed, train, train_flat, Engine, StepProfile, Trained, TrainOptions, Validation};
use std::collections::HashMap;
use crate::nn::convnet::{ConvNet, Nhwc};
use crate::nn::detector::{DetectorConfig, DetectorNet, DetectorNetConfig};
use crate::robot::RobotModel;
use crate::train::backprop::convnet::ConvNetBackprop;
use crate::train::backprop::detector::{nchw_to_nhwc, DetectorBackprop};
use crate::weights::{paths, save_tensors, write_config, TrainRecord};
use anyhow::{Context, Result};
use candle_core::{DType, Device, Tensor, D};
use candle_nn::{VarBuilder, VarMap};
use std::path::{Path, PathBuf};

pub struct DetectorTraining {
    pub arch: DetectorNetConfig,
    /// DREAM folders of crops (`robokeygen synth --crop SIZE`).
    pub data: Vec<PathBuf>,
    pub augment: DetectorAugment,
    pub loss: DetectorLoss,
    /// Start from these weights (`detector.safetensors` of an earlier run) instead of at random.
    pub init: Option<PathBuf>,
    pub opts: TrainOptions,
    /// The hand-written pass (default) or candle's autograd (the reference).
    pub engine: Engine,
    /// Measure the EMA weights on a fixed DREAM folder of whole frames every so many
    /// steps (hand-written engine): `detector.val.jsonl` in the work folder.
    pub validation: Option<DetectorValidation>,
    /// Train this network (pretrained features with a head, `ConvNet::with_head`) instead
    /// of the compact one; `arch` then gives the input size, stride and keypoints.
    pub pretrained: Option<ConvNet>,
    /// With `pretrained`: its first so many layers keep their weights (0: all train).
    pub freeze_layers: usize,
}

/// A fixed validation set for learning curves.
#[derive(Clone, Debug)]
pub struct DetectorValidation {
    /// DREAM folders of whole frames never trained on (`robokeygen synth`, or real frames:
    /// `robokeygen experiments real`'s set). The first set's figures are the line's own
    /// fields; each further set's are prefixed with its folder name (`panda_1_unique.median_px`).
    pub data: Vec<PathBuf>,
    pub every: usize,
    /// A weights folder whose segmentation stage the validated detector uses
    /// (`segmenter.json`): how a detector trained on masked crops is run.
    pub segmenter: Option<PathBuf>,
    /// For a second stage: the weights folder of the first stage it refines (its
    /// detector, and its segmenter if it has one).
    pub first_stage: Option<PathBuf>,
}

/// [`validate_detector_on`] over every set of `data`, in one line's figures: the first set's
/// as they are, the others' prefixed with their folder's name and a dot.
pub fn validate_detector(robot: &RobotModel, cfg: &DetectorConfig, weights: &HashMap<String, Tensor>, v: &DetectorValidation, scratch: &Path) -> Result<serde_json::Value> {
    let mut all = serde_json::Map::new();
    for (i, d) in v.data.iter().enumerate() {
        let figures = validate_detector_on(robot, cfg, weights, d, v, scratch)?;
        let prefix = if i == 0 { String::new() } else { format!("{}.", d.file_name().map_or_else(|| format!("set{i}"), |n| n.to_string_lossy().into_owned())) };
        for (k, v) in figures.as_object().into_iter().flatten() {
            all.insert(format!("{prefix}{k}"), v.clone());
        }
    }
    Ok(serde_json::Value::Object(all))
}

/// Single-frame detection on `data` with the given weights: median px (per 640 px of
/// width), PCK@2/5/10 and misses over all keypoints, as `eval-2d` reports them.
pub fn validate_detector_on(robot: &RobotModel, cfg: &DetectorConfig, weights: &HashMap<String, Tensor>, data: &Path, v: &DetectorValidation, scratch: &Path) -> Result<serde_json::Value> {
    let net = match &cfg.convnet {
        Some(c) => crate::detect::Detector::from_convnet(cfg.clone(), ConvNet::from_tensors(c.clone(), weights.clone(), "the validated weights")?, None)?,
        None => {
            let net = DetectorNet::new(&cfg.arch, VarBuilder::from_tensors(weights.clone(), DType::F32, &Device::Cpu))?;
            crate::detect::Detector::from_program(cfg.clone(), net.fold()?, None)?
        }
    };
    let mut det = match (cfg.patch, &v.first_stage) {
        (Some(_), Some(dir)) => {
            let mut first = crate::detect::Detector::load_on_context(dir, robot, None)?;
            first.refiner = Some(Box::new(crate::detect::refine::Refiner::new(net)?));
            first
        }
        (Some(_), None) => anyhow::bail!("validating a second stage needs the first stage it refines (--val-first-stage)"),
        (None, _) => net,
    };
    if let Some(dir) = &v.segmenter {
        det.segmenter = Some(crate::segment::Segmenter::load(dir, None)?);
    }
    let out = scratch.join("detector.val.detections.jsonl");
    let run = crate::detect::run::DetectRun { dataset: data, out: &out, mode: crate::detect::run::DetectMode::Single, dream_out: None, units: crate::data::dream::LengthUnit::M, output: Default::default() };
    crate::detect::run::detect_dataset(robot, &det, &run, || {})?;
    let e = crate::eval::keypoints2d::evaluate_2d(robot, data, &out, crate::data::dream::LengthUnit::M)?;
    Ok(serde_json::json!({"frames": e.frames, "median_px": e.all.median_px, "mean_px": e.all.mean_px, "pck2": e.all.pck[0], "pck5": e.all.pck[1], "pck10": e.all.pck[2], "misses": e.all.misses}))
}

/// The terms of the training loss and the heatmap target.
#[derive(Clone, Debug)]
pub struct DetectorLoss {
    /// Target Gaussian sigma, heatmap pixels.
    pub heat_sigma: f64,
    /// Extra weight of heatmap pixels where the target exceeds 0.1: w = 1 + peak_weight.
    /// Sparse peaks are a few pixels of each map; unweighted, predicting ~0 everywhere is
    /// a deep local minimum (the faint blobs of the first runs).
    pub peak_weight: f64,
    /// Weight of the mask BCE.
    pub mask_weight: f64,
    /// Weight of the soft-argmax coordinate loss (L1, heatmap pixels); 0: heatmaps only.
    pub coord_weight: f64,
    /// Weight of a distribution loss (issue 35 item 3): KL(target || map), both normalised
    /// to sum to 1 over the map (the map through relu plus a floor), on keypoints that lie on
    /// the map. Squared error barely sees a second blob a tenth of the peak's height; as a
    /// share of the map's mass it costs as much as the peak misplaced. 0: none.
    pub dist_weight: f64,
}

impl Default for DetectorLoss {
    fn default() -> Self {
        DetectorLoss { heat_sigma: 1.5, peak_weight: 0.0, mask_weight: 0.5, coord_weight: 0.0, dist_weight: 0.0 }
    }
}

/// Soft-argmax of (B, K, H, H) maps: the mean (x, y) under weights relu(h)^3, (B, K, 2).
/// The cube keeps a faint background (the heatmap loss holds it near 0, not at 0) from
/// pulling the mean towards the map's centre, while a Gaussian target of sigma 1.5 still
/// spreads its weight over enough pixels (sigma / sqrt 3 = 0.87) for an unbiased mean.
pub fn soft_argmax(heat: &Tensor) -> candle_core::Result<Tensor> {
    let (b, k, h, w) = heat.dims4()?;
    let wts = heat.reshape((b * k, h * w))?.relu()?.powf(3.0)?;
    let total = (wts.sum_keepdim(1)? + 1e-12)?;
    let dev = heat.device();
    let xs = Tensor::arange(0u32, w as u32, dev)?.to_dtype(DType::F32)?.repeat(h)?;
    let ys = Tensor::arange(0u32, h as u32, dev)?.to_dtype(DType::F32)?.reshape((h, 1))?.repeat((1, w))?.flatten_all()?;
    let grid = Tensor::stack(&[xs, ys], 1)?; // (H W, 2)
    wts.matmul(&grid)?.broadcast_div(&total)?.reshape((b, k, 2))
}

/// The loss of one batch: heatmap MSE (summed over pixels, averaged over maps, peaks
/// weighted), mask BCE, and the soft-argmax L1 on keypoints that lie on the map.
pub fn detector_loss(out: &Tensor, t: &BatchTensors, keypoints: usize, w: &DetectorLoss) -> candle_core::Result<Tensor> {
    let (mask_weight, coord_weight) = (w.mask_weight, w.coord_weight);
    let pred_heat = out.narrow(1, 0, keypoints)?;
    let logit = out.narrow(1, keypoints, 1)?;
    let mut sq = (&pred_heat - &t.heat)?.sqr()?;
    if w.peak_weight > 0.0 {
        sq = (&sq * ((t.heat.ge(0.1)?.to_dtype(DType::F32)? * w.peak_weight)? + 1.0)?)?;
    }
    let l_heat = sq.sum(D::Minus1)?.sum(D::Minus1)?.mean_all()?;
    // BCE with logits, stable: max(z, 0) - z y + ln(1 + exp(-|z|))
    let bce = ((logit.relu()? - (&logit * &t.mask)?)? + (logit.abs()?.neg()?.exp()? + 1.0)?.log()?)?.mean_all()?;
    let mut loss = (l_heat + (bce * mask_weight)?)?;
    // a (B, K) term's mean over the keypoints that lie on the map
    let on_map = |per_kp: Tensor| (per_kp * &t.valid)?.sum_all()?.div(&(t.valid.sum_all()? + 1.0)?);
    if coord_weight > 0.0 {
        let d = (soft_argmax(&pred_heat)? - &t.coords)?.abs()?.sum(D::Minus1)?; // (B, K)
        loss = (loss + (on_map(d)? * coord_weight)?)?;
    }
    if w.dist_weight > 0.0 {
        loss = (loss + (on_map(map_kl(&pred_heat, &t.heat)?)? * w.dist_weight)?)?;
    }
    Ok(loss)
}

/// Floor added to the relu'd map before it is normalised, so that the log is finite where
/// the network says nothing (a twentieth of a Gaussian peak's tail over a 96 x 96 map).
const DIST_FLOOR: f64 = 1e-4;

/// KL(target || map) per map of (B, K, H, W): each normalised to sum to 1 over its pixels
/// (the prediction as relu(h) + [`DIST_FLOOR`]); (B, K).
pub fn map_kl(pred: &Tensor, target: &Tensor) -> candle_core::Result<Tensor> {
    let (b, k, h, w) = pred.dims4()?;
    let p = (pred.reshape((b, k, h * w))?.relu()? + DIST_FLOOR)?;
    let p = p.broadcast_div(&p.sum_keepdim(2)?)?;
    let t = target.reshape((b, k, h * w))?;
    let t = t.broadcast_div(&(t.sum_keepdim(2)? + 1e-12)?)?;
    // sum t (ln t - ln p), with 0 ln 0 = 0
    let ln_t = (&t + 1e-12)?.log()?;
    (&t * (ln_t - p.log()?)?)?.sum(2)
}

/// A batch on the device.
pub struct BatchTensors {
    pub x: Tensor,
    pub heat: Tensor,
    pub mask: Tensor,
    pub coords: Tensor,
    pub valid: Tensor,
}

impl BatchTensors {
    pub fn new(bt: DetectorBatch, arch: &DetectorNetConfig, b: usize, dev: &Device) -> candle_core::Result<Self> {
        let (s, h, k) = (arch.input, arch.heat_size(), arch.keypoints);
        Ok(BatchTensors {
            x: Tensor::from_vec(bt.x, (b, 4, s, s), dev)?,
            heat: Tensor::from_vec(bt.heat, (b, k, h, h), dev)?,
            mask: Tensor::from_vec(bt.mask, (b, 1, h, h), dev)?,
            coords: Tensor::from_vec(bt.coords, (b, k, 2), dev)?,
            valid: Tensor::from_vec(bt.valid, (b, k), dev)?,
        })
    }
}

fn detector_config(robot: &RobotModel, t: &DetectorTraining, training: TrainRecord) -> DetectorConfig {
    DetectorConfig {
        kind: "detector".into(),
        points: robot.keypoints.points.iter().map(|p| p.names.clone()).collect(),
        arch: t.arch.clone(),
        prior_sigma: prior_sigma(t.arch.input),
        heat_sigma: t.loss.heat_sigma,
        training,
        convnet: t.pretrained.as_ref().map(|n| n.cfg.clone()),
        mask_input: (t.augment.mask_input > 0.0).then_some(t.augment.mask_grow),
        patch: t.augment.patch.map(|p| p.inference_side()),
    }
}

/// The loss of network output `out` ((B, H H, K + 1), NHWC as the hand-written passes
/// write it) and its gradient there, through candle's autograd of [`detector_loss`].
fn loss_and_output_grad(out: &[f32], bt: &BatchTensors, (b, h, k): (usize, usize, usize), loss: &DetectorLoss) -> Result<(f64, Vec<f32>)> {
    let out = candle_core::Var::from_slice(out, (b, h * h, k + 1), &Device::Cpu)?;
    let maps = out.as_tensor().transpose(1, 2)?.reshape((b, k + 1, h, h))?;
    let l = detector_loss(&maps, bt, k, loss)?;
    let grads = l.backward()?;
    let dout = grads.get(out.as_tensor()).ok_or_else(|| anyhow::anyhow!("detector loss: no gradient at the output"))?;
    Ok((l.to_scalar::<f32>()? as f64, dout.flatten_all()?.to_vec1::<f32>()?))
}

/// Training a detector on pretrained features (`t.pretrained`): the ConvNet's hand-written
/// passes on the flat buffer.
fn train_pretrained(robot: &RobotModel, t: &DetectorTraining, start: &ConvNet, data: &[super::detector_data::CropSample]) -> Result<super::loop_::TrainOutcome> {
    let pass = ConvNetBackprop::new(&start.cfg).with_frozen_prefix(t.freeze_layers)?;
    let init = pass.buffer(&start.weights)?;
    let (layout, frozen) = (pass.layout.clone(), pass.frozen());
    let (b, k, s, h) = (t.opts.batch, t.arch.keypoints, t.arch.input, t.arch.heat_size());
    let cfg = detector_config(robot, t, TrainRecord::default());
    let validation = t.validation.as_ref().map(|v| Validation { every: v.every, run: Box::new(move |w: &HashMap<String, Tensor>| validate_detector(robot, &cfg, w, v, &t.opts.work_dir)) });
    train_flat(&layout, init, &frozen, "detector", &t.opts, validation, |_, rng, params: &mut [f32], grad: &mut [f32], prof: &mut StepProfile| {
        let (x, bt) = timed(&mut prof.batch, || -> Result<_> {
            let db = detector_batch(data, &t.arch, &t.augment, t.loss.heat_sigma, b, rng)?;
            Ok((start.from_unit_nchw(&db.x, b, s, 4), BatchTensors::new(db, &t.arch, b, &Device::Cpu)?))
        })?;
        let (vals, loss, dout) = timed(&mut prof.forward, || -> Result<_> {
            let mut vals = pass.forward_timed(params, x, &mut prof.layers);
            let out = vals.pop().context("the network has no layers")?;
            let (loss, dout) = loss_and_output_grad(&out.data, &bt, (b, h, k), &t.loss)?;
            vals.push(out);
            Ok((vals, loss, Nhwc { data: dout, ..Nhwc::zeros(b, h, h, 0) }))
        })?;
        let dout = Nhwc { c: k + 1, ..dout };
        timed(&mut prof.backward, || pass.backward_timed(params, &vals, dout, grad, &mut prof.layers));
        Ok(loss)
    })
}

/// Trains and writes `out_dir/detector.safetensors` (EMA weights) and `out_dir/detector.json`
/// (`refiner.*` for a second stage, `t.augment.patch`).
pub fn train_detector(robot: &RobotModel, t: &DetectorTraining, out_dir: &Path) -> Result<Trained<DetectorConfig>> {
    t.arch.check()?;
    let dev = Device::Cpu;
    let mut data = Vec::new();
    for dir in &t.data {
        let mut d = load_crops(robot, dir)?;
        let base = data.len();
        d.iter_mut().for_each(|s| s.prev = s.prev.map(|p| p + base));
        data.append(&mut d);
    }
    let flops = t.pretrained.as_ref().map_or(t.arch.flops(), |n| n.flops());
    eprintln!("train-detector: {} crops from {} folder(s), {:.3} GFLOP per crop", data.len(), t.data.len(), flops as f64 / 1e9);
    let varmap = VarMap::new();
    let net = DetectorNet::new(&t.arch, crate::train::init::seeded(&varmap, t.opts.seed, &dev))?;
    if let Some(init) = &t.init {
        crate::weights::load_into(&varmap, init)?;
        eprintln!("train-detector: starting from {}", init.display());
    }
    let (b, k, s, h) = (t.opts.batch, t.arch.keypoints, t.arch.input, t.arch.heat_size());
    let outcome = match (&t.pretrained, t.engine) {
        (Some(start), _) => train_pretrained(robot, t, start, &data)?,
        (None, engine) => match engine {
        Engine::Candle => train(&varmap, "detector", &t.opts, |_, rng, prof| {
            let bt = timed(&mut prof.batch, || -> Result<BatchTensors> { Ok(BatchTensors::new(detector_batch(&data, &t.arch, &t.augment, t.loss.heat_sigma, b, rng)?, &t.arch, b, &dev)?) })?;
            timed(&mut prof.forward, || Ok(detector_loss(&net.forward(&bt.x, true)?, &bt, k, &t.loss)?))
        })?,
        Engine::Backprop => {
            let mut pass = DetectorBackprop::new(&t.arch);
            let init = pass.layout.buffer_from(&crate::weights::varmap_tensors(&varmap), Path::new("the initial weights"))?;
            let (layout, frozen) = (pass.layout.clone(), pass.frozen.clone());
            let cfg = detector_config(robot, t, TrainRecord::default());
            let validation = t.validation.as_ref().map(|v| Validation { every: v.every, run: Box::new(move |w: &HashMap<String, Tensor>| validate_detector(robot, &cfg, w, v, &t.opts.work_dir)) });
            train_flat(&layout, init, &frozen, "detector", &t.opts, validation, |_, rng, params: &mut [f32], grad: &mut [f32], prof: &mut StepProfile| {
                let (x, bt) = timed(&mut prof.batch, || -> Result<_> {
                    let db = detector_batch(&data, &t.arch, &t.augment, t.loss.heat_sigma, b, rng)?;
                    Ok((nchw_to_nhwc(&db.x, b, 4, s), BatchTensors::new(db, &t.arch, b, &dev)?))
                })?;
                // forward, then the loss and its gradient at the output through candle
                let (loss, dout) = timed(&mut prof.forward, || loss_and_output_grad(pass.forward(params, &x, b), &bt, (b, h, k), &t.loss))?;
                timed(&mut prof.backward, || pass.backward(params, &dout, grad));
                Ok(loss)
            })?
        }
        },
    };
    let cfg = detector_config(robot, t, outcome.record);
    let name = if t.augment.patch.is_some() { crate::detect::refine::REFINER } else { "detector" };
    let (pj, ps) = paths(out_dir, name);
    save_tensors(&outcome.ema, &ps)?;
    write_config(&pj, &cfg)?;
    Ok(Trained { cfg, profile: outcome.profile })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn soft_argmax_finds_a_sharp_peak() {
        let n = 16;
        let mut h = vec![0f32; 2 * n * n];
        crate::detect::heatmap::draw_gaussian(&mut h[..n * n], n, glam::DVec2::new(4.3, 9.6), 1.5);
        crate::detect::heatmap::draw_gaussian(&mut h[n * n..], n, glam::DVec2::new(12.0, 2.0), 1.5);
        // a faint negative and positive background
        let h: Vec<f32> = h.iter().enumerate().map(|(i, v)| v + 0.01 * ((i % 7) as f32 - 3.0)).collect();
        let t = Tensor::from_vec(h, (1, 2, n, n), &Device::Cpu).unwrap();
        let c = soft_argmax(&t).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert!((c[0] - 4.3).abs() < 0.05 && (c[1] - 9.6).abs() < 0.05, "{c:?}");
        assert!((c[2] - 12.0).abs() < 0.05 && (c[3] - 2.0).abs() < 0.05, "{c:?}");
    }

    /// The distribution loss is ~0 for the target itself, grows with a second blob that
    /// squared error hardly sees, and with a misplaced peak.
    #[test]
    fn map_kl_sees_a_second_blob_and_a_misplaced_peak() {
        let n = 24;
        let map = |centres: &[(f64, f64, f32)]| {
            let mut h = vec![0f32; n * n];
            for &(x, y, a) in centres {
                let mut g = vec![0f32; n * n];
                crate::detect::heatmap::draw_gaussian(&mut g, n, glam::DVec2::new(x, y), 2.0);
                h.iter_mut().zip(&g).for_each(|(v, g)| *v = v.max(a * g));
            }
            Tensor::from_vec(h, (1, 1, n, n), &Device::Cpu).unwrap()
        };
        let kl = |p: &Tensor, t: &Tensor| map_kl(p, t).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap()[0];
        let target = map(&[(10.0, 12.0, 1.0)]);
        let same = kl(&target, &target);
        let blob = map(&[(10.0, 12.0, 1.0), (19.0, 4.0, 0.3)]);
        let moved = map(&[(11.5, 12.0, 1.0)]);
        assert!(same.abs() < 0.02, "{same}");
        assert!(kl(&blob, &target) > 0.2, "{}", kl(&blob, &target));
        assert!(kl(&moved, &target) > kl(&map(&[(10.5, 12.0, 1.0)]), &target) + 0.05);
        // squared error of the second blob: small against the misplaced peak's
        let se = |p: &Tensor| (p - &target).unwrap().sqr().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap();
        let (kb, km, sb, sm) = (kl(&blob, &target), kl(&moved, &target), se(&blob), se(&moved));
        assert!(sb < sm, "{sb} {sm}");
        // against a misplaced peak, the second blob weighs more under KL than under squared error
        assert!(kb / km > 2.0 * sb / sm, "KL {kb} / {km}, squared error {sb} / {sm}");
    }
}
