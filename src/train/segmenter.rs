//! Training the segmentation stage ([`crate::nn::segmenter`]) on rendered whole frames
//! (`robokeygen synth` without `--crop`): each sample is the frame letterboxed into the
//! input square at a jittered scale, or, in a share of samples, a close-up around the arm
//! (the arm large and cut by the border, as near cameras see it), flipped and
//! colour-augmented; the loss is binary cross-entropy on the mask plus a soft Dice term,
//! which keeps a small arm's few pixels from being outvoted by the background.

use super::backprop::convnet::ConvNetBackprop;
use super::backprop::detector::{nchw_to_nhwc, DetectorBackprop};
use crate::nn::convnet::{ConvNet, Nhwc};
use super::loop_::{timed, train_flat, StepProfile, Trained, TrainOptions, Validation};
use crate::data::dream::{image_path, scan_dataset, LengthUnit};
use crate::detect::crop::{network_input, prior_heatmap, sample_labels, sample_rgb, CropBox};
use crate::nn::detector::{DetectorNet, DetectorNetConfig};
use crate::nn::segmenter::SegmenterConfig;
use crate::robot::RobotModel;
use crate::segment::Segmenter;
use crate::weights::{paths, save_tensors, write_config, TrainRecord};
use anyhow::{bail, Context, Result};
use candle_core::{DType, Device, Tensor, D};
use candle_nn::{VarBuilder, VarMap};
use glam::DVec2;
use rand::Rng;
use rand_distr::{Distribution, Normal};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// One whole frame in memory, shrunk by an integer factor so that its longer side is at
/// most twice the network input (the letterbox shrinks it further anyway).
pub struct FrameSample {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
    /// 1 where the robot is.
    pub mask: Vec<u16>,
    /// Indices of some arm pixels (close-ups centre on one).
    pub arm: Vec<u32>,
}

fn shrink(rgb: &image::RgbImage, mask: &[u16], f: u32) -> (u32, u32, Vec<u8>, Vec<u16>) {
    let (w, h) = (rgb.width() / f, rgb.height() / f);
    let (mut out, mut m) = (Vec::with_capacity((w * h * 3) as usize), Vec::with_capacity((w * h) as usize));
    let src = rgb.as_raw();
    for y in 0..h {
        for x in 0..w {
            let (mut acc, mut on) = ([0u32; 3], 0u32);
            for dy in 0..f {
                for dx in 0..f {
                    let i = ((y * f + dy) * rgb.width() + x * f + dx) as usize;
                    (0..3).for_each(|c| acc[c] += src[i * 3 + c] as u32);
                    on += (mask[i] > 0) as u32;
                }
            }
            out.extend(acc.map(|a| (a / (f * f)) as u8));
            m.push((2 * on >= f * f) as u16);
        }
    }
    (w, h, out, m)
}

/// Every frame of the DREAM folders under `root` that has a mask, shrunk for `input`.
pub fn load_frames(root: &Path, input: usize) -> Result<Vec<FrameSample>> {
    use rayon::prelude::*;
    let ds = scan_dataset(root)?;
    let frames: Vec<_> = ds.frames().map(|(_, f)| f.clone()).collect();
    let out: Vec<FrameSample> = frames
        .par_iter()
        .map(|f| -> Result<FrameSample> {
            let img_path = image_path(f).with_context(|| format!("{}: no image beside the frame", f.path.display()))?;
            let rgb = crate::util::read_rgb(&img_path)?;
            let mask_path = f.path.with_extension("mask.png");
            let mask = image::open(&mask_path).with_context(|| format!("{}: cannot read the mask (the segmenter trains on rendered frames, which have one)", mask_path.display()))?.to_luma16();
            if rgb.dimensions() != mask.dimensions() {
                bail!("{}: image {:?} and mask {:?} differ in size", f.path.display(), rgb.dimensions(), mask.dimensions());
            }
            let factor = (rgb.width().max(rgb.height())).div_ceil(2 * input as u32).max(1);
            let (width, height, rgb, mask) = shrink(&rgb, mask.as_raw(), factor);
            let on: Vec<u32> = mask.iter().enumerate().filter(|(_, &m)| m > 0).map(|(i, _)| i as u32).collect();
            let arm = on.iter().step_by((on.len() / 64).max(1)).copied().collect();
            Ok(FrameSample { width, height, rgb, mask, arm })
        })
        .collect::<Result<_>>()?;
    if out.is_empty() {
        bail!("{}: no frames found", root.display());
    }
    Ok(out)
}

