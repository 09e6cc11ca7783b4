//! From a DREAM frame to a [`FrameInput`]: each model point takes the `projected_location`
//! of whichever of its names the frame carries.

use super::FrameInput;
use crate::camera::Intrinsics;
use crate::data::dream::DreamFrame;
use crate::robot::RobotModel;
use anyhow::{bail, Context, Result};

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

pub fn frame_input(robot: &RobotModel, intrinsics: &Intrinsics, frame: &DreamFrame, use_point: &[bool], id: u64) -> Result<FrameInput> {
    let uv = robot
        .keypoints
        .points
        .iter()
        .zip(use_point)
        .map(|(p, &use_it)| {
            if !use_it {
                return None;
            }
            p.names.iter().find_map(|name| frame.keypoint(name).and_then(|k| k.projected_location))
        })
        .collect::<Vec<_>>();
    if uv.iter().flatten().count() == 0 {
        let names: Vec<&str> = robot.keypoints.points.iter().map(|p| p.names[0].as_str()).collect();
        bail!("objects[0].keypoints: none of the model's keypoints {names:?} has a projected_location");
    }
    Ok(FrameInput { intrinsics: *intrinsics, uv, id, joints: None })
}
