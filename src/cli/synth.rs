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
    /// Camera distance from the look-at point, metres (MIN,MAX).
    #[arg(long, value_delimiter = ',', default_values_t = [0.8, 3.0])]
    pub distance: Vec<f64>,
    /// Camera elevation above the base plane, degrees (MIN,MAX).
    #[arg(long, value_delimiter = ',', default_values_t = [-10.0, 70.0])]
    pub elevation: Vec<f64>,
    /// Camera roll bound, degrees.
    #[arg(long, default_value_t = 15.0)]
    pub roll: f64,
    /// Look-at point jitter around the arm's centre, metres (std per axis).
    #[arg(long, default_value_t = 0.1)]
    pub lookat_jitter: f64,
    /// Horizontal FOV range for `--camera random`, degrees (MIN,MAX).
    #[arg(long, value_delimiter = ',', default_values_t = [50.0, 100.0])]
    pub hfov: Vec<f64>,
    #[command(flatten)]
    pub robot: RobotArgs,
}

pub fn synth_keypoints(a: SynthKeypointsArgs) -> Result<()> {
    let robot = a.robot.load()?;
    let mut rig = CameraRig::from_camera_arg(&a.camera)?;
    let range = |v: &[f64], name: &str| -> Result<(f64, f64)> {
        match v {
            [lo, hi] if lo.is_finite() && hi.is_finite() && lo <= hi => Ok((*lo, *hi)),
            _ => anyhow::bail!("--{name} {v:?}: expected MIN,MAX with MIN <= MAX"),
        }
    };
    rig.distance = range(&a.distance, "distance")?;
    rig.elevation_deg = range(&a.elevation, "elevation")?;
    if rig.distance.0 <= 0.0 || rig.elevation_deg.0 < -89.0 || rig.elevation_deg.1 > 89.0 {
        anyhow::bail!("--distance must be > 0 and --elevation within -89..89 degrees");
    }
    if !(a.roll.is_finite() && a.roll >= 0.0 && a.lookat_jitter.is_finite() && a.lookat_jitter >= 0.0) {
        anyhow::bail!("--roll and --lookat-jitter: expected finite numbers >= 0");
    }
    rig.roll_deg = a.roll;
    rig.lookat_jitter = a.lookat_jitter;
    if let robokeygen::data::synth::IntrinsicsSource::Random { hfov_deg } = &mut rig.intrinsics {
        *hfov_deg = range(&a.hfov, "hfov")?;
        if hfov_deg.0 <= 1.0 || hfov_deg.1 >= 179.0 {
            anyhow::bail!("--hfov {:?}: expected degrees within 1..179", a.hfov);
        }
    }
    let spec = KeypointSetSpec { rig: &rig, camera_name: &a.camera, frames: a.frames, seq_len: a.seq_len, seed: a.seed, noise_px: a.noise_px };
    let bar = ProgressBar::new(a.frames as u64);
    let n_seq = write_keypoint_dataset(&robot, &spec, &a.out, || bar.inc(1))?;
    bar.finish_and_clear();
    eprintln!("synth-keypoints: {} frames in {n_seq} sequences -> {}", a.frames, a.out.display());
    Ok(())
}
