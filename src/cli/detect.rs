//! `train-detector`, `detect`, `eval-2d`: the 2D keypoint stage.

use super::train::CommonTrain;
use super::{OutputArgs, RobotArgs};
use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};
use robokeygen::data::dream::LengthUnit;
use robokeygen::detect::run::{detect_dataset, DetectMode, DetectRun};
use robokeygen::detect::Detector;
use robokeygen::eval::keypoints2d::evaluate_2d;
use robokeygen::lift::{builtin_weights_dir, Backend};
use robokeygen::nn::detector::DetectorNetConfig;
use robokeygen::train::detector::{train_detector as run_detector, DetectorLoss, DetectorTraining};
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
    #[arg(long, default_value_t = 16)]
    pub stem: usize,
    #[arg(long, value_delimiter = ',', default_values_t = [24, 48, 96])]
    pub widths: Vec<usize>,
    /// Channels the head reads (the last up stage's output).
    #[arg(long, default_value_t = 32)]
    pub head: usize,
    #[arg(long, default_value_t = 0.5)]
    pub mask_weight: f64,
    /// Extra weight of the heatmap pixels near each peak (target above 0.1).
    #[arg(long, default_value_t = 0.0)]
    pub peak_weight: f64,
    /// Target Gaussian sigma in heatmap pixels.
    #[arg(long, default_value_t = 1.5)]
    pub heat_sigma: f64,
    /// Weight of the soft-argmax L1 loss on keypoint coordinates (heatmap pixels).
    #[arg(long, default_value_t = 0.0)]
    pub coord_weight: f64,
    /// Weight of the distribution loss: KL(target || map) with both normalised over the map.
    #[arg(long, default_value_t = 0.0)]
    pub dist_weight: f64,
    /// Fraction of samples zoomed out (the render inside a black border, the arm small, as
    /// in a letterboxed whole frame).
    #[arg(long, default_value_t = 0.0)]
    pub zoom_out: f64,
    /// Share of samples whose background the arm's mask greys out (grown by 0 to 2 x
    /// --mask-grow pixels): the detector then reads crops masked by the segmentation stage
    /// (a segmenter.json beside it), the paper's RGB + mask input. 0: plain RGB.
    #[arg(long, default_value_t = 0.0)]
    pub mask_input: f64,
    /// Input pixels the segmentation stage's mask is grown by at inference.
    #[arg(long, default_value_t = 6)]
    pub mask_grow: usize,
    /// Start from an earlier run's detector.safetensors (same architecture).
    #[arg(long)]
    pub init: Option<PathBuf>,
    #[command(flatten)]
    pub pretrained: super::train::BackboneArgs,
    /// `pretrained`: start from the backbone's weights; `random`: the same network with
    /// every weight drawn anew (`ConvNet::reinitialised`), the comparison's other arm.
    #[arg(long, value_enum, default_value = "pretrained")]
    pub backbone_init: BackboneInit,
    /// Which implementation computes the steps: the hand-written pass (fast) or candle's
    /// autograd (the reference).
    #[arg(long, value_enum, default_value_t = super::train::EngineArg::Backprop)]
    pub engine: super::train::EngineArg,
    /// A DREAM folder of whole frames never trained on (`robokeygen synth`): the EMA
    /// weights' single-frame median px and PCK go to WORK_DIR/detector.val.jsonl every
    /// --val-every steps, with the run's wall and CPU seconds. Repeatable: each further
    /// set's figures are prefixed with its folder name (e.g. the real development set's,
    /// `panda_1_unique.median_px` for `plot-curve --y`).
    #[arg(long)]
    pub val_data: Vec<PathBuf>,
    #[arg(long, default_value_t = 250)]
    pub val_every: usize,
    /// A weights folder with a segmentation stage (segmenter.json) that validation runs the
    /// detector with (placing the first crop, and masking crops with --mask-input).
    #[arg(long)]
    pub val_segmenter: Option<PathBuf>,
    /// Train the second stage instead of the first (`detect::refine`, written as
    /// OUT/refiner.json + .safetensors, to put beside a detector.json): patches around one
    /// keypoint each, their side this share of the arm's extent (0.8-1.2 x it in training).
    #[arg(long, value_name = "SHARE")]
    pub patch: Option<f64>,
    /// The first stage's error that the second stage's patches are centred with, per axis,
    /// over the arm's extent: NEAR std, the FAR_SHARE of misses, their FAR std.
    #[arg(long, value_delimiter = ',', value_name = "NEAR,FAR_SHARE,FAR", default_values_t = [0.012, 0.25, 0.05])]
    pub patch_error: Vec<f64>,
    /// For --patch with --val-data: the weights folder of the first stage it refines.
    #[arg(long)]
    pub val_first_stage: Option<PathBuf>,
}

