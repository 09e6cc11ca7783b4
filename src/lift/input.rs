//! From a DREAM frame to a [`FrameInput`]: each model point takes the `projected_location`
//! of whichever of its names the frame carries.

use super::FrameInput;
use crate::camera::Intrinsics;
use crate::data::dream::DreamFrame;
use crate::robot::RobotModel;
use anyhow::{bail, Context, Result};

/// How far outside the image (in image sizes) a `projected_location` may lie. Further out,
/// a point sits within a fraction of a degree of the image plane: no pose fits it, and such
/// a number is a sign of a wrong field or unit (e.g. 1e30), not of an arm out of view.
pub const MAX_OUTSIDE_IMAGE_SIZES: f64 = 100.0;

/// Which model points a run may use (e.g. only the metric/DREAM ones).
pub fn point_mask(robot: &RobotModel, spec: &str) -> Result<Vec<bool>> {
    let n = robot.keypoints.len();
    match spec {
        "all" => Ok(vec![true; n]),
        "metric" => Ok((0..n).map(|i| robot.keypoints.metric.contains(&i)).collect()),
        list => {
            let mut m = vec![false; n];
            for name in list.split(',').map(str::trim).filter(|s| !s.is_empty()) {
                match robot.keypoints.find(name) {
                    Some(i) => m[i] = true,
                    None => bail!("--keypoints: {name:?} is not a keypoint of the robot; expected all, metric, or names from robot.json"),
                }
            }
            Ok(m)
        }
    }
}

/// The frame's `sim_state.joints` in the robot's DOF order.
pub fn frame_joints(robot: &RobotModel, frame: &DreamFrame, path: &std::path::Path) -> Result<Vec<f64>> {
    robot
        .chain
        .dof_names()
        .iter()
        .map(|n| frame.joint(n).with_context(|| format!("{}: sim_state.joints: {n:?} is missing", path.display())))
        .collect()
}

/// Each model point's `projected_location` in `frame`, under whichever of its names the
/// frame has (None where it has none).
pub fn frame_uv(robot: &RobotModel, frame: &DreamFrame) -> Vec<Option<glam::DVec2>> {
    robot.keypoints.points.iter().map(|p| p.names.iter().find_map(|name| frame.keypoint(name).and_then(|k| k.projected_location))).collect()
}

pub fn frame_input(robot: &RobotModel, intrinsics: &Intrinsics, frame: &DreamFrame, use_point: &[bool], id: u64) -> Result<FrameInput> {
    let uv = frame_uv(robot, frame).into_iter().zip(use_point).map(|(p, &use_it)| p.filter(|_| use_it)).collect::<Vec<_>>();
    // the second guesses, where the frame has any (`detect --write-dream`)
    let mut alt: Vec<Option<glam::DVec2>> = robot
        .keypoints
        .points
        .iter()
        .zip(&uv)
        .map(|(p, seen)| seen.and(p.names.iter().find_map(|name| frame.keypoint(name).and_then(|k| k.second_projected_location))))
        .collect();
    if alt.iter().all(Option::is_none) {
        alt.clear();
    }
    // the detector's confidences, where the frame has any (`detect --write-dream`); a point
    // without one counts as sure
    let given: Vec<Option<f64>> = robot.keypoints.points.iter().map(|p| p.names.iter().find_map(|name| frame.keypoint(name).and_then(|k| k.confidence))).collect();
    let confidence: Vec<f32> = if given.iter().all(Option::is_none) { Vec::new() } else { given.iter().map(|c| c.map_or(1.0, |c| c as f32)).collect() };
    check_in_reach(intrinsics, frame, robot, use_point)?;
    if uv.iter().flatten().count() == 0 {
        let names: Vec<&str> = robot.keypoints.points.iter().map(|p| p.names[0].as_str()).collect();
        bail!("objects[0].keypoints: none of the model's keypoints {names:?} has a projected_location");
    }
    Ok(FrameInput { alt, confidence, intrinsics: *intrinsics, uv, id, joints: None })
}

/// Whether pixel `p` lies more than [`MAX_OUTSIDE_IMAGE_SIZES`] image sizes outside the image.
pub fn out_of_reach(k: &Intrinsics, p: glam::DVec2) -> bool {
    let reach = MAX_OUTSIDE_IMAGE_SIZES * k.width.max(k.height) as f64;
    let (w, h) = (k.width as f64, k.height as f64);
    p.x < -reach || p.x > w + reach || p.y < -reach || p.y > h + reach
}

/// Every used keypoint's `projected_location` lies within [`MAX_OUTSIDE_IMAGE_SIZES`] image
/// sizes of the image; errors name the keypoint's field.
fn check_in_reach(k: &Intrinsics, frame: &DreamFrame, robot: &RobotModel, use_point: &[bool]) -> Result<()> {
    for (i, kp) in frame.keypoints.iter().enumerate() {
        let Some(p) = kp.projected_location else { continue };
        let used = robot.keypoints.find(&kp.name).is_some_and(|m| use_point.get(m).copied().unwrap_or(false));
        if used && out_of_reach(k, p) {
            bail!(
                "objects[0].keypoints[{i}].projected_location: [{}, {}] ({:?}) lies more than {MAX_OUTSIDE_IMAGE_SIZES} image sizes outside the {}x{} image; expected pixel coordinates",
                p.x, p.y, kp.name, k.width, k.height
            );
        }
    }
    Ok(())
}
