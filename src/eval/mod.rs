//! Metrics, as DREAM computes them (and RoboPose and RoboKeyGen report them):
//! ADD per frame, AUC of the ADD curve up to 0.1 m (x100), median and mean ADD.

pub mod keypoints2d;
pub mod lift_stages;
pub mod oracle;
pub mod sight;
pub mod spread;

use crate::data::dream::{read_frame, scan_dataset, LengthUnit};
use crate::data::preds::read_predictions;
use anyhow::{bail, Context, Result};
use glam::DVec3;
use std::collections::HashMap;
use std::path::Path;

/// The AUC's upper threshold, metres.
pub const AUC_MAX: f64 = 0.1;
/// DREAM's threshold step, metres.
pub const AUC_STEP: f64 = 1e-5;

/// The values at fractions `qs` of `values` (nearest rank, so the median of an even count
/// is the upper of the two middle values; NaN for no values).
pub fn quantiles<const N: usize>(mut values: Vec<f64>, qs: [f64; N]) -> [f64; N] {
    values.sort_by(f64::total_cmp);
    qs.map(|q| match values.len() {
        0 => f64::NAN,
        n => values[((n - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize],
    })
}

/// ADD: mean Euclidean distance between corresponding points.
///
/// Panics when the lists differ in length or are empty (a caller's bug, not user input).
pub fn add(pred: &[DVec3], gt: &[DVec3]) -> f64 {
    assert!(!gt.is_empty() && pred.len() == gt.len(), "add: {} predicted points for {} ground-truth points", pred.len(), gt.len());
    pred.iter().zip(gt).map(|(p, g)| (*p - *g).length()).sum::<f64>() / gt.len() as f64
}

/// DREAM's AUC, x100: thresholds `np.arange(0, max, 1e-5)` (so `max` itself is not one),
/// the fraction of all frames with ADD <= threshold at each, `np.trapz(dx = 1e-5) / max`.
/// Misses are +inf (NaN counts as a miss too). Because the last threshold is `max - 1e-5`,
/// a perfect result is 100 * (1 - 1e-5 / max), i.e. 99.99 at 0.1 m, exactly as DREAM's code
/// reports it. No frames, or `max` not > 0: 0.
pub fn auc(adds: &[f64], max: f64) -> f64 {
    if adds.is_empty() || !(max.is_finite() && max > 0.0) {
        return 0.0;
    }
    let mut hits: Vec<f64> = adds.iter().copied().filter(|a| a.is_finite()).collect();
    hits.sort_by(f64::total_cmp);
    // numpy's arange length, and its values start + i * step.
    let n_thr = (max / AUC_STEP).ceil() as usize;
    let (mut j, mut sum, mut first, mut last) = (0usize, 0.0f64, 0.0, 0.0);
    for i in 0..n_thr {
        let t = i as f64 * AUC_STEP;
        while j < hits.len() && hits[j] <= t {
            j += 1;
        }
        let c = j as f64 / adds.len() as f64;
        if i == 0 {
            first = c;
        }
        last = c;
        sum += c;
    }
    // Trapezoid rule with a fixed step: every inner point counts fully, the ends half.
    let trapz = if n_thr < 2 { 0.0 } else { AUC_STEP * (sum - 0.5 * (first + last)) };
    100.0 * trapz / max
}

/// The figures reported for a set of frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summary {
    pub frames: usize,
    /// Frames without an answer (ADD +inf).
    pub misses: usize,
    /// AUC@0.1 m, x100 ([`auc`]).
    pub auc: f64,
    /// Median ADD over all frames, misses counting as +inf (so more than half missed: +inf),
    /// metres. Even counts average the two middle values, as numpy does.
    pub median: f64,
    /// Mean ADD over the answered frames only (NaN when none), metres.
    pub mean: f64,
}

impl Summary {
    /// From per-frame ADDs (metres; +inf or NaN = miss).
    pub fn from_adds(adds: &[f64]) -> Summary {
        let mut all: Vec<f64> = adds.iter().map(|&a| if a.is_finite() { a } else { f64::INFINITY }).collect();
        all.sort_by(f64::total_cmp);
        let answered: Vec<f64> = all.iter().copied().filter(|a| a.is_finite()).collect();
        let n = all.len();
        let median = match n {
            0 => f64::NAN,
            _ if n % 2 == 1 => all[n / 2],
            // inf + x = inf: a miss in the middle makes the median a miss, as in numpy.
            _ => 0.5 * (all[n / 2 - 1] + all[n / 2]),
        };
        let mean = if answered.is_empty() { f64::NAN } else { answered.iter().sum::<f64>() / answered.len() as f64 };
        Summary { frames: n, misses: n - answered.len(), auc: auc(adds, AUC_MAX), median, mean }
    }

    /// `{"frames", "misses", "auc", "median_m", "mean_m"}`; a non-finite median or mean is
    /// null (JSON has no infinity).
    pub fn to_json(&self) -> serde_json::Value {
        let num = |v: f64| if v.is_finite() { serde_json::json!(v) } else { serde_json::Value::Null };
        serde_json::json!({
            "frames": self.frames,
            "misses": self.misses,
            "auc": num(self.auc),
            "auc_max_m": AUC_MAX,
            "median_m": num(self.median),
            "mean_m": num(self.mean),
        })
    }
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let m = |v: f64| if v.is_nan() { "n/a".to_string() } else if v.is_infinite() { "inf (miss)".to_string() } else { format!("{v:.4} m") };
        writeln!(f, "frames      {} ({} missed)", self.frames, self.misses)?;
        writeln!(f, "AUC@0.1 m   {:.2}", self.auc)?;
        writeln!(f, "median ADD  {}", m(self.median))?;
        write!(f, "mean ADD    {} (answered frames)", m(self.mean))
    }
}