/// The second stage's patch sampling from `--patch` and `--patch-error`.
fn patch_sampling(a: &TrainDetectorArgs) -> Result<Option<robokeygen::train::detector_data::PatchSampling>> {
    let Some(side) = a.patch else { return Ok(None) };
    if !(side.is_finite() && side > 0.0 && side <= 2.0) {
        anyhow::bail!("--patch {side}: expected a share of the arm's extent in (0, 2]");
    }
    let [near, far_share, far] = a.patch_error[..] else {
        anyhow::bail!("--patch-error {:?}: expected three numbers, NEAR,FAR_SHARE,FAR", a.patch_error);
    };
    if !(near >= 0.0 && far >= 0.0 && (0.0..=1.0).contains(&far_share) && near.is_finite() && far.is_finite()) {
        anyhow::bail!("--patch-error {near},{far_share},{far}: expected NEAR >= 0, FAR_SHARE in [0, 1], FAR >= 0");
    }
    if !a.val_data.is_empty() && a.val_first_stage.is_none() {
        anyhow::bail!("--patch with --val-data: validation needs --val-first-stage, the first stage this one refines");
    }
    Ok(Some(robokeygen::train::detector_data::PatchSampling { side: (0.8 * side, 1.2 * side), near, far_share, far }))
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BackboneInit {
    Pretrained,
    Random,
}

/// The network to train on pretrained features, if any: `--backbone` with a new head, or
/// `--init FILE` whose detector.json beside it holds one; sets `arch`'s heatmap stride.
fn pretrained_start(a: &TrainDetectorArgs, arch: &mut DetectorNetConfig) -> Result<Option<robokeygen::nn::convnet::ConvNet>> {
    use robokeygen::nn::convnet::ConvNet;
    let k = arch.keypoints;
    let mut net = match (&a.init, &a.pretrained.backbone) {
        (Some(init), _) if init.with_file_name("detector.json").is_file() => match convnet_detector(init)? {
            Some(net) => net,
            None if a.pretrained.backbone.is_some() => anyhow::bail!("--init {}: {} is a compact detector; --backbone needs one on pretrained features (or no --init)", init.display(), init.with_file_name("detector.json").display()),
            None => return Ok(None),
        },
        (_, Some(bb)) => {
            let (dir, name) = (bb.parent().unwrap_or(std::path::Path::new(".")), bb.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default());
            let features = ConvNet::load(dir, &name)?;
            let features = match a.backbone_init {
                BackboneInit::Pretrained => features,
                BackboneInit::Random => features.reinitialised(a.common.seed)?,
            };
            features.with_head(k + 1, a.input, a.common.seed)?
        }
        _ => return Ok(None),
    };
    net = a.pretrained.with_fine_head(net, a.common.seed)?;
    if net.cfg.input.height != a.input {
        // the graph is fully convolutional: only the recorded input size changes
        eprintln!("train-detector: the starting network saw {} px crops; this run trains it at {}", net.cfg.input.height, a.input);
        net.cfg.input.height = a.input;
        net.cfg.input.width = a.input;
    }
    arch.heat_stride = heat_stride(&net, a.input, k)?;
    eprintln!("train-detector: pretrained features, {} layers, maps at stride {}", net.cfg.layers.len(), arch.heat_stride);
    Ok(Some(net))
}

/// The network of a detector on pretrained features, `FILE` with its detector.json beside
/// it; `None` when that config is a compact detector's.
pub fn convnet_detector(file: &std::path::Path) -> Result<Option<robokeygen::nn::convnet::ConvNet>> {
    let json = file.with_file_name("detector.json");
    let cfg: robokeygen::nn::detector::DetectorConfig = robokeygen::weights::read_config(&json)?;
    cfg.convnet.map(|c| robokeygen::nn::convnet::ConvNet::from_tensors(c, robokeygen::weights::read_safetensors(file)?, &file.display().to_string())).transpose()
}

/// The stride of `net`'s maps at input side `input`, checked to be K + 1 maps at an
/// integer stride.
pub fn heat_stride(net: &robokeygen::nn::convnet::ConvNet, input: usize, k: usize) -> Result<usize> {
    let (h, w, c) = net.cfg.shapes(input, input).last().copied().unwrap_or((0, 0, 0));
    if h == 0 || input % h != 0 || c != k + 1 {
        anyhow::bail!("--input {input}: the network gives {c} maps of {h}x{w}; expected {} maps at an integer stride", k + 1);
    }
    Ok(input / h)
}

pub fn train_detector(a: TrainDetectorArgs) -> Result<()> {
    let robot = a.common.robot.load()?;
    let widths: [usize; 3] = a.widths.as_slice().try_into().map_err(|_| anyhow::anyhow!("--widths: expected three numbers, e.g. 32,64,128"))?;
    let mut arch = DetectorNetConfig { input: a.input, stem: a.stem, widths, keypoints: robot.keypoints.len(), head: a.head, heat_stride: 2 };
    let pretrained = pretrained_start(&a, &mut arch)?;
    let init = if pretrained.is_some() { None } else { a.init.clone() };
    if !(0.0..=1.0).contains(&a.mask_input) {
        anyhow::bail!("--mask-input {}: expected a probability in [0, 1]", a.mask_input);
    }
    let opts = super::train::options_continuing(&a.common, a.init.as_deref(), "detector")?;
    let t = DetectorTraining { arch, data: a.data.clone(), augment: DetectorAugment { zoom_out: a.zoom_out, mask_input: a.mask_input, mask_grow: a.mask_grow, patch: patch_sampling(&a)?, ..DetectorAugment::default() }, loss: DetectorLoss { heat_sigma: a.heat_sigma, peak_weight: a.peak_weight, mask_weight: a.mask_weight, coord_weight: a.coord_weight, dist_weight: a.dist_weight }, init, opts, engine: a.engine.engine(), validation: (!a.val_data.is_empty()).then(|| robokeygen::train::detector::DetectorValidation { data: a.val_data.clone(), every: a.val_every, segmenter: a.val_segmenter.clone(), first_stage: a.val_first_stage.clone() }), freeze_layers: a.pretrained.frozen_prefix(pretrained.is_some())?, pretrained };
    let cfg = run_detector(&robot, &t, &a.common.out)?.cfg;
    outln!("detector: {} steps, final loss {:.5}, {:.0} s -> {}", cfg.training.steps, cfg.training.final_loss, cfg.training.wall_s, a.common.out.display());
    Ok(())
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DetectModeArg {
    Single,
    Online,
    /// One pass in the crop the frame's true keypoints place (a diagnosis: the network
    /// once the crop is right).
    TruthCrop,
    /// As truth-crop, and a detector trained on masked crops gets each frame's true mask
    /// (NNNNNN.mask.png from `label --masks`) instead of its segmenter's.
    TruthMask,
}

#[derive(clap::Args, Debug)]
pub struct DetectArgs {
    /// DREAM folder with images (NNNNNN.rgb.jpg or .png beside each frame file).
    pub dataset: PathBuf,
    /// Keypoint lines, one per frame.
    #[arg(long)]
    pub out: PathBuf,
    /// single: every frame on its own; online: each frame's keypoints crop the next frame
    /// and fill its prior channel (per sequence folder).
    #[arg(long, value_enum, default_value = "online")]
    pub mode: DetectModeArg,
    /// Also write a copy of the folder's frame files with the detections as
    /// `projected_location`, for `robokeygen lift`.
    #[arg(long)]
    pub write_dream: Option<PathBuf>,
    /// Weights folder with detector.json + detector.safetensors; default: the shipped Panda's.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "auto")]
    pub backend: Backend,
    /// Length unit of the dataset's locations (only read with --write-dream).
    #[arg(long, default_value = "m")]
    pub units: LengthUnit,
    /// Side of the crop around the keypoints (of the first pass or the previous frame), in
    /// units of their bounding box's longer edge.
    #[arg(long, default_value_t = robokeygen::detect::detector::CROP_MARGIN)]
    pub crop_margin: f64,
    #[command(flatten)]
    pub output: OutputArgs,
    #[command(flatten)]
    pub robot: RobotArgs,
}

pub fn detect(a: DetectArgs) -> Result<()> {
    let output = a.output.options(&a.out)?;
    let robot = a.robot.load()?;
    let weights = a.weights.clone().unwrap_or_else(builtin_weights_dir);
    let mut detector = Detector::load(&weights, &robot, a.backend)?;
    detector.margin = a.crop_margin;
    let mode = match a.mode {
        DetectModeArg::Single => DetectMode::Single,
        DetectModeArg::Online => DetectMode::Online,
        DetectModeArg::TruthCrop => DetectMode::TruthCrop,
        DetectModeArg::TruthMask => DetectMode::TruthMask,
    };
    let bar = ProgressBar::new(0);
    bar.set_style(ProgressStyle::with_template("detect [{elapsed_precise}] {pos} frames {per_sec}").expect("template"));
    let run = DetectRun { dataset: &a.dataset, out: &a.out, mode, dream_out: a.write_dream.as_deref(), units: a.units, output };
    let st = detect_dataset(&robot, &detector, &run, || bar.inc(1))?;
    bar.finish_and_clear();
    outln!(
        "detect: {} frames ({} failed) -> {}; {:.2} passes/frame; ms/frame: crop {:.1}, network {:.1}, decode {:.2}; {:.1} frames/s on {}",
        st.frames, st.failed, a.out.display(), st.passes, st.mean_ms[0], st.mean_ms[1], st.mean_ms[2], st.frames as f64 / st.wall_s.max(1e-9), detector.backend_name()
    );
    Ok(())
}

#[derive(clap::Args, Debug)]
pub struct Eval2dArgs {
    /// DREAM folder with the ground-truth projected_location.
    pub dataset: PathBuf,
    /// Keypoint lines from `robokeygen detect`.
    pub keypoints: PathBuf,
    /// Write the figures as JSON here too.
    #[arg(long)]
    pub json: Option<PathBuf>,
    #[arg(long, default_value = "m")]
    pub units: LengthUnit,
    #[command(flatten)]
    pub robot: RobotArgs,
}

pub fn eval_2d(a: Eval2dArgs) -> Result<()> {
    let robot = a.robot.load()?;
    let e = evaluate_2d(&robot, &a.dataset, &a.keypoints, a.units)?;
    outln!("{} frames ({} without an answer); errors in px per 640 px of width\n{}", e.frames, e.failed_frames, e.markdown());
    if let Some(p) = &a.json {
        let mut text = serde_json::to_string_pretty(&e)?;
        text.push('\n');
        robokeygen::util::write_atomic(p, text.as_bytes())?;
    }
    Ok(())
}