/// How samples are varied.
#[derive(Debug, Clone)]
pub struct SegmentAugment {
    /// Letterbox side over the frame's longer side, uniform.
    pub scale: (f64, f64),
    /// Centre jitter of the letterbox, std as a share of its side.
    pub shift: f64,
    /// Probability of a close-up: a square of this share of the longer side...
    pub zoom_in: f64,
    pub zoom_side: (f64, f64),
    /// ...centred within a third of its side of an arm pixel.
    pub flip: f64,
    /// Colour: per-channel gain range, brightness range (added), noise std max, and the
    /// probability of a grey frame.
    pub gain: (f64, f64),
    pub brightness: f64,
    pub noise: f64,
    pub grey: f64,
    /// Probability that the background (off the mask) is washed toward a bright, pale
    /// grey, by a share in `wash`: white walls and lit ceilings, behind which a white arm
    /// has little contrast (the real set's upper arm, docs/design-segment.md); 0: never
    /// (and no random draw).
    pub wash: f64,
    pub wash_share: (f64, f64),
    /// Gamma range applied to the whole image (1, 1: none, and no random draw).
    pub gamma: (f64, f64),
}

impl Default for SegmentAugment {
    fn default() -> Self {
        SegmentAugment { scale: (0.9, 1.2), shift: 0.05, zoom_in: 0.3, zoom_side: (0.35, 0.8), flip: 0.5, gain: (0.7, 1.3), brightness: 0.12, noise: 0.04, grey: 0.1, wash: 0.0, wash_share: (0.3, 0.8), gamma: (1.0, 1.0) }
    }
}

/// One batch: inputs (B, 4, S, S) and mask targets (B, 1, n, n), row-major.
pub fn segment_batch<R: Rng>(data: &[FrameSample], arch: &DetectorNetConfig, aug: &SegmentAugment, b: usize, rng: &mut R) -> (Vec<f32>, Vec<f32>) {
    let (s, n) = (arch.input as u32, arch.heat_size());
    let (mut x, mut t) = (Vec::with_capacity(b * 4 * (s * s) as usize), Vec::with_capacity(b * n * n));
    let n01 = Normal::new(0.0, 1.0).expect("unit normal");
    let zeros = prior_heatmap(&[], s, 1.0);
    for _ in 0..b {
        let d = &data[rng.random_range(0..data.len())];
        let long = d.width.max(d.height) as f64;
        let bx = if !d.arm.is_empty() && rng.random_bool(aug.zoom_in) {
            let side = long * rng.random_range(aug.zoom_side.0..=aug.zoom_side.1);
            let p = d.arm[rng.random_range(0..d.arm.len())];
            let c = DVec2::new((p % d.width) as f64, (p / d.width) as f64) + DVec2::new(rng.random_range(-1.0..=1.0), rng.random_range(-1.0..=1.0)) * side / 3.0;
            CropBox::centred(c, side)
        } else {
            let side = long * rng.random_range(aug.scale.0..=aug.scale.1);
            let c = DVec2::new(d.width as f64 / 2.0 - 0.5, d.height as f64 / 2.0 - 0.5) + DVec2::new(n01.sample(rng), n01.sample(rng)) * aug.shift * side;
            CropBox::centred(c, side)
        };
        let mut rgb = sample_rgb(&d.rgb, d.width, d.height, &bx, s);
        let mut m: Vec<f32> = sample_labels(&d.mask, d.width, d.height, &bx, n as u32).into_iter().map(|v| v as f32).collect();
        let np = (s * s) as usize;
        if rng.random_bool(aug.flip) {
            for ch in rgb.chunks_mut(s as usize) {
                ch.reverse();
            }
            for row in m.chunks_mut(n) {
                row.reverse();
            }
        }
        if rng.random_bool(aug.grey) {
            for i in 0..np {
                let g = (rgb[i] + rgb[np + i] + rgb[2 * np + i]) / 3.0;
                (0..3).for_each(|c| rgb[c * np + i] = g);
            }
        }
        if aug.wash > 0.0 && rng.random_bool(aug.wash) {
            let share = rng.random_range(aug.wash_share.0..=aug.wash_share.1) as f32;
            let level = rng.random_range(0.8..=0.95) as f32;
            let arm = sample_labels(&d.mask, d.width, d.height, &bx, s);
            for (i, _) in arm.iter().enumerate().filter(|(_, &a)| a == 0) {
                (0..3).for_each(|c| rgb[c * np + i] += share * (level - rgb[c * np + i]));
            }
        }
        if aug.gamma != (1.0, 1.0) {
            let g = rng.random_range(aug.gamma.0..=aug.gamma.1) as f32;
            rgb.iter_mut().for_each(|v| *v = v.max(0.0).powf(g));
        }
        let bright = rng.random_range(-aug.brightness..=aug.brightness) as f32;
        let noise = rng.random_range(0.0..=aug.noise) as f32;
        for ch in 0..3 {
            let g = rng.random_range(aug.gain.0..=aug.gain.1) as f32;
            for v in &mut rgb[ch * np..(ch + 1) * np] {
                *v = (*v * g + bright + noise * n01.sample(rng) as f32).clamp(0.0, 1.0);
            }
        }
        x.extend(network_input(&rgb, &zeros));
        t.extend(m);
    }
    (x, t)
}