/// Scores a prediction file against a DREAM folder. Ground truth: each frame's keypoint
/// `location` for every name in `metric_names` (in `unit`); prediction: the same names in the
/// line's `keypoints`. A frame without a line, or with `ok: false`, is a miss. Returns the
/// summary and every frame's ADD (metres, +inf for a miss) in dataset order.
pub fn evaluate(dataset_root: &Path, preds: &Path, unit: LengthUnit, metric_names: &[String]) -> Result<(Summary, Vec<(String, f64)>)> {
    let frames = matched_points(dataset_root, preds, unit, metric_names)?;
    let adds = frame_adds(&frames);
    let per_frame = frames.into_iter().zip(&adds).map(|((name, _), a)| (name, *a)).collect();
    Ok((Summary::from_adds(&adds), per_frame))
}

/// Camera-to-base distance bands of `eval --bands`, metres: the four working bands
/// (0.8-1.3, 1.3-1.8, 1.8-2.4, 2.4-3.0) with one below and one above.
pub const DISTANCE_BANDS: [f64; 7] = [0.0, 0.8, 1.3, 1.8, 2.4, 3.0, f64::INFINITY];

/// Each frame's distance from the camera to the robot base (the frame's base pose, in
/// `unit`; NaN for a frame without one), in dataset order.
pub fn base_distances(dataset_root: &Path, unit: LengthUnit) -> Result<Vec<f64>> {
    let dataset = scan_dataset(dataset_root)?;
    dataset.frames().map(|(_, fr)| Ok(read_frame(&fr.path, unit)?.location.map_or(f64::NAN, |t| t.length()))).collect()
}

/// The summary of the frames in each non-empty band `[edges[i], edges[i + 1])` of
/// `distances` (frames without a distance are left out).
pub fn band_summaries(adds: &[f64], distances: &[f64], edges: &[f64]) -> Vec<(f64, f64, Summary)> {
    edges
        .windows(2)
        .filter_map(|w| {
            let inside: Vec<f64> = adds.iter().zip(distances).filter(|(_, &d)| d >= w[0] && d < w[1]).map(|(&a, _)| a).collect();
            (!inside.is_empty()).then(|| (w[0], w[1], Summary::from_adds(&inside)))
        })
        .collect()
}

