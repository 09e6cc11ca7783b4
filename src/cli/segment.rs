//! `train-segmenter`, `segment`: the segmentation stage that places the detector's crop.

use super::train::CommonTrain;
use super::RobotArgs;
use anyhow::{bail, Result};
use indicatif::{ProgressBar, ProgressStyle};
use robokeygen::data::dream::LengthUnit;
use robokeygen::lift::models::gpu_context;
use robokeygen::lift::{builtin_weights_dir, Backend};
use robokeygen::nn::detector::DetectorNetConfig;
use robokeygen::nn::segmenter::SegmenterConfig;
use robokeygen::segment::eval::evaluate_masks;
use robokeygen::segment::Segmenter;
use robokeygen::train::segmenter::{train_segmenter as run_segmenter, SegmentAugment, SegmenterTraining};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct TrainSegmenterArgs {
    #[command(flatten)]
    pub common: CommonTrain,
    /// DREAM folders of rendered whole frames with masks (`robokeygen synth`), repeatable.
    #[arg(long, required = true)]
    pub data: Vec<PathBuf>,
    /// Network input side (a multiple of 16): the whole frame letterboxed into it.
    #[arg(long, default_value_t = SegmenterConfig::compact().input)]
    pub input: usize,
    /// Channels at input/2, then at /4, /8, /16.
    #[arg(long, default_value_t = SegmenterConfig::compact().stem)]
    pub stem: usize,
    #[arg(long, value_delimiter = ',', default_values_t = SegmenterConfig::compact().widths)]
    pub widths: Vec<usize>,
    /// Channels the 1x1 mask head reads.
    #[arg(long, default_value_t = SegmenterConfig::compact().head)]
    pub head: usize,
    /// Share of samples that are close-ups around the arm (large, cut by the border).
    #[arg(long, default_value_t = SegmentAugment::default().zoom_in)]
    pub zoom_in: f64,
    /// Share of samples whose background is washed toward a bright pale grey (white walls,
    /// lit ceilings, behind a white arm).
    #[arg(long, default_value_t = 0.0)]
    pub wash: f64,
    /// Gamma range of the whole image (MIN,MAX; 1,1: none).
    #[arg(long, value_delimiter = ',', default_values_t = [1.0, 1.0])]
    pub gamma: Vec<f64>,
    /// Probability at which a pixel counts as the arm.
    #[arg(long, default_value_t = 0.5)]
    pub threshold: f32,
    /// Start from an earlier run's segmenter.safetensors (same architecture; its
    /// segmenter.json beside it says whether it is on pretrained features).
    #[arg(long)]
    pub init: Option<PathBuf>,
    #[command(flatten)]
    pub pretrained: super::train::BackboneArgs,
    /// DREAM folders with masks (renders, or real frames after `label --masks`) whose mask
    /// IoU and crops go to WORK_DIR/segmenter.val.jsonl every --val-every steps; each
    /// further set's figures are prefixed with its folder's name.
    #[arg(long)]
    pub val_data: Vec<PathBuf>,
    #[arg(long, default_value_t = 250)]
    pub val_every: usize,
}

pub fn train_segmenter(a: TrainSegmenterArgs) -> Result<()> {
    let robot = a.common.robot.load()?;
    let widths: [usize; 3] = a.widths.as_slice().try_into().map_err(|_| anyhow::anyhow!("--widths: expected three numbers, e.g. 24,48,96"))?;
    for (name, p) in [("--zoom-in", a.zoom_in), ("--wash", a.wash)] {
        if !(0.0..=1.0).contains(&p) {
            bail!("{name} {p}: expected a probability in [0, 1]");
        }
    }
    let gamma = match a.gamma.as_slice() {
        &[lo, hi] if lo > 0.0 && lo <= hi => (lo, hi),
        _ => bail!("--gamma {:?}: expected MIN,MAX with 0 < MIN <= MAX, e.g. 0.7,1.5", a.gamma),
    };
    let mut arch = DetectorNetConfig { input: a.input, stem: a.stem, widths, keypoints: 0, head: a.head, heat_stride: 2 };
    let pretrained = pretrained_start(&a)?;
    if let Some(net) = &pretrained {
        let (h, w, c) = net.cfg.shapes(a.input, a.input).last().copied().unwrap_or((0, 0, 0));
        if c != 1 || h == 0 || h != w || a.input % h != 0 {
            bail!("train-segmenter: the network gives {c} maps of {h} x {w} at {0} x {0}; expected one square map at a whole stride", a.input);
        }
        arch.heat_stride = a.input / h;
        eprintln!("train-segmenter: pretrained features, {} layers, the mask at stride {}", net.cfg.layers.len(), arch.heat_stride);
    }
    let opts = super::train::options_continuing(&a.common, a.init.as_deref(), "segmenter")?;
    let t = SegmenterTraining { arch, data: a.data.clone(), augment: SegmentAugment { zoom_in: a.zoom_in, wash: a.wash, gamma, ..SegmentAugment::default() }, threshold: a.threshold, init: a.init.clone(), opts, val_data: a.val_data.clone(), val_every: a.val_every, freeze_layers: a.pretrained.frozen_prefix(pretrained.is_some())?, pretrained };
    let cfg = run_segmenter(&robot, &t, &a.common.out)?.cfg;
    outln!("segmenter: {} steps, final loss {:.5}, {:.0} s -> {}", cfg.training.steps, cfg.training.final_loss, cfg.training.wall_s, a.common.out.display());
    Ok(())
}

