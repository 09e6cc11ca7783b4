//! `estimate`: RGB frames to pose and joint angles; `demo`: the built-in Panda end to end.

use super::synth_rgb::{read_intrinsics, synth, SynthArgs};
use super::{OutputArgs, RobotArgs};
use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use robokeygen::data::dream::LengthUnit;
use robokeygen::estimate::run::{estimate_dataset, EstimateMode, EstimateRun, EstimateStats};
use robokeygen::util::write_png;
use robokeygen::estimate::Estimator;
use robokeygen::lift::{builtin_weights_dir, Backend};
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum EstimateModeArg {
    Single,
    Online,
}

impl From<EstimateModeArg> for EstimateMode {
    fn from(m: EstimateModeArg) -> Self {
        match m {
            EstimateModeArg::Single => EstimateMode::Single,
            EstimateModeArg::Online => EstimateMode::Online,
        }
    }
}

#[derive(clap::Args, Debug)]
pub struct EstimateArgs {
    /// A DREAM folder, or a folder of images with --camera.
    pub input: PathBuf,
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, value_enum, default_value = "online")]
    pub mode: EstimateModeArg,
    /// Camera of a folder of images: JSON with fx, fy, cx, cy, width, height, or a ROS
    /// camera_info YAML (.yaml / .yml).
    #[arg(long)]
    pub camera: Option<PathBuf>,
    /// Write the estimate drawn over each frame here (PNG).
    #[arg(long)]
    pub overlay: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "auto")]
    pub backend: Backend,
    /// Weights folder (detector.*, lift.*, angles.*); default: the shipped Panda's.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    #[arg(long, default_value = "m")]
    pub units: LengthUnit,
    /// Refuse answers that reproject worse than this after refinement, pixels per 640 px
    /// of width: the frame gets `ok: false` with the residual in its reason (0 = off).
    #[arg(long, default_value_t = robokeygen::lift::LiftOptions::default().max_residual_px)]
    pub max_residual_px: f64,
    /// Online: drop the track when the fitted robot reprojects worse than this, pixels per
    /// 640 px of width (the next frame starts afresh).
    #[arg(long, default_value_t = robokeygen::estimate::TrackLimits::default().residual_px)]
    pub lost_residual_px: f64,
    /// Online: drop the track when the lifted candidates spread wider than this, metres
    /// (default: never; see `TrackLimits::spread_m`).
    #[arg(long, default_value_t = robokeygen::estimate::TrackLimits::default().spread_m)]
    pub lost_spread_m: f64,
    /// Decode each keypoint's second heatmap peak when it reaches this share of the first,
    /// and let the pose fits take it where it is the nearer of the two (0: off).
    #[arg(long, default_value_t = robokeygen::detect::detector::SECOND_PEAK_RATIO)]
    pub second_peak: f32,
    /// The pose fits weigh each keypoint by min(1, confidence / 0.7)^P, the detector's
    /// confidence (0: every keypoint weighs 1).
    #[arg(long, default_value_t = robokeygen::lift::LiftOptions::default().confidence_power)]
    pub confidence_power: f64,
    /// The confidence at and above which a keypoint weighs 1 (with --confidence-power).
    #[arg(long, default_value_t = robokeygen::lift::LiftOptions::default().confidence_full)]
    pub confidence_full: f64,
    #[command(flatten)]
    pub output: OutputArgs,
    #[command(flatten)]
    pub robot: RobotArgs,
}

fn run_estimate(est: &Estimator, run: &EstimateRun) -> Result<EstimateStats> {
    let bar = ProgressBar::new(0);
    bar.set_style(ProgressStyle::with_template("estimate [{elapsed_precise}] {pos} frames {per_sec}").expect("template"));
    let st = estimate_dataset(est, run, || bar.inc(1))?;
    bar.finish_and_clear();
    let ms: Vec<String> = st.mean_ms.iter().map(|(n, v)| format!("{n} {v:.1}")).collect();
    outln!("estimate: {} frames ({} failed) -> {}; {:.1} frames/s; ms/frame: {}", st.frames, st.failed, run.out.display(), st.frames as f64 / st.wall_s.max(1e-9), ms.join(", "));
    Ok(st)
}

pub fn estimate(a: EstimateArgs) -> Result<()> {
    let output = a.output.options(&a.out)?;
    let camera = a.camera.as_deref().map(read_intrinsics).transpose()?;
    let mut est = Estimator::for_robot(&a.weights.clone().unwrap_or_else(builtin_weights_dir), a.robot.load()?, a.backend)?;
    est.opts.max_residual_px = a.max_residual_px;
    est.opts.confidence_power = a.confidence_power;
    est.opts.confidence_full = a.confidence_full;
    // the lifter checks its options; once here, rather than as every frame's error
    robokeygen::lift::Lifter::new(&est.robot, &est.models, est.opts.clone()).context("--confidence-power / --confidence-full")?;
    est.track.residual_px = a.lost_residual_px;
    est.track.spread_m = a.lost_spread_m;
    est.detector.second_peak = (a.second_peak > 0.0).then_some(a.second_peak);
    let run = EstimateRun { input: &a.input, camera, out: &a.out, mode: a.mode.into(), overlay: a.overlay.as_deref(), units: a.units, output };
    run_estimate(&est, &run).map(|_| ())
}

