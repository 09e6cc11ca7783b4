//! Sampled keypoint sequences written as DREAM folders (one folder per sequence).

use super::dream::{write_camera_settings, write_frame, DreamFrame, FrameKeypoint, CAMERA_SETTINGS};
use super::synth::{sample_sequence, CameraRig, Motion, View};
use crate::robot::RobotModel;
use anyhow::{bail, Result};
use glam::DVec2;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use std::path::Path;

/// What to write.
pub struct KeypointSetSpec<'a> {
    pub rig: &'a CameraRig,
    /// Camera name for `_camera_settings.json`.
    pub camera_name: &'a str,
    pub frames: usize,
    pub seq_len: usize,
    pub seed: u64,
    /// Gaussian noise on `projected_location`, pixels per 640 px of width.
    pub noise_px: f64,
}

/// The DREAM frame of a sampled view: every name of every model point with its `location`,
/// and the `projected_location` and `visible` that `label(point index)` gives; the base
/// pose; the joints.
pub fn view_frame(robot: &RobotModel, v: &View, mut label: impl FnMut(usize) -> (DVec2, Option<bool>)) -> DreamFrame {
    let mut keypoints = Vec::new();
    for (i, p) in robot.keypoints.points.iter().enumerate() {
        let (uv, visible) = label(i);
        for name in &p.names {
            keypoints.push(FrameKeypoint { name: name.clone(), location: Some(v.points_cam[i]), projected_location: Some(uv), second_projected_location: None, confidence: None, visible });
        }
    }
    DreamFrame {
        class: robot.chain.name.clone(),
        location: Some(v.t_cam_base.translation),
        rotation: Some(v.t_cam_base.matrix3),
        keypoints,
        joints: robot.chain.dof_names().into_iter().zip(v.q.iter().copied()).collect(),
        extra: Default::default(),
    }
}

/// Writes `out/seqNNNN/` folders; sequence s draws from its own seed, so a set's first
/// sequences do not depend on how many follow.
pub fn write_keypoint_dataset(robot: &RobotModel, spec: &KeypointSetSpec, out: &Path, mut progress: impl FnMut()) -> Result<usize> {
    if spec.seq_len == 0 || spec.frames == 0 {
        bail!("frames and seq-len must be at least 1");
    }
    if !(spec.noise_px.is_finite() && spec.noise_px >= 0.0) {
        bail!("noise {} px: expected a finite number >= 0", spec.noise_px);
    }
    let n_seq = spec.frames.div_ceil(spec.seq_len);
    let mut left = spec.frames;
    for s in 0..n_seq {
        let len = left.min(spec.seq_len);
        left -= len;
        let mut rng = rand::rngs::StdRng::seed_from_u64(spec.seed.wrapping_mul(1_000_003).wrapping_add(s as u64));
        let views = sample_sequence(robot, spec.rig, &Motion::default(), len, &mut rng)?;
        let dir = out.join(format!("seq{s:04}"));
        write_camera_settings(&dir.join(CAMERA_SETTINGS), &views[0].intrinsics, spec.camera_name)?;
        let sigma = views[0].intrinsics.noise_px(spec.noise_px);
        let noise = Normal::new(0.0, sigma.max(1e-300))?;
        for (f, v) in views.iter().enumerate() {
            let frame = view_frame(robot, v, |i| {
                let uv = if sigma > 0.0 { v.uv[i] + DVec2::new(noise.sample(&mut rng), noise.sample(&mut rng)) } else { v.uv[i] };
                (uv, None)
            });
            write_frame(&dir.join(format!("{f:06}.json")), &frame)?;
            progress();
        }
    }
    Ok(n_seq)
}
