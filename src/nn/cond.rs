//! The lifting condition: per model point (u~, v~, visible) in NCCS, missing points zeroed.

use crate::camera::Intrinsics;
use glam::DVec2;

/// Condition features per model point.
pub const COND_PER_POINT: usize = 3;

/// Builds the condition row for one frame from pixel keypoints (None = not observed).
pub fn condition_row(intr: &Intrinsics, uv: &[Option<DVec2>], out: &mut Vec<f32>) {
    for p in uv {
        match p {
            Some(px) => {
                let n = intr.to_nccs(*px);
                out.extend_from_slice(&[n.x as f32, n.y as f32, 1.0]);
            }
            None => out.extend_from_slice(&[0.0, 0.0, 0.0]),
        }
    }
}
