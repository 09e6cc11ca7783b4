//! 2D keypoint metrics: pixel error per keypoint (median, mean) and PCK at 2, 5 and 10 px,
//! all in pixels per 640 px of image width (an error of e px on a W px wide image counts
//! as e 640 / W), and misses (keypoints of failed frames or absent from a line; they count
//! as beyond every threshold).

use crate::data::dream::{read_frame, scan_dataset, LengthUnit};
use crate::data::keypoints2d::read_keypoint_lines;
use crate::robot::RobotModel;
use anyhow::{bail, Result};
use serde::Serialize;
use std::collections::HashMap;
use std::path::Path;

/// PCK thresholds, pixels per 640 px of width.
pub const PCK_PX: [f64; 3] = [2.0, 5.0, 10.0];

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Eval2dRow {
    pub name: String,
    /// Errors counted (answered keypoints).
    pub n: usize,
    pub median_px: f64,
    pub mean_px: f64,
    /// Percent of all keypoints (misses included) within 2, 5, 10 px.
    pub pck: [f64; 3],
    pub misses: usize,
    /// Mean signed error (u, v), pixels per 640, over the answers within [`INLIER_PX`]:
    /// a detector's bias, which the far-off answers would swamp. NaN where not measured.
    pub bias_px: [f64; 2],
}

impl Eval2dRow {
    /// From errors (px per 640) and a miss count.
    pub fn from_errors(name: &str, errs: &mut [f64], misses: usize) -> Eval2dRow {
        errs.sort_by(|a, b| a.total_cmp(b));
        let n = errs.len();
        let total = (n + misses).max(1) as f64;
        let median = crate::util::median_sorted(errs);
        let mean = if n == 0 { f64::NAN } else { errs.iter().sum::<f64>() / n as f64 };
        let pck = PCK_PX.map(|t| 100.0 * errs.iter().filter(|&&e| e <= t).count() as f64 / total);
        Eval2dRow { name: name.into(), n, median_px: median, mean_px: mean, pck, misses, bias_px: [f64::NAN; 2] }
    }

    /// With the bias of the near answers' signed errors (u, v) per 640.
    pub fn with_bias(mut self, signed: &[(f64, f64)]) -> Eval2dRow {
        let n = signed.len().max(1) as f64;
        if !signed.is_empty() {
            self.bias_px = [signed.iter().map(|d| d.0).sum::<f64>() / n, signed.iter().map(|d| d.1).sum::<f64>() / n];
        }
        self
    }

