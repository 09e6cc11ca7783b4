//! Command-line definitions; each subcommand is a few lines over the library.

/// println! that ends the process quietly when stdout is closed (`robokeygen eval | head`)
/// instead of panicking.
macro_rules! outln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let mut out = std::io::stdout().lock();
        if let Err(e) = writeln!(out, $($arg)*) {
            if e.kind() == std::io::ErrorKind::BrokenPipe {
                std::process::exit(0);
            }
        }
    }};
}


mod adapt;
mod bench;
mod bench_render;
mod bench_train;
mod calibrate;
mod estimate;
mod experiments;
mod detect;
mod experiments_backends;
mod experiments_detect;
mod experiments_estimate;
mod experiments_real;
mod experiments_adapt;
mod experiments_lift;
mod experiments_training;
mod experiments_render;
mod experiments_stages;
mod label;
mod lift;
mod merge;
mod plot_curve;
mod regenerate;
mod robot;
mod segment;
mod selftest;
mod synth;
mod synth_rgb;
mod train;
mod train_robot;
mod train_robot_eval;
mod weights;

use anyhow::Result;
use clap::{Parser, Subcommand};
use robokeygen::data::shard::Shard;
use robokeygen::robot::{PackageMap, RobotModel};
use std::path::PathBuf;

#[derive(Parser, Debug)]
#[command(name = "robokeygen", version, about = "Robot arm pose and joint angles from keypoints and images")]
pub struct Cli {
    #[command(subcommand)]
    pub cmd: Cmd,
}

/// Options that pick the robot.
#[derive(clap::Args, Debug, Clone)]
pub struct RobotArgs {
    /// Robot directory (robot.json + URDF); default: the built-in Panda.
    #[arg(long)]
    pub robot: Option<PathBuf>,
    /// Resolve package://NAME/... as DIR/... (repeatable); ROS_PACKAGE_PATH is searched too.
    #[arg(long = "package", value_name = "NAME=DIR")]
    pub packages: Vec<String>,
}

impl RobotArgs {
    pub fn load(&self) -> Result<RobotModel> {
        let dir = self.robot.clone().unwrap_or_else(RobotModel::builtin_panda_dir);
        RobotModel::load(&dir, &package_map(&self.packages)?)
    }
}

/// ROS_PACKAGE_PATH's packages and the `--package NAME=DIR` mappings given.
pub fn package_map(specs: &[String]) -> Result<PackageMap> {
    let mut map = PackageMap::from_env();
    for p in specs {
        map.add_spec(p)?;
    }
    Ok(map)
}

/// How a batch command writes its lines.
#[derive(clap::Args, Debug, Clone)]
pub struct OutputArgs {
    /// Go on from the lines a killed (or finished) run left in OUT.partial (or OUT): their
    /// frames are skipped, and the result equals an unbroken run.
    #[arg(long)]
    pub resume: bool,
    /// Write each frame's time per stage (`ms`) into its line; off, lines are
    /// byte-identical between runs with the same seed and input.
    #[arg(long)]
    pub timings: bool,
    /// OUT is a folder: one file per sequence folder of the input (OUT/seq0000.jsonl, ...),
    /// each moved into place when its sequence is done (`robokeygen merge` joins them).
    #[arg(long)]
    pub per_sequence: bool,
    /// Take only shard I of N (from 0): a contiguous block of whole sequences, each frame's
    /// line as the unsharded run writes it (docs/scale-out.md).
    #[arg(long, value_name = "I/N")]
    pub shard: Option<Shard>,
}

impl OutputArgs {
    /// The options for a run writing `out`; a killed run's `OUT.partial` is never thrown
    /// away without being asked (per sequence, each file's is checked when the run has
    /// listed its sequences).
    pub fn options(&self, out: &std::path::Path) -> Result<robokeygen::data::resume::OutputOptions> {
        let partial = robokeygen::data::resume::partial_path(out);
        if !self.resume && !self.per_sequence && partial.exists() {
            anyhow::bail!("{}: lines of an unfinished run are here; pass --resume to go on from them, or remove the file to start again", partial.display());
        }
        Ok(robokeygen::data::resume::OutputOptions { resume: self.resume, timings: self.timings, per_sequence: self.per_sequence, shard: self.shard.unwrap_or_default() })
    }
}

