//! Ground truth from joint readings: a DREAM folder whose frames hold the base pose
//! (`objects[0]` `location` + `quaternion_xyzw`) and the joints (`sim_state`) but no
//! keypoints, as a real video with encoder readings and one camera calibration comes, gets
//! every model point's `location` and `projected_location` by forward kinematics, as a
//! render's frames have them, so that `eval` and `eval-2d` score against it. The answer
//! carries the calibration's own error.

use super::dream::{read_frame, scan_dataset, write_frame, LengthUnit};
use super::synth::View;
use super::synth_dream::view_frame;
use crate::robot::RobotModel;
use anyhow::{Context, Result};
use std::path::Path;

/// What a labelling run did.
#[derive(Debug, Default)]
pub struct LabelStats {
    pub frames: usize,
    /// Frames left as they were, with the reason (frame name, error).
    pub failed: Vec<(String, String)>,
    /// Labelled frames with at least one model point outside the image or behind the camera.
    pub cut: usize,
}

/// Labels every frame of the DREAM folder `root` in place (each file written atomically);
/// a frame that cannot be labelled is recorded and the run goes on.
/// With `masks`, each labelled frame also gets `NNNNNN.mask.png`, the arm drawn at its pose
/// and joints (link index + 1 per pixel, 0 elsewhere, as renders have it): the truth the
/// segmentation stage is scored against on real frames.
pub fn label_dataset(robot: &RobotModel, root: &Path, unit: LengthUnit, masks: Option<&crate::render::Renderer>) -> Result<LabelStats> {
    let ds = scan_dataset(root)?;
    let mut st = LabelStats::default();
    for (seq, fr) in ds.frames() {
        st.frames += 1;
        let labelled = label_frame(robot, seq.intrinsics, &fr.path, unit).and_then(|(cut, view)| {
            if let Some(r) = masks {
                write_mask(r, &view, &fr.path)?;
            }
            Ok(cut)
        });
        match labelled {
            Ok(cut) => st.cut += cut as usize,
            Err(e) => st.failed.push((fr.name.clone(), format!("{e:#}"))),
        }
    }
    Ok(st)
}

/// Renders the labelled view's arm and writes its mask beside the frame file (atomically).
pub(crate) fn write_mask(r: &crate::render::Renderer, view: &View, path: &Path) -> Result<()> {
    let scene = crate::render::Scene::new(view.intrinsics, view.t_cam_base, view.q.clone());
    let rendered = r.render(&scene).with_context(|| format!("{}: cannot render the mask", path.display()))?;
    crate::util::write_atomic(&path.with_extension("mask.png"), &crate::render::dataset::encode_mask(&rendered)?)
}

/// One frame: true when some model point falls outside the image, and the view it was
/// labelled from.
fn label_frame(robot: &RobotModel, intrinsics: crate::camera::Intrinsics, path: &Path, unit: LengthUnit) -> Result<(bool, View)> {
    let frame = read_frame(path, unit)?;
    let pose = frame.pose().with_context(|| format!("{}: objects[0]: expected both location and quaternion_xyzw (the base pose in the camera frame)", path.display()))?;
    let q = crate::lift::frame_joints(robot, &frame, path)?;
    let points_cam = robot.model_points_cam(&pose, &q);
    let uv: Vec<_> = points_cam.iter().map(|&p| intrinsics.project(p)).collect();
    let inside = |i: usize| points_cam[i].z > 0.0 && (0.0..intrinsics.width as f64).contains(&uv[i].x) && (0.0..intrinsics.height as f64).contains(&uv[i].y);
    let cut = (0..uv.len()).any(|i| !inside(i));
    let view = View { q, t_cam_base: pose, intrinsics, points_cam, uv };
    let labelled = view_frame(robot, &view, |i| (view.uv[i], None));
    write_frame(path, &super::dream::DreamFrame { class: frame.class, extra: frame.extra, ..labelled })?;
    Ok((cut, view))
}
