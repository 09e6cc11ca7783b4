//! The oracle floor: the refinement solver started from the ground-truth pose and joints,
//! on the same 2D keypoints. Its ADD is the accuracy the 2D noise leaves to any method
//! that minimises reprojection error; every results table shows it beside our rows.

use crate::lift::{frame_input, frame_joints, LiftOptions};
use crate::data::dream::{read_frame, scan_dataset, LengthUnit};
use crate::fit::{refine, RefineConfig};
use crate::robot::RobotModel;
use anyhow::{Context, Result};
use std::path::Path;

/// Per-frame ADD (metres; +inf where the frame cannot be refined) in dataset order; a frame
/// that cannot be read or lacks its ground truth (pose, joints, metric locations) is an error.
pub fn oracle_floor(robot: &RobotModel, dataset: &Path, units: LengthUnit, mask: &[bool], cfg: &RefineConfig) -> Result<Vec<(String, f64)>> {
    let ds = scan_dataset(dataset)?;
    let mut out = Vec::with_capacity(ds.len());
    for (seq, fr) in ds.frames() {
        // A frame that cannot be read, or lacks the ground truth the oracle starts from, is
        // bad input (an error naming the file and field); one the solver cannot refine is a miss.
        let frame = read_frame(&fr.path, units)?;
        let pose = frame.pose().with_context(|| format!("{}: objects[0]: the oracle needs location and quaternion_xyzw", fr.path.display()))?;
        let q = frame_joints(robot, &frame, &fr.path)?;
        let gt = robot
            .keypoints
            .metric_names
            .iter()
            .map(|n| frame.keypoint(n).and_then(|k| k.location).with_context(|| format!("{}: objects[0].keypoints: {n:?} has no location; expected every metric keypoint's ground truth", fr.path.display())))
            .collect::<Result<Vec<_>>>()?;
        let add = (|| -> Result<f64> {
            let input = frame_input(robot, &seq.intrinsics, &frame, mask, 0)?;
            // weighted as the lifter's default weighs (the detector's confidences, where the frame has them)
            let weight = LiftOptions::default().point_weights(&input);
            let obs = input.observation(&weight);
            let r = refine(robot, &obs, pose, &q, None, cfg)?;
            Ok(super::add(&robot.metric_points_cam(&r.pose, &r.q), &gt))
        })();
        out.push((fr.name.clone(), add.unwrap_or(f64::INFINITY)));
    }
    Ok(out)
}

/// The oracle floor's ADDs alone, at the lifter's default Huber threshold (what every
/// results table compares with).
pub fn oracle_adds(robot: &RobotModel, dataset: &Path, units: LengthUnit, mask: &[bool]) -> Result<Vec<f64>> {
    oracle_adds_with(robot, dataset, units, mask, &LiftOptions::default().refine_config())
}

/// [`oracle_adds`] with the refinement settings `cfg` (another loss or scale).
pub fn oracle_adds_with(robot: &RobotModel, dataset: &Path, units: LengthUnit, mask: &[bool], cfg: &RefineConfig) -> Result<Vec<f64>> {
    Ok(oracle_floor(robot, dataset, units, mask, cfg)?.into_iter().map(|(_, v)| v).collect())
}