/// Weight of the soft Dice term beside the mean BCE.
pub const DICE_WEIGHT: f64 = 0.5;

/// Mean BCE with logits plus [`DICE_WEIGHT`] x (1 - soft Dice) per image, averaged:
/// logits and targets (B, P).
pub fn segment_loss(logits: &Tensor, target: &Tensor) -> candle_core::Result<Tensor> {
    // max(z, 0) - z y + ln(1 + exp(-|z|))
    let bce = ((logits.relu()? - (logits * target)?)? + (logits.abs()?.neg()?.exp()? + 1.0)?.log()?)?.mean_all()?;
    let p = candle_nn::ops::sigmoid(logits)?;
    let inter = (&p * target)?.sum(D::Minus1)?;
    let total = ((p.sum(D::Minus1)? + target.sum(D::Minus1)?)? + 1.0)?;
    let dice = ((inter * 2.0)? + 1.0)?.div(&total)?;
    bce + ((dice.neg()? + 1.0)?.mean_all()? * DICE_WEIGHT)?
}

fn loss_and_grad(out: &[f32], target: &Tensor, b: usize) -> Result<(f64, Vec<f32>)> {
    let v = candle_core::Var::from_slice(out, (b, out.len() / b.max(1)), &Device::Cpu)?;
    let l = segment_loss(v.as_tensor(), target)?;
    let grads = l.backward()?;
    let g = grads.get(v.as_tensor()).context("segmenter loss: no gradient at the output")?;
    Ok((l.to_scalar::<f32>()? as f64, g.flatten_all()?.to_vec1::<f32>()?))
}

pub struct SegmenterTraining {
    pub arch: DetectorNetConfig,
    /// DREAM folders of rendered whole frames with masks.
    pub data: Vec<PathBuf>,
    pub augment: SegmentAugment,
    pub threshold: f32,
    /// Start from an earlier run's `segmenter.safetensors` (same architecture).
    pub init: Option<PathBuf>,
    pub opts: TrainOptions,
    /// DREAM folders with masks to measure the EMA weights on every `val_every` steps
    /// (`segmenter.val.jsonl`); the first set's figures as they are, the others' prefixed
    /// with their folder's name.
    pub val_data: Vec<PathBuf>,
    pub val_every: usize,
    /// Train this network (pretrained features with a one-map head) instead of the
    /// compact one; `arch` then gives the input side and the map stride.
    pub pretrained: Option<ConvNet>,
    /// With `pretrained`: its first so many layers keep their weights (0: all train).
    pub freeze_layers: usize,
}

fn config(t: &SegmenterTraining, training: TrainRecord) -> SegmenterConfig {
    SegmenterConfig { kind: "segmenter".into(), arch: t.arch.clone(), threshold: t.threshold, training, convnet: t.pretrained.as_ref().map(|n| n.cfg.clone()) }
}

/// The masks of the EMA weights on every validation set, as one line's figures.
pub fn validate_segmenter(robot: &RobotModel, cfg: &SegmenterConfig, weights: &HashMap<String, Tensor>, data: &[PathBuf]) -> Result<serde_json::Value> {
    let seg = match &cfg.convnet {
        Some(c) => Segmenter::from_convnet(cfg.clone(), ConvNet::from_tensors(c.clone(), weights.clone(), "the validated weights")?, None)?,
        None => {
            let net = DetectorNet::new(&cfg.arch, VarBuilder::from_tensors(weights.clone(), DType::F32, &Device::Cpu))?;
            Segmenter::from_program(cfg.clone(), net.fold()?, None)?
        }
    };
    let mut all = serde_json::Map::new();
    for (i, d) in data.iter().enumerate() {
        let masker = crate::segment::eval::Masker { mask: &|img| seg.mask(img), margin: seg.margin, write_to: None };
        let e = crate::segment::eval::evaluate_masks(robot, &masker, d, LengthUnit::M, || {})?;
        let prefix = if i == 0 { String::new() } else { format!("{}.", d.file_name().map_or_else(|| format!("set{i}"), |n| n.to_string_lossy().into_owned())) };
        let figures = serde_json::json!({"frames": e.frames, "mean_iou": e.mean_iou, "median_iou": e.median_iou, "holds_arm_pct": e.holds_arm_pct, "holds_keypoints_pct": e.holds_keypoints_pct, "median_side_ratio": e.median_side_ratio, "no_arm": e.no_arm});
        for (k, v) in figures.as_object().into_iter().flatten() {
            all.insert(format!("{prefix}{k}"), v.clone());
        }
    }
    Ok(serde_json::Value::Object(all))
}