    /// Percent of all keypoints (misses included) beyond [`INLIER_PX`].
    pub fn beyond_pct(&self) -> f64 {
        100.0 - self.pck[2]
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Eval2d {
    pub frames: usize,
    pub failed_frames: usize,
    /// All keypoints together.
    pub all: Eval2dRow,
    /// Keypoints the frame marks visible (not occluded), where it says.
    pub visible: Eval2dRow,
    pub per_keypoint: Vec<Eval2dRow>,
    /// Per frame, the least-squares scale of the detected keypoints about their centroid
    /// against the true ones ([`skeleton_scale`]): 25th, 50th and 75th percentiles over the
    /// frames with at least 3 answers. Below 1, the skeleton is seen too small, and a pose
    /// fitted to it is placed too far.
    pub skeleton_scale: [f64; 3],
    /// The same over each frame's keypoints within [`INLIER_PX`] of the truth: a scale
    /// off 1 here is a bias of the whole skeleton, where `skeleton_scale` alone cannot tell
    /// it from a few far-off points.
    pub inlier_scale: [f64; 3],
    /// The answered keypoints split by the detector's confidence ([`CONFIDENCE_BANDS`]):
    /// how far the error grows as the confidence falls (what the fits' confidence weights
    /// rest on). Misses are not in these rows.
    pub by_confidence: Vec<Eval2dRow>,
    /// Per keypoint with a look-alike (`robot.json`'s `twin`): how many of its answers are
    /// far off (beyond [`INLIER_PX`]), and how many of those lie within [`INLIER_PX`] of
    /// the look-alike's true projection instead (frames with a ground-truth pose and
    /// joints). A detector that confuses the two puts its far-off answers there.
    pub at_twin: Vec<TwinCount>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TwinCount {
    pub name: String,
    pub far: usize,
    pub at_twin: usize,
}

/// Lower edges of the confidence bands of [`Eval2d::by_confidence`]; the last runs to 1.
pub const CONFIDENCE_BANDS: [f64; 5] = [0.0, 0.2, 0.3, 0.5, 0.7];

/// Error limit of the keypoints [`Eval2d::inlier_scale`] counts, pixels per 640 px of width.
pub const INLIER_PX: f64 = 10.0;

/// The s that best maps the true points about their centroid onto the detected ones about
/// theirs, `sum (d - d̄) . (g - ḡ) / sum |g - ḡ|²`; None under 3 points or for a degenerate
/// truth.
pub fn skeleton_scale(pairs: &[(glam::DVec2, glam::DVec2)]) -> Option<f64> {
    if pairs.len() < 3 {
        return None;
    }
    let n = pairs.len() as f64;
    let dc = pairs.iter().map(|p| p.0).sum::<glam::DVec2>() / n;
    let gc = pairs.iter().map(|p| p.1).sum::<glam::DVec2>() / n;
    let num: f64 = pairs.iter().map(|(d, g)| (*d - dc).dot(*g - gc)).sum();
    let den: f64 = pairs.iter().map(|(_, g)| (*g - gc).length_squared()).sum();
    (den > 1e-12).then(|| num / den)
}

/// Compares a keypoint file with a DREAM folder's `projected_location`s (by frame name).
/// Every frame of the folder counts: one without a line is a miss of all its keypoints.
pub fn evaluate_2d(robot: &RobotModel, dataset: &Path, lines_path: &Path, unit: LengthUnit) -> Result<Eval2d> {
    let ds = scan_dataset(dataset)?;
    let lines = read_keypoint_lines(lines_path)?;
    let by_frame: HashMap<&str, usize> = lines.iter().enumerate().map(|(i, l)| (l.frame.as_str(), i)).collect();
    let k = robot.keypoints.len();
    let (mut per, mut misses) = (vec![Vec::new(); k], vec![0usize; k]);
    let mut signed: Vec<Vec<(f64, f64)>> = vec![Vec::new(); k];
    let (mut all_vis, mut miss_vis) = (Vec::new(), 0usize);
    let mut failed = 0;
    let mut matched = 0;
    let (mut scales, mut inlier_scales) = (Vec::new(), Vec::new());
    let mut banded = vec![Vec::new(); CONFIDENCE_BANDS.len()];
    let any_twin = robot.keypoints.points.iter().any(|p| p.twin.is_some());
    let mut twins: Vec<TwinCount> = robot.keypoints.points.iter().map(|p| TwinCount { name: p.names[0].clone(), far: 0, at_twin: 0 }).collect();
    for (seq, fr) in ds.frames() {
        let scale = 640.0 / seq.intrinsics.width as f64;
        let frame = read_frame(&fr.path, unit)?;
        let line = by_frame.get(fr.name.as_str()).map(|&i| &lines[i]);
        matched += line.is_some() as usize;
        let ok_line = line.filter(|l| l.ok);
        if ok_line.is_none() {
            failed += 1;
        }
        let (mut pairs, mut inliers) = (Vec::new(), Vec::new());
        // the true robot, where the frame has it: where each look-alike projects
        let truth = any_twin.then(|| frame.pose().zip(crate::lift::frame_joints(robot, &frame, &fr.path).ok()).map(|(pose, q)| (pose, robot.chain.fk(&q)))).flatten();
        for (j, p) in robot.keypoints.points.iter().enumerate() {
            let gt = p.names.iter().find_map(|n| frame.keypoint(n));
            let Some(gt_kp) = gt else { continue };
            let Some(gt_uv) = gt_kp.projected_location else { continue };
            let pred = ok_line.and_then(|l| p.names.iter().find_map(|n| l.keypoint(n)));
            let visible = gt_kp.visible.unwrap_or(true);
            match pred {
                Some(kp) => {
                    let e = ((kp.uv[0] - gt_uv.x).powi(2) + (kp.uv[1] - gt_uv.y).powi(2)).sqrt() * scale;
                    per[j].push(e);
                    banded[CONFIDENCE_BANDS.iter().rposition(|&lo| kp.confidence >= lo).unwrap_or(0)].push(e);
                    pairs.push((glam::DVec2::new(kp.uv[0], kp.uv[1]), gt_uv));
                    if e <= INLIER_PX {
                        inliers.push(*pairs.last().unwrap());
                        signed[j].push(((kp.uv[0] - gt_uv.x) * scale, (kp.uv[1] - gt_uv.y) * scale));
                    } else if let (Some(t), Some((pose, links))) = (p.twin, &truth) {
                        let pc = pose.transform_point3(links[p.link].transform_point3(t));
                        let tw = seq.intrinsics.project(pc);
                        twins[j].far += 1;
                        twins[j].at_twin += (pc.z > 0.0 && ((kp.uv[0] - tw.x).powi(2) + (kp.uv[1] - tw.y).powi(2)).sqrt() * scale <= INLIER_PX) as usize;
                    }
                    if visible {
                        all_vis.push(e);
                    }
                }
                None => {
                    misses[j] += 1;
                    miss_vis += visible as usize;
                }
            }
        }
        scales.extend(skeleton_scale(&pairs));
        inlier_scales.extend(skeleton_scale(&inliers));
    }
    if ds.is_empty() {
        bail!("{}: no frames", dataset.display());
    }
    if matched == 0 {
        bail!("{}: no line names a frame of {} (frame names look like {:?})", lines_path.display(), dataset.display(), ds.frames().next().map(|(_, f)| f.name.clone()).unwrap_or_default());
    }
    let mut everything: Vec<f64> = per.iter().flatten().copied().collect();
    let all = Eval2dRow::from_errors("all", &mut everything, misses.iter().sum()).with_bias(&signed.concat());
    let visible = Eval2dRow::from_errors("visible", &mut all_vis, miss_vis);
    let per_keypoint = robot.keypoints.points.iter().zip(per.iter_mut().zip(&misses)).zip(&signed).map(|((p, (e, m)), sg)| Eval2dRow::from_errors(&p.names[0], e, *m).with_bias(sg)).collect();
    let skeleton_scale = super::quantiles(scales, [0.25, 0.5, 0.75]);
    let inlier_scale = super::quantiles(inlier_scales, [0.25, 0.5, 0.75]);
    let by_confidence = banded
        .iter_mut()
        .enumerate()
        .map(|(b, e)| {
            let hi = CONFIDENCE_BANDS.get(b + 1).map_or("1".to_string(), |h| format!("{h}"));
            Eval2dRow::from_errors(&format!("confidence {} - {hi}", CONFIDENCE_BANDS[b]), e, 0)
        })
        .collect();
    let at_twin = twins.into_iter().zip(&robot.keypoints.points).filter(|(_, p)| p.twin.is_some()).map(|(t, _)| t).collect();
    Ok(Eval2d { frames: ds.len(), failed_frames: failed, all, visible, per_keypoint, skeleton_scale, inlier_scale, by_confidence, at_twin })
}

impl Eval2d {
    /// A Markdown table: one row per keypoint, then visible and all, then one per confidence band.
    pub fn markdown(&self) -> String {
        let mut s = format!("| keypoint | n | median px | mean px | PCK@2 | PCK@5 | PCK@10 | beyond {INLIER_PX} px % | mean signed u, v within {INLIER_PX} px | misses |\n|---|---|---|---|---|---|---|---|---|---|\n");
        for r in self.per_keypoint.iter().chain([&self.visible, &self.all]).chain(&self.by_confidence) {
            let bias = if r.bias_px[0].is_finite() { format!("{:+.2}, {:+.2}", r.bias_px[0], r.bias_px[1]) } else { "-".into() };
            s += &format!("| {} | {} | {:.2} | {:.2} | {:.1} | {:.1} | {:.1} | {:.1} | {bias} | {} |\n", r.name, r.n, r.median_px, r.mean_px, r.pck[0], r.pck[1], r.pck[2], r.beyond_pct(), r.misses);
        }
        let q = self.skeleton_scale;
        s += &format!("\nskeleton scale, detected / true: median {:.4}, quartiles {:.4} - {:.4}\n", q[1], q[0], q[2]);
        let q = self.inlier_scale;
        s += &format!("the same over keypoints within {INLIER_PX} px: median {:.4}, quartiles {:.4} - {:.4}\n", q[1], q[0], q[2]);
        for t in &self.at_twin {
            s += &format!("{}: {} answers beyond {INLIER_PX} px, {} of them within {INLIER_PX} px of its look-alike (robot.json's twin)\n", t.name, t.far, t.at_twin);
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn row_counts_misses_against_pck() {
        let mut e = vec![1.0, 3.0, 6.0, 20.0];
        let r = Eval2dRow::from_errors("x", &mut e, 1);
        assert_eq!(r.median_px, 4.5);
        assert_eq!(r.pck, [20.0, 40.0, 60.0]);
        assert_eq!(r.misses, 1);
        assert_eq!(r.beyond_pct(), 40.0);
        assert!(r.bias_px.iter().all(|b| b.is_nan()), "no bias without signed errors");
        let b = r.with_bias(&[(1.0, -2.0), (2.0, 0.0), (-0.0, -1.0)]);
        assert_eq!(b.bias_px, [1.0, -1.0]);
    }

    #[test]
    fn skeleton_scale_of_a_shrunk_shifted_copy() {
        use glam::DVec2;
        let g = [DVec2::new(0.0, 0.0), DVec2::new(10.0, 0.0), DVec2::new(0.0, 20.0), DVec2::new(7.0, 3.0)];
        let pairs: Vec<_> = g.iter().map(|&p| (p * 0.9 + DVec2::new(5.0, -2.0), p)).collect();
        assert!((skeleton_scale(&pairs).unwrap() - 0.9).abs() < 1e-12);
        assert_eq!(skeleton_scale(&pairs[..2]), None);
        assert_eq!(skeleton_scale(&[(g[0], g[0]); 3]), None);
    }
}
