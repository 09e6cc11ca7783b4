//! Pseudo-labels from a user's own video (`robokeygen adapt`): each frame's joint readings,
//! through the camera pose that `calibrate --static` fitted (or, without joints, the
//! pipeline's own answer for the frames it fitted well), give the frame's keypoints
//! (forward kinematics, then the pinhole) and its mask (the arm drawn at that pose), as a
//! render's frames have them. Two DREAM sets come out, in the shapes the trainers read:
//! square crops for the detector (`crops/`, as `synth --crop 160` writes them) and the whole
//! frames with masks for the segmentation stage (`frames/`). The labels carry the fitted
//! pose's error; the trainers' augmentation does the rest.

use super::dream::{image_path, read_frame, scan_dataset, write_camera_settings, write_frame, LengthUnit};
use super::synth::View;
use super::synth_dream::view_frame;
use crate::detect::crop::crop_image;
use crate::render::dataset::{crop_view, CropSpec};
use crate::render::Renderer;
use crate::robot::RobotModel;
use anyhow::{bail, Context, Result};
use glam::DAffine3;
use rand::SeedableRng;
use std::path::Path;

/// Where each frame's pose and joints come from.
#[derive(Debug, Clone)]
pub enum Labels {
    /// One fixed camera: the base's pose in the camera frame (`calibrate --static`), and
    /// each frame's joint readings.
    Static { pose: DAffine3, joints: super::joint_log::JointSource },
    /// No joint readings: the pipeline's own answers (base pose, joints) for the frames it
    /// fitted well, by frame name; the other frames are not labelled.
    PerFrame(std::collections::HashMap<String, (DAffine3, Vec<f64>)>),
}

/// What to label and how the crops are drawn.
#[derive(Debug, Clone)]
pub struct PseudoSpec {
    pub labels: Labels,
    /// The video's first `frames` frames, in time order (the rest are held out).
    pub frames: usize,
    /// Crop boxes, drawn anew for each variant of each clip.
    pub crop: CropSpec,
    /// Crops of every frame: each variant is one more random box around each clip.
    pub variants: usize,
    /// Consecutive frames that share a box, so that the detector's prior channel can come
    /// from the previous frame as it does online.
    pub clip: usize,
    pub seed: u64,
}

/// What was written.
#[derive(Debug, Default)]
pub struct PseudoReport {
    /// The labelled frames' names, in time order.
    pub frames: Vec<String>,
    pub crops: usize,
    /// Frames left out, with the reason.
    pub failed: Vec<(String, String)>,
}

/// One labelled frame of the video.
struct Labelled {
    name: String,
    view: View,
    rgb: image::RgbImage,
}

/// Writes `out/frames/` and `out/crops/cVVV-NNNN/` from the first `spec.frames` frames of
/// the video `video` (a DREAM folder whose frames hold `sim_state` joints). A frame that
/// cannot be read is recorded and left out.
pub fn write_pseudo_sets(robot: &RobotModel, renderer: &Renderer, video: &Path, spec: &PseudoSpec, out: &Path) -> Result<PseudoReport> {
    if spec.clip == 0 || spec.variants == 0 {
        bail!("pseudo-labels: clip length and variants must be at least 1");
    }
    let ds = scan_dataset(video)?;
    let mut report = PseudoReport::default();
    let mut labelled = Vec::new();
    for (seq, fr) in ds.frames().take(spec.frames) {
        match label(robot, seq.intrinsics, fr, spec) {
            Ok(l) => labelled.push(l),
            Err(e) => report.failed.push((fr.name.clone(), format!("{e:#}"))),
        }
    }
    if labelled.is_empty() {
        bail!("{}: no frame of the first {} could be labelled", video.display(), spec.frames);
    }
    let frames_dir = out.join("frames");
    std::fs::create_dir_all(&frames_dir).with_context(|| format!("{}: cannot create", frames_dir.display()))?;
    write_camera_settings(&frames_dir.join("_camera_settings.json"), &labelled[0].view.intrinsics, "pseudo-labelled frames")?;
    for l in &labelled {
        write_view(robot, renderer, &l.view, &l.rgb, &frames_dir.join(&l.name))?;
        report.frames.push(l.name.clone());
    }
    let mut rng = rand::rngs::StdRng::seed_from_u64(spec.seed);
    let s = spec.crop.size;
    for v in 0..spec.variants {
        for (c, clip) in labelled.chunks(spec.clip).enumerate() {
            let points: Vec<glam::DVec2> = clip.iter().flat_map(|l| l.view.uv.iter().copied()).collect();
            let bx = spec.crop.draw_box(&points, &mut rng)?;
            let dir = out.join("crops").join(format!("c{v:03}-{c:04}"));
            std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))?;
            let k = bx.intrinsics(&clip[0].view.intrinsics, s);
            write_camera_settings(&dir.join("_camera_settings.json"), &k, "pseudo-labelled crops")?;
            for (i, l) in clip.iter().enumerate() {
                let view = crop_view(&bx, l.view.clone(), s);
                let rgb = crop_image(&l.rgb, &bx, s);
                write_view(robot, renderer, &view, &rgb, &dir.join(format!("{i:06}")))?;
                report.crops += 1;
            }
        }
    }
    Ok(report)
}

/// A frame's keypoints and model points at `pose` and its joints, and its image.
fn label(robot: &RobotModel, intrinsics: crate::camera::Intrinsics, fr: &super::dream::FrameRef, spec: &PseudoSpec) -> Result<Labelled> {
    let (pose, q) = match &spec.labels {
        Labels::Static { pose, joints } => (*pose, joints.joints(robot, &read_frame(&fr.path, LengthUnit::M)?, &fr.path)?),
        Labels::PerFrame(answers) => answers.get(&fr.name).cloned().with_context(|| format!("{}: not labelled: the pipeline's answer for it was not kept", fr.path.display()))?,
    };
    let points_cam = robot.model_points_cam(&pose, &q);
    let uv = points_cam.iter().map(|&p| intrinsics.project(p)).collect();
    let img = image_path(fr).with_context(|| format!("{}: no image beside the frame", fr.path.display()))?;
    let rgb = crate::util::read_rgb(&img)?;
    if rgb.dimensions() != (intrinsics.width, intrinsics.height) {
        bail!("{}: {}x{} image; the camera settings say {}x{}", img.display(), rgb.width(), rgb.height(), intrinsics.width, intrinsics.height);
    }
    Ok(Labelled { name: fr.name.replace('/', "_"), view: View { q, t_cam_base: pose, intrinsics, points_cam, uv }, rgb })
}

/// `STEM.json` (the view's keypoints), `STEM.png` and `STEM.mask.png` (the arm drawn at the
/// view), each written atomically.
fn write_view(robot: &RobotModel, renderer: &Renderer, view: &View, rgb: &image::RgbImage, stem: &Path) -> Result<()> {
    let frame = view_frame(robot, view, |i| (view.uv[i], None));
    write_frame(&stem.with_extension("json"), &frame)?;
    crate::util::write_png(&stem.with_extension("png"), rgb)?;
    super::label::write_mask(renderer, view, &stem.with_extension("json"))
}