/// Each matched frame's ADD, metres (+inf for a frame without an answer).
pub fn frame_adds(frames: &[MatchedFrame]) -> Vec<f64> {
    frames.iter().map(|(_, m)| m.as_ref().map_or(f64::INFINITY, |(pred, gt)| add(pred, gt))).collect()
}

/// Each frame of the folder in order, with its predicted and true metric points (camera
/// frame, metres) where the prediction file answers it (None: no line, or `ok: false`).
pub type MatchedFrame = (String, Option<(Vec<DVec3>, Vec<DVec3>)>);

/// The points [`evaluate`] compares, frame by frame; the same errors for bad input.
pub fn matched_points(dataset_root: &Path, preds: &Path, unit: LengthUnit, metric_names: &[String]) -> Result<Vec<MatchedFrame>> {
    if metric_names.is_empty() {
        bail!("no metric keypoint names given; expected the robot's metric keypoints");
    }
    let dataset = scan_dataset(dataset_root)?;
    let predictions = read_predictions(preds)?;
    let known: HashMap<&str, ()> = dataset.frames().map(|(_, f)| (f.name.as_str(), ())).collect();
    let mut by_frame = HashMap::new();
    for p in &predictions {
        if !known.contains_key(p.frame.as_str()) {
            bail!("{}: frame {:?} is not a frame of {}; expected names like {:?}", preds.display(), p.frame, dataset_root.display(), dataset.frames().next().map(|(_, f)| f.name.as_str()).unwrap_or(""));
        }
        if by_frame.insert(p.frame.as_str(), p).is_some() {
            bail!("{}: frame {:?} is predicted twice; expected one line per frame", preds.display(), p.frame);
        }
    }
    let mut per_frame = Vec::with_capacity(dataset.len());
    for (_, fr) in dataset.frames() {
        let frame = read_frame(&fr.path, unit)?;
        let gt = metric_names
            .iter()
            .map(|n| {
                frame.keypoint(n).and_then(|k| k.location).with_context(|| {
                    format!("{}: objects[0].keypoints: no {n:?} with a location; expected every metric keypoint's ground truth", fr.path.display())
                })
            })
            .collect::<Result<Vec<DVec3>>>()?;
        let value = match by_frame.get(fr.name.as_str()) {
            Some(p) if p.ok => {
                let pred = metric_names
                    .iter()
                    .map(|n| {
                        p.keypoint(n).with_context(|| {
                            format!("{}: frame {:?}: keypoints has no {n:?}; expected every metric keypoint in an ok prediction", preds.display(), fr.name)
                        })
                    })
                    .collect::<Result<Vec<DVec3>>>()?;
                Some((pred, gt))
            }
            _ => None,
        };
        per_frame.push((fr.name.clone(), value));
    }
    Ok(per_frame)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bands_split_the_frames_by_distance() {
        let adds = [0.01, 0.02, f64::INFINITY, 0.05, 0.2];
        let d = [0.9, 1.0, 1.5, f64::NAN, 3.5];
        let b = band_summaries(&adds, &d, &DISTANCE_BANDS);
        let spans: Vec<(f64, f64, usize, usize)> = b.iter().map(|(lo, hi, s)| (*lo, *hi, s.frames, s.misses)).collect();
        assert_eq!(spans, vec![(0.8, 1.3, 2, 0), (1.3, 1.8, 1, 1), (3.0, f64::INFINITY, 1, 0)]);
        assert!((b[0].2.median - 0.015).abs() < 1e-12);
    }

    #[test]
    fn quantiles_take_the_nearest_rank() {
        assert_eq!(quantiles(vec![4.0, 1.0, 3.0, 2.0], [0.0, 0.5, 1.0]), [1.0, 3.0, 4.0]);
        assert_eq!(quantiles(vec![5.0, 1.0, 3.0], [0.5]), [3.0]);
        assert!(quantiles(Vec::new(), [0.5])[0].is_nan());
    }
}