/// The network on pretrained features to train, if any: `--backbone` with a new one-map
/// head, or `--init FILE` whose segmenter.json beside it holds one.
fn pretrained_start(a: &TrainSegmenterArgs) -> Result<Option<robokeygen::nn::convnet::ConvNet>> {
    use robokeygen::nn::convnet::ConvNet;
    let from_init = match &a.init {
        Some(init) => {
            let json = init.with_file_name("segmenter.json");
            let cfg: SegmenterConfig = robokeygen::weights::read_config(&json)?;
            cfg.convnet.map(|c| ConvNet::from_tensors(c, robokeygen::weights::read_safetensors(init)?, &init.display().to_string())).transpose()?
        }
        None => None,
    };
    let net = match (from_init, &a.pretrained.backbone) {
        (Some(net), _) => net,
        (None, Some(bb)) => {
            let (dir, name) = (bb.parent().unwrap_or(std::path::Path::new(".")), bb.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default());
            ConvNet::load(dir, &name)?.with_head(1, a.input, a.common.seed)?
        }
        (None, None) => return Ok(None),
    };
    let mut net = a.pretrained.with_fine_head(net, a.common.seed)?;
    net.cfg.input.height = a.input;
    net.cfg.input.width = a.input;
    Ok(Some(net))
}

#[derive(clap::Args, Debug)]
pub struct SegmentArgs {
    /// DREAM folder with images; frames with a `NNNNNN.mask.png` are scored against it.
    pub dataset: PathBuf,
    /// Weights folder with segmenter.json + segmenter.safetensors; default: the shipped Panda's.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// One line per frame (IoU, the crop, whether it holds the arm) here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write each frame's mask as DIR/FRAME.mask.png (255 the arm).
    #[arg(long)]
    pub write_masks: Option<PathBuf>,
    /// Write the summary as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "auto")]
    pub backend: Backend,
    #[arg(long, default_value = "m")]
    pub units: LengthUnit,
    /// Score the keypoint detector's own mask map on the whole frame (its first pass)
    /// instead of a segmenter's, at this probability threshold.
    #[arg(long, value_name = "THRESHOLD")]
    pub from_detector: Option<f32>,
    #[command(flatten)]
    pub robot: RobotArgs,
}

pub fn segment(a: SegmentArgs) -> Result<()> {
    let robot = a.robot.load()?;
    let weights = a.weights.clone().unwrap_or_else(builtin_weights_dir);
    let ctx = gpu_context(a.backend)?;
    // what gives the masks: the folder's segmenter, or its detector's own mask map
    enum Source {
        Segmenter(Segmenter),
        Detector(robokeygen::detect::Detector, f32),
    }
    let source = match a.from_detector {
        Some(t) if !(t > 0.0 && t < 1.0) => bail!("--from-detector {t}: expected a threshold in (0, 1)"),
        Some(t) => Source::Detector(robokeygen::detect::Detector::load_on_context(&weights, &robot, ctx)?, t),
        None if !Segmenter::present(&weights) => bail!("{}: no segmenter.json (train one with `robokeygen train-segmenter`)", weights.display()),
        None => Source::Segmenter(Segmenter::load(&weights, ctx)?),
    };
    let mask_fn = |img: &image::RgbImage| match &source {
        Source::Segmenter(s) => s.mask(img),
        Source::Detector(d, t) => d.whole_image_mask(img, *t),
    };
    let (margin, backend) = match &source {
        Source::Segmenter(s) => (s.margin, s.backend_name()),
        Source::Detector(d, _) => (robokeygen::segment::MASK_CROP_MARGIN, d.backend_name()),
    };
    let masker = robokeygen::segment::eval::Masker { mask: &mask_fn, margin, write_to: a.write_masks.as_deref() };
    let bar = ProgressBar::new(0);
    bar.set_style(ProgressStyle::with_template("segment [{elapsed_precise}] {pos} frames {per_sec}").expect("template"));
    let t0 = std::time::Instant::now();
    let e = evaluate_masks(&robot, &masker, &a.dataset, a.units, || bar.inc(1))?;
    let wall = t0.elapsed().as_secs_f64();
    bar.finish_and_clear();
    if let Some(out) = &a.out {
        let mut text = String::new();
        for f in &e.per_frame {
            text.push_str(&serde_json::to_string(f)?);
            text.push('\n');
        }
        robokeygen::util::write_atomic(out, text.as_bytes())?;
    }
    if let Some(p) = &a.json {
        let mut text = serde_json::to_string_pretty(&e)?;
        text.push('\n');
        robokeygen::util::write_atomic(p, text.as_bytes())?;
    }
    for f in e.per_frame.iter().filter(|f| !f.ok) {
        outln!("segment: {}: {}", f.frame, f.error.as_deref().unwrap_or("failed"));
    }
    outln!(
        "segment: {} frames ({} failed, {} without an arm found); mask IoU mean {:.3}, median {:.3} over {} frames with a mask; the crop holds the arm on {:.1} %, every keypoint in the image on {:.1} %, its side {:.2} x the true mask's crop (median); {:.1} frames/s on {}",
        e.frames, e.failed, e.no_arm, e.mean_iou, e.median_iou, e.iou_frames, e.holds_arm_pct, e.holds_keypoints_pct, e.median_side_ratio, e.frames as f64 / wall.max(1e-9), backend
    );
    if e.frames > 0 && e.failed == e.frames {
        bail!("{}: no frame could be segmented", a.dataset.display());
    }
    Ok(())
}
