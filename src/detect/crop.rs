//! The square crop the detector sees: where it lies in the image, how pixels map between
//! the two, the crop's own intrinsics (rendering a crop directly is the same pinhole
//! camera), bilinear sampling of an image into the crop, and the prior heatmap channel.
//!
//! Conventions as in `render`: pixel u's centre at coordinate u. The box's `left`/`top`
//! are in edge coordinates e = u + 0.5, in which the image spans [0, W] x [0, H]; crop
//! pixel i of S covers e in [left + i a, left + (i + 1) a] with a = side / S, so its centre
//! is at u = left + (i + 0.5) a - 0.5.

use crate::camera::Intrinsics;
use glam::DVec2;
use rayon::prelude::*;

/// A square region of an image, in edge coordinates (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CropBox {
    pub left: f64,
    pub top: f64,
    /// Side length, image pixels (> 0).
    pub side: f64,
}

/// Smallest box side we make, image pixels: a few-pixel box carries no information.
pub const MIN_SIDE: f64 = 16.0;

impl CropBox {
    /// Square box centred on the points' bounding box, side = margin x its longer edge
    /// (at least [`MIN_SIDE`]). None when no point is finite.
    pub fn around(points: &[DVec2], margin: f64) -> Option<CropBox> {
        let finite: Vec<DVec2> = points.iter().copied().filter(|p| p.is_finite()).collect();
        let first = *finite.first()?;
        let (lo, hi) = finite.iter().fold((first, first), |(lo, hi), p| (lo.min(*p), hi.max(*p)));
        let c = (lo + hi) * 0.5;
        let side = ((hi - lo).max_element() * margin).max(MIN_SIDE);
        Some(CropBox::centred(c, side))
    }

    /// Box of `side` whose centre is the pixel coordinate `c`.
    pub fn centred(c: DVec2, side: f64) -> CropBox {
        // centre of the covered edge interval [left, left + side] is c + 0.5 in edge terms
        CropBox { left: c.x + 0.5 - side / 2.0, top: c.y + 0.5 - side / 2.0, side }
    }

    /// The whole image, letterboxed into a square (the first frame's full-frame pass).
    pub fn full_image(width: u32, height: u32) -> CropBox {
        let side = width.max(height) as f64;
        CropBox { left: (width as f64 - side) / 2.0, top: (height as f64 - side) / 2.0, side }
    }

    /// Pixel coordinate in the image -> pixel coordinate in an S x S crop.
    pub fn to_crop(&self, uv: DVec2, s: u32) -> DVec2 {
        let a = self.side / s as f64;
        DVec2::new((uv.x + 0.5 - self.left) / a - 0.5, (uv.y + 0.5 - self.top) / a - 0.5)
    }

    /// Pixel coordinate in an S x S crop -> pixel coordinate in the image.
    pub fn to_image(&self, ij: DVec2, s: u32) -> DVec2 {
        let a = self.side / s as f64;
        DVec2::new(self.left + (ij.x + 0.5) * a - 0.5, self.top + (ij.y + 0.5) * a - 0.5)
    }

    /// The intrinsics of a camera that sees exactly this crop at S x S: rendering with them
    /// equals cropping and resizing a render at `k`, without the resampling.
    pub fn intrinsics(&self, k: &Intrinsics, s: u32) -> Intrinsics {
        let a = self.side / s as f64;
        let b = DVec2::new(self.left + 0.5 * a - 0.5, self.top + 0.5 * a - 0.5);
        Intrinsics { fx: k.fx / a, fy: k.fy / a, cx: (k.cx - b.x) / a, cy: (k.cy - b.y) / a, width: s, height: s }
    }

}

/// The S x S crop `bx` of `rgb` as an image: [`sample_rgb`] turned back into bytes.
pub fn crop_image(rgb: &image::RgbImage, bx: &CropBox, s: u32) -> image::RgbImage {
    let unit = sample_rgb(rgb.as_raw(), rgb.width(), rgb.height(), bx, s);
    let n = (s * s) as usize;
    image::RgbImage::from_fn(s, s, |x, y| {
        let o = (y * s + x) as usize;
        image::Rgb([0, 1, 2].map(|ch| (unit[ch * n + o] * 255.0).round().clamp(0.0, 255.0) as u8))
    })
}