/// Trains and writes `out_dir/segmenter.safetensors` (EMA weights) and `segmenter.json`.
pub fn train_segmenter(robot: &RobotModel, t: &SegmenterTraining, out_dir: &Path) -> Result<Trained<SegmenterConfig>> {
    config(t, TrainRecord::default()).check("train-segmenter")?;
    let mut data = Vec::new();
    for dir in &t.data {
        data.append(&mut load_frames(dir, t.arch.input)?);
    }
    let flops = t.pretrained.as_ref().map_or(t.arch.flops(), |n| n.flops());
    eprintln!("train-segmenter: {} frames from {} folder(s), {:.3} GFLOP per frame", data.len(), t.data.len(), flops as f64 / 1e9);
    let dev = Device::Cpu;
    let cfg = config(t, TrainRecord::default());
    let validation = (!t.val_data.is_empty()).then(|| Validation { every: t.val_every, run: Box::new(|w: &HashMap<String, Tensor>| validate_segmenter(robot, &cfg, w, &t.val_data)) });
    let (b, s, n) = (t.opts.batch, t.arch.input, t.arch.heat_size());
    if let Some(start) = &t.pretrained {
        let pass = ConvNetBackprop::new(&start.cfg).with_frozen_prefix(t.freeze_layers)?;
        let init = pass.buffer(&start.weights)?;
        let (layout, frozen) = (pass.layout.clone(), pass.frozen());
        let outcome = train_flat(&layout, init, &frozen, "segmenter", &t.opts, validation, |_, rng, params: &mut [f32], grad: &mut [f32], prof: &mut StepProfile| {
            let (x, target) = timed(&mut prof.batch, || -> Result<_> {
                let (x, m) = segment_batch(&data, &t.arch, &t.augment, b, rng);
                Ok((start.from_unit_nchw(&x, b, s, 4), Tensor::from_vec(m, (b, n * n), &dev)?))
            })?;
            let (vals, loss, dout) = timed(&mut prof.forward, || -> Result<_> {
                let mut vals = pass.forward_timed(params, x, &mut prof.layers);
                let out = vals.pop().context("the network has no layers")?;
                let (loss, dout) = loss_and_grad(&out.data, &target, b)?;
                vals.push(out);
                Ok((vals, loss, Nhwc { data: dout, ..Nhwc::zeros(b, n, n, 1) }))
            })?;
            timed(&mut prof.backward, || pass.backward_timed(params, &vals, dout, grad, &mut prof.layers));
            Ok(loss)
        })?;
        return finish(t, outcome, out_dir);
    }
    let varmap = VarMap::new();
    DetectorNet::new(&t.arch, crate::train::init::seeded(&varmap, t.opts.seed, &dev))?;
    if let Some(init) = &t.init {
        crate::weights::load_into(&varmap, init)?;
        eprintln!("train-segmenter: starting from {}", init.display());
    }
    let mut pass = DetectorBackprop::new(&t.arch);
    let init = pass.layout.buffer_from(&crate::weights::varmap_tensors(&varmap), Path::new("the initial weights"))?;
    let (layout, frozen) = (pass.layout.clone(), pass.frozen.clone());
    let outcome = train_flat(&layout, init, &frozen, "segmenter", &t.opts, validation, |_, rng, params: &mut [f32], grad: &mut [f32], prof: &mut StepProfile| {
        let (x, target) = timed(&mut prof.batch, || -> Result<_> {
            let (x, m) = segment_batch(&data, &t.arch, &t.augment, b, rng);
            Ok((nchw_to_nhwc(&x, b, 4, s), Tensor::from_vec(m, (b, n * n), &dev)?))
        })?;
        // one output channel: NHWC and NCHW are the same layout
        let (loss, dout) = timed(&mut prof.forward, || loss_and_grad(pass.forward(params, &x, b), &target, b))?;
        timed(&mut prof.backward, || pass.backward(params, &dout, grad));
        Ok(loss)
    })?;
    finish(t, outcome, out_dir)
}

fn finish(t: &SegmenterTraining, outcome: super::loop_::TrainOutcome, out_dir: &Path) -> Result<Trained<SegmenterConfig>> {
    let cfg = config(t, outcome.record);
    let (pj, ps) = paths(out_dir, "segmenter");
    save_tensors(&outcome.ema, &ps)?;
    write_config(&pj, &cfg)?;
    Ok(Trained { cfg, profile: outcome.profile })
}