#[derive(clap::Args, Debug)]
pub struct DemoArgs {
    /// Everything goes here: the rendered clips, predictions, overlays, the sheet.
    #[arg(long, default_value = "runs/demo")]
    pub out: PathBuf,
    /// Frames in all, split evenly into --clips clips (each with its own scene and motion).
    #[arg(long, default_value_t = 24)]
    pub frames: usize,
    #[arg(long, default_value_t = 4)]
    pub clips: usize,
    #[arg(long, default_value = "xbox62")]
    pub camera: String,
    /// Camera-to-arm distance, metres: where users' cameras sit (the working range's near bands).
    #[arg(long, value_delimiter = ',', value_name = "MIN,MAX", default_value = "1.0,2.0")]
    pub distance: Vec<f64>,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long, value_enum, default_value = "auto")]
    pub backend: Backend,
    /// Weights folder; default: the shipped Panda's (a robot of one's own: `train-robot`'s --out).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    #[command(flatten)]
    pub robot: RobotArgs,
}

/// Side of a demo sheet's tile: each overlay cut to the arm and scaled to this.
const DEMO_TILE: u32 = 320;
/// The arm's cut: this many times the true keypoints' box, so the whole skeleton shows.
const DEMO_CROP_MARGIN: f64 = 1.5;
/// Tiles on the sheet at most (spread evenly over the frames).
const DEMO_TILES: usize = 12;

/// Renders clips of the robot (the built-in Panda unless --robot) at 1-2 m over randomised scenes, estimates them
/// online with overlays, and prints the accuracy against the renders' ground truth with its
/// interval and the frames per second; the sheet shows each overlay cut to the arm.
pub fn demo(a: DemoArgs) -> Result<()> {
    if a.clips == 0 || a.frames < a.clips {
        anyhow::bail!("demo: --frames {} --clips {}: expected at least one frame per clip", a.frames, a.clips);
    }
    let robot_args = a.robot.clone();
    let clip = a.out.join("clip");
    // resume: the same --out renders the same clips, so a second demo reuses them
    let seq_len = a.frames / a.clips;
    synth(SynthArgs { props: 2, resume: true, distance: Some(a.distance.clone()), ..SynthArgs::new(&a.camera, seq_len * a.clips, seq_len, a.seed, clip.clone(), &robot_args) })?;
    let weights = a.weights.clone().unwrap_or_else(builtin_weights_dir);
    let est = Estimator::for_robot(&weights, robot_args.load()?, a.backend)?;
    let preds = a.out.join("preds.jsonl");
    let overlays = a.out.join("overlay");
    let run = EstimateRun { input: &clip, camera: None, out: &preds, mode: EstimateMode::Online, overlay: Some(&overlays), units: LengthUnit::M, output: Default::default() };
    let st = run_estimate(&est, &run)?;
    let (s, per_frame) = robokeygen::eval::evaluate(&clip, &preds, LengthUnit::M, &est.robot.keypoints.metric_names)?;
    let interval = robokeygen::eval::spread::auc_spread(&per_frame).map_or(String::new(), |sp| format!(" (90 % interval over the {} clips {:.1} - {:.1})", sp.sequences, sp.lo, sp.hi));
    outln!(
        "demo: {} frames online at {:.1}-{:.1} m, AUC@0.1 {:.2}{interval}, median ADD {:.1} mm, {} missed; {:.1} frames/s ({})",
        s.frames,
        a.distance.first().copied().unwrap_or(f64::NAN),
        a.distance.last().copied().unwrap_or(f64::NAN),
        s.auc,
        s.median * 1e3,
        s.misses,
        st.frames as f64 / st.wall_s.max(1e-9),
        est.detector.backend_name()
    );
    let sheet = arm_sheet(&clip, &overlays)?;
    let sheet_path = a.out.join("overlays.png");
    write_png(&sheet_path, &sheet)?;
    outln!("demo: overlays in {}, contact sheet cut to the arm {} (yellow: estimate, green: ground truth, blue dots: detected keypoints)", overlays.display(), sheet_path.display());
    Ok(())
}

/// Up to [`DEMO_TILES`] overlays of `clip`'s frames (evenly spread), each cut to the arm
/// (its true keypoints' box) and scaled to a [`DEMO_TILE`] px square, four to a row.
fn arm_sheet(clip: &Path, overlays: &Path) -> Result<image::RgbImage> {
    use robokeygen::data::dream::{read_frame, scan_dataset};
    use robokeygen::detect::crop::{crop_image, CropBox};
    let ds = scan_dataset(clip)?;
    let frames: Vec<_> = ds.frames().map(|(_, f)| f).filter(|f| overlays.join(format!("{}.png", f.name)).is_file()).collect();
    if frames.is_empty() {
        anyhow::bail!("{}: no overlay was written (every frame failed)", overlays.display());
    }
    let n = frames.len().min(DEMO_TILES);
    let mut tiles = Vec::with_capacity(n);
    for i in 0..n {
        let f = frames[i * frames.len() / n];
        let img = robokeygen::util::read_rgb(&overlays.join(format!("{}.png", f.name)))?;
        let truth: Vec<glam::DVec2> = read_frame(&f.path, LengthUnit::M)?.keypoints.iter().filter_map(|k| k.projected_location).collect();
        let bx = CropBox::around(&truth, DEMO_CROP_MARGIN).unwrap_or_else(|| CropBox::full_image(img.width(), img.height()));
        tiles.push(crop_image(&img, &bx, DEMO_TILE));
    }
    Ok(robokeygen::render::sheet::tile(&tiles, 4, DEMO_TILE, DEMO_TILE))
}

