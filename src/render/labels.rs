//! Per-keypoint labels from the rendered mask and depth: in-image and occlusion flags.

use glam::{DVec2, DVec3};

/// One model point's label in a rendered frame.
#[derive(Debug, Clone, PartialEq)]
pub struct KeypointLabel {
    /// Camera frame, metres.
    pub point_cam: DVec3,
    /// `Intrinsics::project` of `point_cam`, pixels (pixel i's centre at i).
    pub uv: DVec2,
    /// In front of the camera and on a pixel of the image.
    pub in_image: bool,
    /// Something rendered (another link, a prop) lies in front of it.
    pub occluded: bool,
    /// Link whose surface the pixel shows (None: background or a prop).
    pub surface_link: Option<usize>,
}

impl KeypointLabel {
    pub fn visible(&self) -> bool {
        self.in_image && !self.occluded
    }
}

/// How occlusion is judged. Keypoints sit inside their link's body, behind its own
/// surface; so a surface of the keypoint's own link or an adjacent one may be up to
/// `body_depth` in front of it, any other surface only `surface_tol`.
#[derive(Debug, Clone, Copy)]
pub struct VisibilityRule {
    pub surface_tol: f64,
    pub body_depth: f64,
}

impl Default for VisibilityRule {
    /// Panda-sized links: bodies up to 10 cm thick around a keypoint; 1 cm for rounding.
    fn default() -> Self {
        VisibilityRule { surface_tol: 0.01, body_depth: 0.10 }
    }
}

/// The pixel a point at `uv` falls on: (round(u), round(v)) when inside the image.
pub fn pixel_of(uv: DVec2, width: u32, height: u32) -> Option<(u32, u32)> {
    let (x, y) = (uv.x.round(), uv.y.round());
    if x >= 0.0 && y >= 0.0 && x < width as f64 && y < height as f64 && uv.is_finite() {
        Some((x as u32, y as u32))
    } else {
        None
    }
}

/// Labels one keypoint on `link` from the mask (0 background, `HELD_MASK_ID` a held prop,
/// else link + 1) and camera
/// depth (0 = no surface) images of size `width` x `height`.
#[allow(clippy::too_many_arguments)]
pub fn label_point(point_cam: DVec3, uv: DVec2, link: usize, neighbours: &[usize], mask: &[u16], depth: &[f32], width: u32, height: u32, rule: &VisibilityRule) -> KeypointLabel {
    let px = if point_cam.z > 0.0 { pixel_of(uv, width, height) } else { None };
    let Some((x, y)) = px else {
        return KeypointLabel { point_cam, uv, in_image: false, occluded: false, surface_link: None };
    };
    let i = (y * width + x) as usize;
    let d = depth[i] as f64;
    let surface_link = super::mask_link(mask[i]);
    let own = surface_link.is_some_and(|s| s == link || neighbours.contains(&s));
    let allowed = if own { rule.body_depth } else { rule.surface_tol };
    // depth 0: nothing rendered on that pixel, nothing in front
    let occluded = d > 0.0 && d < point_cam.z - allowed;
    KeypointLabel { point_cam, uv, in_image: true, occluded, surface_link }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pixel_of_rounds_to_the_nearest_centre() {
        assert_eq!(pixel_of(DVec2::new(0.49, 0.0), 4, 3), Some((0, 0)));
        assert_eq!(pixel_of(DVec2::new(0.51, 2.4), 4, 3), Some((1, 2)));
        assert_eq!(pixel_of(DVec2::new(3.49, 0.0), 4, 3), Some((3, 0)));
        assert_eq!(pixel_of(DVec2::new(3.51, 0.0), 4, 3), None);
        assert_eq!(pixel_of(DVec2::new(-0.51, 0.0), 4, 3), None);
        assert_eq!(pixel_of(DVec2::new(f64::NAN, 0.0), 4, 3), None);
    }

    #[test]
    fn occlusion_allows_the_own_body_only() {
        let rule = VisibilityRule::default();
        // 2x1 image: pixel 0 shows link 3 at 1.0 m, pixel 1 shows nothing
        let (mask, depth) = ([4u16, 0], [1.0f32, 0.0]);
        let at = |u: f64, z: f64, link: usize, nb: &[usize]| label_point(DVec3::new(0.0, 0.0, z), DVec2::new(u, 0.0), link, nb, &mask, &depth, 2, 1, &rule);
        assert!(!at(0.0, 1.05, 3, &[]).occluded, "inside its own link, 5 cm behind the surface");
        assert!(!at(0.0, 1.05, 2, &[3]).occluded, "behind an adjacent link's surface");
        assert!(at(0.0, 1.05, 5, &[4]).occluded, "behind another link");
        assert!(at(0.0, 1.2, 3, &[]).occluded, "deeper than a body");
        assert!(!at(0.0, 1.005, 5, &[]).occluded, "within the surface tolerance");
        assert!(!at(1.0, 5.0, 5, &[]).occluded, "nothing drawn on the pixel");
        let behind = at(0.0, -1.0, 3, &[]);
        assert!(!behind.in_image && !behind.visible(), "behind the camera");
        assert_eq!(at(0.0, 1.0, 3, &[]).surface_link, Some(3));
    }
}