/// Bilinear sample of an RGB image (row-major, 3 bytes a pixel) into an S x S crop,
/// channel-major (3, S, S), values in [0, 1]; outside the image: 0. When the crop shrinks
/// the image by more than 2x, each crop pixel averages a 2x2 grid of bilinear samples so
/// that thin edges do not alias away.
pub fn sample_rgb(rgb: &[u8], width: u32, height: u32, bx: &CropBox, s: u32) -> Vec<f32> {
    let n = (s * s) as usize;
    let a = bx.side / s as f64;
    let taps: &[f64] = if a > 2.0 { &[-0.25, 0.25] } else { &[0.0] };
    let w_tap = 1.0 / (taps.len() * taps.len()) as f32;
    let (w, h) = (width as i64, height as i64);
    let px = |x: i64, y: i64, c: usize| -> f32 {
        if x < 0 || y < 0 || x >= w || y >= h {
            0.0
        } else {
            rgb[((y * w + x) * 3) as usize + c] as f32
        }
    };
    // rows in parallel (a 192 px crop is a few ms on one core), pixel-major, then
    // transposed to channel-major
    let mut hwc = vec![0f32; 3 * n];
    hwc.par_chunks_mut(3 * s as usize).enumerate().for_each(|(j, row)| {
        for (i, out) in row.chunks_exact_mut(3).enumerate() {
            for &ty in taps {
                for &tx in taps {
                    let uv = bx.to_image(DVec2::new(i as f64 + tx, j as f64 + ty), s);
                    let (x0, y0) = (uv.x.floor(), uv.y.floor());
                    let (fx, fy) = ((uv.x - x0) as f32, (uv.y - y0) as f32);
                    let (x0, y0) = (x0 as i64, y0 as i64);
                    for (c, v) in out.iter_mut().enumerate() {
                        let top = px(x0, y0, c) * (1.0 - fx) + px(x0 + 1, y0, c) * fx;
                        let bot = px(x0, y0 + 1, c) * (1.0 - fx) + px(x0 + 1, y0 + 1, c) * fx;
                        *v += (top * (1.0 - fy) + bot * fy) * w_tap;
                    }
                }
            }
        }
    });
    let mut out = vec![0f32; 3 * n];
    for (o, p) in hwc.chunks_exact(3).enumerate() {
        for c in 0..3 {
            out[c * n + o] = p[c] / 255.0;
        }
    }
    out
}

/// Nearest-neighbour sample of a label image (e.g. the robot mask) into an S x S crop;
/// outside the image: 0.
pub fn sample_labels(labels: &[u16], width: u32, height: u32, bx: &CropBox, s: u32) -> Vec<u16> {
    let mut out = vec![0u16; (s * s) as usize];
    for j in 0..s {
        for i in 0..s {
            let uv = bx.to_image(DVec2::new(i as f64, j as f64), s);
            let (x, y) = (uv.x.round(), uv.y.round());
            if x >= 0.0 && y >= 0.0 && x < width as f64 && y < height as f64 {
                out[(j * s + i) as usize] = labels[y as usize * width as usize + x as usize];
            }
        }
    }
    out
}

/// Grows a 0 / 1 mask (row-major, `side` wide) by `r` pixels (a square's reach): the
/// segmentation stage's mask is coarse, and an arm edge cut away costs more than a strip
/// of background kept.
pub fn dilate(mask: &[bool], side: usize, r: usize) -> Vec<bool> {
    if r == 0 || side == 0 {
        return mask.to_vec();
    }
    let rows = mask.len() / side;
    let mut across = vec![false; mask.len()];
    for y in 0..rows {
        for x in 0..side {
            let (a, b) = (x.saturating_sub(r), (x + r).min(side - 1));
            across[y * side + x] = mask[y * side + a..=y * side + b].iter().any(|&v| v);
        }
    }
    let mut out = vec![false; mask.len()];
    for y in 0..rows {
        let (a, b) = (y.saturating_sub(r), (y + r).min(rows - 1));
        for x in 0..side {
            out[y * side + x] = (a..=b).any(|yy| across[yy * side + x]);
        }
    }
    out
}

/// The background of a crop (3, S, S) in [0, 1], where `arm` (S x S) is false, set to
/// mid-grey: the keypoint network's view once the segmentation stage has spoken (as the
/// paper's network reads RGB with the mask), so clutter cannot draw its peaks.
pub fn mask_background(rgb01: &mut [f32], arm: &[bool]) {
    let n = arm.len();
    for ch in rgb01.chunks_mut(n) {
        for (v, _) in ch.iter_mut().zip(arm).filter(|(_, &a)| !a) {
            *v = 0.5;
        }
    }
}

