//! Heatmaps: the Gaussian training targets and the sub-pixel decoding of the network's
//! output. Heatmap pixel p covers crop pixels [stride p, stride (p + 1)), so its centre is
//! at crop coordinate stride p + (stride - 1) / 2.

use glam::DVec2;

/// Crop pixel coordinate -> heatmap pixel coordinate.
pub fn crop_to_heat(ij: DVec2, stride: usize) -> DVec2 {
    let s = stride as f64;
    (ij - DVec2::splat((s - 1.0) / 2.0)) / s
}

/// Heatmap pixel coordinate -> crop pixel coordinate.
pub fn heat_to_crop(p: DVec2, stride: usize) -> DVec2 {
    let s = stride as f64;
    p * s + DVec2::splat((s - 1.0) / 2.0)
}

/// exp(-d^2 / 2 sigma^2) around `p` (heat pixels) on an n x n grid, row-major, added into
/// `out` by max. A point more than 3 sigma outside the grid leaves it at zero.
pub fn draw_gaussian(out: &mut [f32], n: usize, p: DVec2, sigma: f64) {
    if !p.is_finite() {
        return;
    }
    let r = (3.0 * sigma).ceil();
    let inv = 1.0 / (2.0 * sigma * sigma);
    let (x0, x1) = (((p.x - r).floor().max(0.0)) as usize, ((p.x + r).ceil().min(n as f64 - 1.0)).max(-1.0));
    let (y0, y1) = (((p.y - r).floor().max(0.0)) as usize, ((p.y + r).ceil().min(n as f64 - 1.0)).max(-1.0));
    if x1 < 0.0 || y1 < 0.0 {
        return;
    }
    for y in y0..=y1 as usize {
        for x in x0..=x1 as usize {
            let d2 = (x as f64 - p.x).powi(2) + (y as f64 - p.y).powi(2);
            let v = (-d2 * inv).exp() as f32;
            let o = &mut out[y * n + x];
            *o = o.max(v);
        }
    }
}

/// A decoded keypoint: heatmap coordinates and the peak value as confidence.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Peak {
    pub p: DVec2,
    pub confidence: f32,
}

/// The maximum of one n x n heatmap, refined to sub-pixel by fitting a parabola to the
/// log heat along each axis (exact for a Gaussian peak; the DARK idea, per axis). The
/// offset is clamped to half a pixel; at the border the integer maximum is kept on that axis.
pub fn decode(h: &[f32], n: usize) -> Peak {
    let (mut best, mut bi) = (f32::NEG_INFINITY, 0usize);
    for (i, &v) in h.iter().enumerate() {
        if v > best {
            best = v;
            bi = i;
        }
    }
    peak_at(h, n, bi)
}

/// The highest local maximum (not below any of its 8 neighbours) at least `radius` heat
/// pixels from `first`, refined like [`decode`]; None when there is none or it is under
/// `min_ratio` of `first`'s value. A keypoint that looks alike from two sides (an axis
/// point on a round housing) gets two peaks, and the higher one is sometimes the wrong
/// one: the second is what a fit can take instead.
pub fn decode_second(h: &[f32], n: usize, first: &Peak, radius: f64, min_ratio: f32) -> Option<Peak> {
    let (mut best, mut bi) = (f32::NEG_INFINITY, None);
    for (i, &v) in h.iter().enumerate() {
        let (x, y) = (i % n, i / n);
        if v <= best || (DVec2::new(x as f64, y as f64) - first.p).length() < radius {
            continue;
        }
        let is_max = (y.saturating_sub(1)..(y + 2).min(n)).all(|yy| (x.saturating_sub(1)..(x + 2).min(n)).all(|xx| h[yy * n + xx] <= v));
        if is_max {
            best = v;
            bi = Some(i);
        }
    }
    bi.map(|i| peak_at(h, n, i)).filter(|p| p.confidence >= min_ratio * first.confidence)
}

/// Peak at cell `bi`, with the per-axis log-parabola offset.
fn peak_at(h: &[f32], n: usize, bi: usize) -> Peak {
    let best = h[bi];
    let (x, y) = (bi % n, bi / n);
    let ln = |v: f32| (v.max(1e-6) as f64).ln();
    let offset = |a: f32, c: f32, b: f32| -> f64 {
        let (la, lc, lb) = (ln(a), ln(c), ln(b));
        let curv = la - 2.0 * lc + lb;
        if curv < -1e-9 {
            (0.5 * (la - lb) / curv).clamp(-0.5, 0.5)
        } else {
            0.0
        }
    };
    let dx = if x > 0 && x + 1 < n { offset(h[bi - 1], best, h[bi + 1]) } else { 0.0 };
    let dy = if y > 0 && y + 1 < n { offset(h[bi - n], best, h[bi + n]) } else { 0.0 };
    Peak { p: DVec2::new(x as f64 + dx, y as f64 + dy), confidence: best.clamp(0.0, 1.0) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaussian_decodes_to_its_centre() {
        let n = 32;
        for &(x, y) in &[(10.3, 7.8), (0.6, 30.2), (15.0, 15.0)] {
            let mut h = vec![0f32; n * n];
            draw_gaussian(&mut h, n, DVec2::new(x, y), 1.5);
            let pk = decode(&h, n);
            assert!((pk.p.x - x).abs() < 0.02 && (pk.p.y - y).abs() < 0.02, "{pk:?} vs ({x}, {y})");
            assert!(pk.confidence > 0.8);
        }
    }

    #[test]
    fn heat_and_crop_coordinates_invert() {
        let ij = DVec2::new(37.25, 100.5);
        assert!((heat_to_crop(crop_to_heat(ij, 2), 2) - ij).length() < 1e-12);
        assert_eq!(heat_to_crop(DVec2::ZERO, 2), DVec2::splat(0.5));
    }

    #[test]
    fn far_points_leave_the_map_empty() {
        let mut h = vec![0f32; 16 * 16];
        draw_gaussian(&mut h, 16, DVec2::new(-20.0, 5.0), 1.5);
        draw_gaussian(&mut h, 16, DVec2::new(5.0, 40.0), 1.5);
        draw_gaussian(&mut h, 16, DVec2::NAN, 1.5);
        assert!(h.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn second_peak_is_the_other_blob_or_none() {
        let n = 32;
        let mut h = vec![0f32; n * n];
        draw_gaussian(&mut h, n, DVec2::new(8.2, 9.0), 1.5);
        let first = decode(&h, n);
        // one blob: its shoulder is no peak
        assert_eq!(decode_second(&h, n, &first, 4.0, 0.1), None);
        let mut lower = vec![0f32; n * n];
        draw_gaussian(&mut lower, n, DVec2::new(22.6, 20.1), 1.5);
        for (a, b) in h.iter_mut().zip(&lower) {
            *a = a.max(0.6 * b);
        }
        let first = decode(&h, n);
        assert!((first.p - DVec2::new(8.2, 9.0)).length() < 0.05);
        let second = decode_second(&h, n, &first, 4.0, 0.1).expect("the lower blob");
        assert!((second.p - DVec2::new(22.6, 20.1)).length() < 0.05, "{second:?}");
        assert!((second.confidence - 0.6).abs() < 0.05);
        // under the ratio, or inside the radius: none
        assert_eq!(decode_second(&h, n, &first, 4.0, 0.7), None);
        assert_eq!(decode_second(&h, n, &first, 40.0, 0.1), None);
    }
}
