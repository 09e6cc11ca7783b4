//! The segmentation stage against the truth of a DREAM folder: each frame's mask IoU with
//! its rendered `NNNNNN.mask.png` (a render's, or a real frame's drawn from its joints and
//! calibration by `robokeygen label --masks`), and whether the crop the mask places holds
//! the whole arm (its true mask, within the image) and every true keypoint in the image.

use super::{region::iou, ArmMask};
use crate::data::dream::{image_path, read_frame, scan_dataset, LengthUnit};
use crate::detect::crop::CropBox;
use crate::robot::RobotModel;
use anyhow::{Context, Result};
use serde::Serialize;
use std::path::Path;

/// A crop holds the arm when at least this share of its true mask's pixels lie inside.
pub const CONTAINS_SHARE: f64 = 0.99;

/// One frame's figures (a line of `segment --out`).
#[derive(Debug, Clone, Serialize)]
pub struct FrameMask {
    pub frame: String,
    pub ok: bool,
    /// None where the frame has no mask file.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub iou: Option<f64>,
    /// [left, top, side] in image edge coordinates; None where the mask found no arm.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub crop: Option<[f64; 3]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub crop_holds_arm: Option<bool>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub crop_holds_keypoints: Option<bool>,
    /// The crop's side over that of the crop the true mask places (1: as tight as the
    /// truth; a crop that holds the arm by covering the frame scores high here).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub side_ratio: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct MaskEval {
    pub frames: usize,
    pub failed: usize,
    /// Frames with a truth mask, and their IoU's mean and median.
    pub iou_frames: usize,
    pub mean_iou: f64,
    pub median_iou: f64,
    /// Shares (percent) of answered frames whose crop holds the arm / every keypoint in
    /// the image; a frame where no arm was found counts as holding neither.
    pub holds_arm_pct: f64,
    pub holds_keypoints_pct: f64,
    /// Answered frames where the mask found no arm.
    pub no_arm: usize,
    /// Median of the frames' [`FrameMask::side_ratio`].
    pub median_side_ratio: f64,
    #[serde(skip)]
    pub per_frame: Vec<FrameMask>,
}

fn inside(bx: &CropBox, u: f64, v: f64) -> bool {
    let (eu, ev) = (u + 0.5, v + 0.5);
    eu >= bx.left && eu <= bx.left + bx.side && ev >= bx.top && ev <= bx.top + bx.side
}

/// What gives a frame's mask (a [`super::Segmenter`], or a detector's own mask map), and
/// the crop margin over the mask's bounds.
pub struct Masker<'a> {
    pub mask: &'a dyn Fn(&image::RgbImage) -> Result<ArmMask>,
    pub margin: f64,
    /// Write each frame's mask here as `NAME.mask.png` (255 the arm), folders as the set's.
    pub write_to: Option<&'a Path>,
}

