//! `synth-keypoints`: sampled 2D-3D keypoint sequences written as DREAM folders.

use super::RobotArgs;
use anyhow::Result;
use indicatif::ProgressBar;
use robokeygen::data::synth::CameraRig;
use robokeygen::data::synth_dream::{write_keypoint_dataset, KeypointSetSpec};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct SynthKeypointsArgs {
    /// Camera: a preset (train65, xbox62, rs70, azure93) or `random`.
    #[arg(long, default_value = "xbox62")]
    pub camera: String,
    #[arg(long, default_value_t = 100)]
    pub frames: usize,
    /// Frames per sequence (one DREAM folder each).
    #[arg(long, default_value_t = 20)]
    pub seq_len: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Gaussian noise on projected_location, pixels per 640 px of width (location stays exact).
    #[arg(long, default_value_t = 0.0)]
    pub noise_px: f64,
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub robot: RobotArgs,
}

pub fn synth_keypoints(a: SynthKeypointsArgs) -> Result<()> {
    let robot = a.robot.load()?;
    let rig = CameraRig::from_camera_arg(&a.camera)?;
    let spec = KeypointSetSpec { rig: &rig, camera_name: &a.camera, frames: a.frames, seq_len: a.seq_len, seed: a.seed, noise_px: a.noise_px };
    let bar = ProgressBar::new(a.frames as u64);
    let n_seq = write_keypoint_dataset(&robot, &spec, &a.out, || bar.inc(1))?;
    bar.finish_and_clear();
    eprintln!("synth-keypoints: {} frames in {n_seq} sequences -> {}", a.frames, a.out.display());
    Ok(())
}
