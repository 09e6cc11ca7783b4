//! DREAM-format folders (NVIDIA DREAM / NDDS spelling): `_camera_settings.json` per
//! sequence, one `NNNNNN.json` per frame, images beside them.
//!
//! Conventions, as DREAM writes them:
//! - camera frame: OpenCV axes (x right, y down, z forward);
//! - `objects[0].location`: the robot base origin in the camera frame;
//! - `objects[0].quaternion_xyzw`: Unreal's convention, R_cam_base = R(q) * [`R_UE`];
//! - `keypoints[].location` (camera frame) and `projected_location` (pixels);
//! - lengths in metres (real sets) or centimetres (synthetic sets): see [`LengthUnit`];
//! - `sim_state.joints[]` {name, position}: radians; names may carry a `prefix/`.
//!
//! Reading converts to metres and to a plain rotation matrix; writing always writes metres.
//! Only `objects[0]` is read (DREAM frames hold one robot); fields of the object or of its
//! keypoints that are not interpreted here are dropped, top-level ones are kept in
//! [`DreamFrame::extra`] and written back unchanged (not unit-converted).

mod camera;
mod frame;
mod json;
mod scan;

pub use camera::{parse_camera_settings, read_camera_settings, write_camera_settings};
pub use frame::{parse_frame, read_frame, write_frame, DreamFrame, FrameKeypoint};
pub use scan::{image_path, scan_dataset, Dataset, FrameRef, Sequence, CAMERA_SETTINGS};

use anyhow::{bail, Result};
use glam::{DMat3, DVec3};
use std::str::FromStr;

/// Length unit of a DREAM folder's `location` fields.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LengthUnit {
    M,
    Cm,
    Mm,
}

impl LengthUnit {
    /// Metres per unit.
    pub fn factor(self) -> f64 {
        match self {
            LengthUnit::M => 1.0,
            LengthUnit::Cm => 0.01,
            LengthUnit::Mm => 0.001,
        }
    }
}

impl FromStr for LengthUnit {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<LengthUnit> {
        match s {
            "m" => Ok(LengthUnit::M),
            "cm" => Ok(LengthUnit::Cm),
            "mm" => Ok(LengthUnit::Mm),
            _ => bail!("length unit {s:?} is not known; expected one of \"m\", \"cm\", \"mm\""),
        }
    }
}

impl std::fmt::Display for LengthUnit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            LengthUnit::M => "m",
            LengthUnit::Cm => "cm",
            LengthUnit::Mm => "mm",
        })
    }
}

/// Unreal's axes in OpenCV's: R_cam_base = R(quaternion_xyzw) * R_UE.
/// Rows [[0,-1,0],[0,0,-1],[1,0,0]]; glam takes columns.
pub const R_UE: DMat3 = DMat3::from_cols(
    DVec3::new(0.0, 0.0, 1.0),
    DVec3::new(-1.0, 0.0, 0.0),
    DVec3::new(0.0, -1.0, 0.0),
);

