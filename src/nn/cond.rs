//! The lifting condition: per model point (u~, v~, visible), missing points zeroed.
//! (u~, v~) are NCCS coordinates by default; [`CondSpace::Pixels`] keeps raw pixels (the
//! paper's "w/o NCCS" ablation, which only works on the camera it was trained on).

use crate::camera::Intrinsics;
use glam::DVec2;
use serde::{Deserialize, Serialize};

/// Condition features per model point.
pub const COND_PER_POINT: usize = 3;

/// The 2D space the condition is written in.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case", tag = "space")]
pub enum CondSpace {
    /// ((u - cx) / fx, (v - cy) / fy): independent of the intrinsics.
    #[default]
    Nccs,
    /// (u / scale, v / scale): raw pixels, scaled to O(1) by a fixed constant.
    Pixels { scale: f64 },
}

impl CondSpace {
    pub fn map(&self, intr: &Intrinsics, px: DVec2) -> DVec2 {
        match self {
            CondSpace::Nccs => intr.to_nccs(px),
            CondSpace::Pixels { scale } => px / *scale,
        }
    }
}

/// Builds the NCCS condition row for one frame from pixel keypoints (None = not observed).
pub fn condition_row(intr: &Intrinsics, uv: &[Option<DVec2>], out: &mut Vec<f32>) {
    condition_row_in(CondSpace::Nccs, intr, uv, out)
}

/// Builds the condition row in the given space.
pub fn condition_row_in(space: CondSpace, intr: &Intrinsics, uv: &[Option<DVec2>], out: &mut Vec<f32>) {
    for p in uv {
        match p {
            Some(px) => {
                let n = space.map(intr, *px);
                out.extend_from_slice(&[n.x as f32, n.y as f32, 1.0]);
            }
            None => out.extend_from_slice(&[0.0, 0.0, 0.0]),
        }
    }
}
