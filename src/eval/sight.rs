//! Where an ADD comes from: along each point's line of sight (its depth) or across it. From
//! one view, depth is what 2D errors move most: a skeleton seen a few per cent too small is
//! placed a few per cent too far, so the split says whether better 2D or better lifting
//! would shrink the ADD.

use super::quantiles;
use glam::DVec3;
use serde::Serialize;

/// One frame's error, split per point and averaged over its points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameSplit {
    /// Mean of |(p - g) . g / |g||: the depth part, metres.
    pub along_m: f64,
    /// Mean of the part of p - g perpendicular to g's line of sight, metres.
    pub across_m: f64,
    /// Mean of |p| / |g|: above 1, the robot is placed too far.
    pub range_ratio: f64,
}

/// Points in the camera frame (camera at the origin), prediction against truth. None when
/// the lists differ in length, are empty or a true point sits at the camera centre.
pub fn split(pred: &[DVec3], gt: &[DVec3]) -> Option<FrameSplit> {
    if pred.len() != gt.len() || gt.is_empty() || gt.iter().any(|g| g.length() < 1e-9) {
        return None;
    }
    let (mut along, mut across, mut ratio) = (0.0, 0.0, 0.0);
    for (p, g) in pred.iter().zip(gt) {
        let ray = g.normalize();
        let d = *p - *g;
        let a = d.dot(ray);
        along += a.abs();
        across += (d - a * ray).length();
        ratio += p.length() / g.length();
    }
    let n = gt.len() as f64;
    Some(FrameSplit { along_m: along / n, across_m: across / n, range_ratio: ratio / n })
}

/// The split over a set of frames: medians, and the range ratio's quartiles.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SightSummary {
    pub frames: usize,
    pub median_along_m: f64,
    pub median_across_m: f64,
    /// 25th, 50th and 75th percentiles of the range ratio.
    pub range_ratio: [f64; 3],
}

impl SightSummary {
    pub fn from_frames(frames: &[FrameSplit]) -> SightSummary {
        let each = |f: fn(&FrameSplit) -> f64| frames.iter().map(f).collect::<Vec<f64>>();
        SightSummary {
            frames: frames.len(),
            median_along_m: quantiles(each(|s| s.along_m), [0.5])[0],
            median_across_m: quantiles(each(|s| s.across_m), [0.5])[0],
            range_ratio: quantiles(each(|s| s.range_ratio), [0.25, 0.5, 0.75]),
        }
    }
}

impl std::fmt::Display for SightSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "depth error  median {:.4} m along the line of sight, {:.4} m across it ({} answered frames)", self.median_along_m, self.median_across_m, self.frames)?;
        let r = self.range_ratio;
        write!(f, "range ratio  predicted / true distance: median {:.4}, quartiles {:.4} - {:.4}", r[1], r[0], r[2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_robot_placed_too_far_is_all_depth() {
        let gt = [DVec3::new(0.1, 0.0, 2.0), DVec3::new(-0.2, 0.1, 2.5)];
        let far: Vec<DVec3> = gt.iter().map(|g| *g * 1.05).collect();
        let s = split(&far, &gt).unwrap();
        assert!((s.range_ratio - 1.05).abs() < 1e-12);
        assert!(s.across_m < 1e-12);
        let expected = gt.iter().map(|g| 0.05 * g.length()).sum::<f64>() / 2.0;
        assert!((s.along_m - expected).abs() < 1e-12);
    }

    #[test]
    fn a_sideways_shift_is_mostly_across() {
        let gt = [DVec3::new(0.0, 0.0, 2.0)];
        let s = split(&[DVec3::new(0.03, 0.0, 2.0)], &gt).unwrap();
        assert!(s.along_m < 1e-12 && (s.across_m - 0.03).abs() < 1e-12);
        assert!(split(&[DVec3::ZERO], &[DVec3::ZERO]).is_none());
        assert!(split(&[], &[]).is_none());
    }

    #[test]
    fn summary_takes_medians_and_quartiles() {
        let f = |r| FrameSplit { along_m: r - 1.0, across_m: 0.01, range_ratio: r };
        let s = SightSummary::from_frames(&[f(1.0), f(1.1), f(1.2), f(1.3), f(1.4)]);
        assert_eq!(s.range_ratio, [1.1, 1.2, 1.3]);
        assert!((s.median_along_m - 0.2).abs() < 1e-12);
    }
}