#[derive(Subcommand, Debug)]
pub enum Cmd {
    /// Train the score network (lifting 2D keypoints to 3D).
    TrainLift(train::TrainLiftArgs),
    /// Train the joint-angle network.
    TrainAngles(train::TrainAnglesArgs),
    /// Train the regression baseline (Martinez et al. 2017) on the same sampled data.
    TrainRegress(train::TrainRegressArgs),
    /// Train the 2D keypoint detector on rendered crops (`synth --crop 160`).
    TrainDetector(detect::TrainDetectorArgs),
    /// Train the segmentation stage (the arm's mask over the whole frame) on rendered frames.
    TrainSegmenter(segment::TrainSegmenterArgs),
    /// Every network a robot of your own needs (`robot init` first), stage by stage within a
    /// CPU budget, resumable, then its figures on its own page (docs/robots/NAME.md).
    TrainRobot(train_robot::TrainRobotArgs),
    /// The arm's mask and the crop it places for every frame of a DREAM folder, scored
    /// against the frames' masks where they have them.
    Segment(segment::SegmentArgs),
    /// Robot pose and joint angles from RGB frames (a DREAM folder or a folder of images).
    Estimate(estimate::EstimateArgs),
    /// Renders a short clip of the built-in Panda (or --robot with --weights), estimates it online, writes overlays.
    Demo(estimate::DemoArgs),
    /// 2D keypoints of every frame of a DREAM folder, from its images.
    Detect(detect::DetectArgs),
    /// Pixel error and PCK of detected keypoints against a DREAM folder.
    #[command(name = "eval-2d")]
    Eval2d(detect::Eval2dArgs),
    /// Sample 2D-3D keypoint sequences and write them as DREAM folders.
    SynthKeypoints(synth::SynthKeypointsArgs),
    /// Render RGB datasets (DREAM folders) with domain randomisation; `synth contact-sheet` views them.
    Synth(synth_rgb::SynthArgs),
    /// Tile frames of a DREAM folder with their keypoints drawn into one PNG.
    ContactSheet(synth_rgb::ContactSheetArgs),
    /// Lift the 2D keypoints of a DREAM folder to robot pose and joint angles.
    Lift(lift::LiftArgs),
    /// ADD / AUC@0.1 of predictions against a DREAM folder's ground truth.
    Eval(lift::EvalArgs),
    /// Join the per-sequence files of a run (`--per-sequence`, all shards) into one file.
    Merge(merge::MergeArgs),
    /// Ground-truth keypoints, by forward kinematics, for a DREAM folder whose frames hold
    /// joints and a base pose (a real video with encoder readings and a calibration).
    Label(label::LabelArgs),
    /// One fixed camera's pose relative to the robot base, from a video's 2D keypoints and
    /// its joint readings (`--static`).
    Calibrate(calibrate::CalibrateArgs),
    /// The detector and the segmentation stage fine-tuned on a video of your own camera,
    /// labelled by its joint readings through a fitted camera pose (`--static`).
    Adapt(adapt::AdaptArgs),
    /// Validation figures of training runs (NAME.val.jsonl) against CPU hours, as a PNG.
    PlotCurve(plot_curve::PlotCurveArgs),
    /// Speed figures (frames per second per stage).
    #[command(subcommand)]
    Bench(bench::Bench),
    /// Measured experiments written to docs/.
    #[command(subcommand)]
    Experiments(experiments::Experiments),
    /// Checks of this machine's GPU against the CPU reference (`selftest gpu`).
    #[command(subcommand)]
    Selftest(selftest::Selftest),
    /// Weight files: `weights half` stores shipped weights in half precision.
    #[command(subcommand)]
    Weights(weights::Weights),
    /// A robot of your own: `robot init URDF --out DIR` chooses its keypoints.
    #[command(subcommand)]
    Robot(robot::Robot),
}

pub fn run(cli: Cli) -> Result<()> {
    match cli.cmd {
        Cmd::TrainLift(a) => train::train_lift(a),
        Cmd::TrainAngles(a) => train::train_angles(a),
        Cmd::TrainRegress(a) => train::train_regress(a),
        Cmd::TrainDetector(a) => detect::train_detector(a),
        Cmd::TrainRobot(a) => train_robot::train_robot(a),
        Cmd::TrainSegmenter(a) => segment::train_segmenter(a),
        Cmd::Segment(a) => segment::segment(a),
        Cmd::Estimate(a) => estimate::estimate(a),
        Cmd::Demo(a) => estimate::demo(a),
        Cmd::Detect(a) => detect::detect(a),
        Cmd::Eval2d(a) => detect::eval_2d(a),
        Cmd::SynthKeypoints(a) => synth::synth_keypoints(a),
        Cmd::Synth(a) => synth_rgb::synth(a),
        Cmd::ContactSheet(c) => synth_rgb::sheet(c),
        Cmd::Lift(a) => lift::lift(a),
        Cmd::Eval(a) => lift::eval(a),
        Cmd::Merge(a) => merge::merge(a),
        Cmd::Label(a) => label::label(a),
        Cmd::Calibrate(a) => calibrate::calibrate(a),
        Cmd::Adapt(a) => adapt::adapt(a),
        Cmd::Experiments(e) => experiments::run(e),
        Cmd::PlotCurve(a) => plot_curve::run(a),
        Cmd::Bench(b) => bench::run(b),
        Cmd::Robot(r) => robot::run(r),
        Cmd::Weights(w) => weights::run(w),
        Cmd::Selftest(s) => selftest::run(s),
    }
}

/// Exit codes scripts can rely on: 1 bad input or failure, 2 usage (clap's own).
pub fn exit_code(_e: &anyhow::Error) -> i32 {
    1
}

/// The command line as typed, for weight configs.
pub fn command_line() -> String {
    let mut args: Vec<String> = std::env::args().collect();
    if let Some(a) = args.first_mut() {
        *a = "robokeygen".into();
    }
    // an argument with spaces or quotes is quoted, so that the line can be pasted back
    let quoted: Vec<String> = args.iter().map(|a| if a.is_empty() || a.contains(|c: char| c.is_whitespace() || c == '"' || c == '\'') { format!("'{}'", a.replace('\'', "'\\''")) } else { a.clone() }).collect();
    quoted.join(" ")
}