fn frame_mask(robot: &RobotModel, seg: &Masker, frame_file: &Path, img: &Path, units: LengthUnit, name: &str) -> Result<FrameMask> {
    let rgb = crate::util::read_rgb(img)?;
    let m = (seg.mask)(&rgb)?;
    let crop = m.crop(seg.margin);
    let predicted = m.image_mask();
    if let Some(dir) = seg.write_to {
        let file = dir.join(format!("{name}.mask.png"));
        if let Some(parent) = file.parent() {
            std::fs::create_dir_all(parent).with_context(|| format!("{}: cannot create", parent.display()))?;
        }
        let img = image::GrayImage::from_raw(rgb.width(), rgb.height(), predicted.iter().map(|&v| if v { 255 } else { 0 }).collect()).context("mask size")?;
        let mut bytes = std::io::Cursor::new(Vec::new());
        img.write_to(&mut bytes, image::ImageFormat::Png).context("cannot encode the mask PNG")?;
        crate::util::write_atomic(&file, &bytes.into_inner())?;
    }
    let mask_path = frame_file.with_extension("mask.png");
    let (w, h) = (rgb.width(), rgb.height());
    let truth = if mask_path.is_file() {
        let t = image::open(&mask_path).with_context(|| format!("{}: cannot read the mask", mask_path.display()))?.to_luma16();
        if t.dimensions() != (w, h) {
            anyhow::bail!("{}: mask {}x{}, image {w}x{h}: expected the same size", mask_path.display(), t.width(), t.height());
        }
        Some(t.into_raw().into_iter().map(|v| v > 0).collect::<Vec<bool>>())
    } else {
        None
    };
    let iou = truth.as_ref().map(|t| iou(&predicted, t));
    let true_crop = truth.as_ref().and_then(|t| {
        let on: Vec<glam::DVec2> = t.iter().enumerate().filter(|(_, &v)| v).map(|(i, _)| glam::DVec2::new((i as u32 % w) as f64, (i as u32 / w) as f64)).collect();
        let (lo, hi) = on.iter().fold((glam::DVec2::splat(f64::INFINITY), glam::DVec2::splat(f64::NEG_INFINITY)), |(lo, hi), p| (lo.min(*p), hi.max(*p)));
        CropBox::around(&[lo, hi], seg.margin)
    });
    let side_ratio = crop.zip(true_crop).map(|(c, t)| c.side / t.side);
    let holds_arm = truth.as_ref().map(|t| {
        let total = t.iter().filter(|&&v| v).count();
        let held = crop.map_or(0, |bx| t.iter().enumerate().filter(|(i, &v)| v && inside(&bx, (*i as u32 % w) as f64, (*i as u32 / w) as f64)).count());
        total == 0 || held as f64 >= CONTAINS_SHARE * total as f64
    });
    let frame = read_frame(frame_file, units)?;
    let in_image: Vec<_> = crate::lift::input::frame_uv(robot, &frame).into_iter().flatten().filter(|p| p.x >= 0.0 && p.y >= 0.0 && p.x < w as f64 && p.y < h as f64).collect();
    let holds_keypoints = (!in_image.is_empty()).then(|| crop.is_some_and(|bx| in_image.iter().all(|p| inside(&bx, p.x, p.y))));
    Ok(FrameMask { frame: name.into(), ok: true, iou, crop: crop.map(|b| [b.left, b.top, b.side]), crop_holds_arm: holds_arm, crop_holds_keypoints: holds_keypoints, side_ratio, error: None })
}

/// Every frame of `dataset`; a frame that fails is recorded and the run goes on.
pub fn evaluate_masks(robot: &RobotModel, seg: &Masker, dataset: &Path, units: LengthUnit, mut progress: impl FnMut()) -> Result<MaskEval> {
    let ds = scan_dataset(dataset)?;
    let mut per_frame = Vec::with_capacity(ds.len());
    for (_, fr) in ds.frames() {
        let r = image_path(fr).with_context(|| format!("{}: no image beside the frame (NNNNNN.rgb.jpg, .png)", fr.path.display())).and_then(|img| frame_mask(robot, seg, &fr.path, &img, units, &fr.name));
        per_frame.push(r.unwrap_or_else(|e| FrameMask { frame: fr.name.clone(), ok: false, iou: None, crop: None, crop_holds_arm: None, crop_holds_keypoints: None, side_ratio: None, error: Some(format!("{e:#}")) }));
        progress();
    }
    Ok(summarise(per_frame))
}

pub fn summarise(per_frame: Vec<FrameMask>) -> MaskEval {
    let ok: Vec<&FrameMask> = per_frame.iter().filter(|f| f.ok).collect();
    let mut ious: Vec<f64> = ok.iter().filter_map(|f| f.iou).collect();
    ious.sort_by(|a, b| a.total_cmp(b));
    let pct = |v: Vec<bool>| if v.is_empty() { f64::NAN } else { 100.0 * v.iter().filter(|&&b| b).count() as f64 / v.len() as f64 };
    MaskEval {
        frames: per_frame.len(),
        failed: per_frame.len() - ok.len(),
        iou_frames: ious.len(),
        mean_iou: if ious.is_empty() { f64::NAN } else { ious.iter().sum::<f64>() / ious.len() as f64 },
        median_iou: crate::util::median_sorted(&ious),
        holds_arm_pct: pct(ok.iter().filter_map(|f| f.crop_holds_arm).collect()),
        holds_keypoints_pct: pct(ok.iter().filter_map(|f| f.crop_holds_keypoints).collect()),
        no_arm: ok.iter().filter(|f| f.crop.is_none()).count(),
        median_side_ratio: {
            let mut r: Vec<f64> = ok.iter().filter_map(|f| f.side_ratio).collect();
            r.sort_by(|a, b| a.total_cmp(b));
            crate::util::median_sorted(&r)
        },
        per_frame,
    }
}