/// The prior channel: max over keypoints of exp(-d^2 / 2 sigma^2) at crop pixel centres
/// (the paper sums Gaussians; the max keeps the channel in [0, 1] where points meet).
/// `points` in crop pixels; non-finite points are left out; none: all zeros.
pub fn prior_heatmap(points: &[DVec2], s: u32, sigma: f64) -> Vec<f32> {
    let mut out = vec![0f32; (s * s) as usize];
    let r = (3.0 * sigma).ceil() as i64;
    let inv = 1.0 / (2.0 * sigma * sigma);
    for p in points.iter().filter(|p| p.is_finite()) {
        let (ci, cj) = (p.x.round() as i64, p.y.round() as i64);
        for j in (cj - r).max(0)..=(cj + r).min(s as i64 - 1) {
            for i in (ci - r).max(0)..=(ci + r).min(s as i64 - 1) {
                let d2 = (i as f64 - p.x).powi(2) + (j as f64 - p.y).powi(2);
                let v = (-d2 * inv).exp() as f32;
                let o = &mut out[(j * s as i64 + i) as usize];
                *o = o.max(v);
            }
        }
    }
    out
}

/// Network input (4, S, S) from an RGB crop (3, S, S) in [0, 1] and the prior channel.
pub fn network_input(rgb01: &[f32], prior: &[f32]) -> Vec<f32> {
    let mut x: Vec<f32> = rgb01.iter().map(|v| v - 0.5).collect();
    x.extend_from_slice(prior);
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dilation_grows_by_the_reach_and_masking_greys_the_rest() {
        let mut m = vec![false; 25];
        m[12] = true; // the centre of 5 x 5
        let d = dilate(&m, 5, 1);
        assert_eq!(d.iter().filter(|&&v| v).count(), 9);
        assert!(d[6] && d[18] && !d[0] && !d[24]);
        assert_eq!(dilate(&m, 5, 0), m);
        let mut rgb = vec![0.9f32; 3 * 25];
        mask_background(&mut rgb, &d);
        assert_eq!(rgb[25 + 6], 0.9);
        assert_eq!(rgb[50], 0.5);
    }

    #[test]
    fn crop_maps_round_trip_and_match_intrinsics() {
        let k = Intrinsics { fx: 600.0, fy: 610.0, cx: 320.0, cy: 240.0, width: 640, height: 480 };
        let bx = CropBox { left: 100.3, top: 50.7, side: 301.0 };
        let s = 128;
        let p = glam::DVec3::new(0.1, -0.05, 1.2);
        let uv = k.project(p);
        let ij = bx.to_crop(uv, s);
        assert!((bx.to_image(ij, s) - uv).length() < 1e-9);
        assert!((bx.intrinsics(&k, s).project(p) - ij).length() < 1e-9);
        // the box's corners are crop pixel edges
        assert!((bx.to_crop(DVec2::new(bx.left - 0.5, bx.top - 0.5), s) - DVec2::splat(-0.5)).length() < 1e-9);
    }

    #[test]
    fn around_is_centred_and_scaled() {
        let pts = [DVec2::new(10.0, 20.0), DVec2::new(110.0, 60.0), DVec2::NAN];
        let bx = CropBox::around(&pts, 1.5).unwrap();
        assert!((bx.side - 150.0).abs() < 1e-12);
        let c = bx.to_image(DVec2::splat(63.5), 128);
        assert!((c - DVec2::new(60.0, 40.0)).length() < 1e-9);
        assert!(CropBox::around(&[DVec2::NAN], 1.5).is_none());
    }

    #[test]
    fn identity_crop_samples_exact_pixels() {
        let (w, h) = (8u32, 8u32);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i % 251) as u8).collect();
        let bx = CropBox { left: 0.0, top: 0.0, side: 8.0 };
        let out = sample_rgb(&rgb, w, h, &bx, 8);
        for y in 0..8 {
            for x in 0..8 {
                for c in 0..3 {
                    let want = rgb[((y * 8 + x) * 3 + c) as usize] as f32 / 255.0;
                    assert!((out[(c * 64 + y * 8 + x) as usize] - want).abs() < 1e-6);
                }
            }
        }
    }

    #[test]
    fn prior_peaks_at_points() {
        let hm = prior_heatmap(&[DVec2::new(5.0, 7.0)], 16, 2.0);
        assert_eq!(hm[7 * 16 + 5], 1.0);
        assert!(hm[7 * 16 + 9] < 0.2);
        assert!(prior_heatmap(&[], 16, 2.0).iter().all(|&v| v == 0.0));
    }
}
