//! Pinhole intrinsics (OpenCV axes: x right, y down, z forward), presets and NCCS.

use anyhow::{bail, Result};
use glam::{DVec2, DVec3};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
}

/// The cameras of the paper: the training camera and the three cross-camera tests.
pub const PRESETS: &[(&str, Intrinsics)] = &[
    ("train65", Intrinsics { fx: 502.30, fy: 502.30, cx: 319.5, cy: 179.5, width: 640, height: 360 }),
    ("xbox62", Intrinsics { fx: 525.0, fy: 525.0, cx: 320.0, cy: 240.0, width: 640, height: 480 }),
    ("rs70", Intrinsics { fx: 910.5, fy: 910.5, cx: 640.0, cy: 360.0, width: 1280, height: 720 }),
    ("azure93", Intrinsics { fx: 607.2, fy: 607.2, cx: 640.0, cy: 360.0, width: 1280, height: 720 }),
    // No test set of docs/results*.md and no training run uses it: a camera for checks on
    // views nothing was tuned on (1920 x 1080, 81 degrees horizontal).
    ("fhd81", Intrinsics { fx: 1124.0, fy: 1124.0, cx: 959.5, cy: 539.5, width: 1920, height: 1080 }),
];

impl Intrinsics {
    pub fn preset(name: &str) -> Result<Intrinsics> {
        match PRESETS.iter().find(|(n, _)| *n == name) {
            Some((_, k)) => Ok(*k),
            None => {
                let names: Vec<&str> = PRESETS.iter().map(|(n, _)| *n).collect();
                bail!("camera preset {name:?} is not known; expected one of {names:?}")
            }
        }
    }

    /// Checks what every stage relies on; `what` names the source for the error.
    pub fn validate(&self, what: &str) -> Result<()> {
        for (field, v) in [("fx", self.fx), ("fy", self.fy)] {
            if !(v.is_finite() && v > 0.0) {
                bail!("{what}: {field} = {v}: expected a finite focal length > 0");
            }
        }
        for (field, v) in [("cx", self.cx), ("cy", self.cy)] {
            if !v.is_finite() {
                bail!("{what}: {field} = {v}: expected a finite principal point");
            }
        }
        if self.width == 0 || self.height == 0 {
            bail!("{what}: resolution {}x{}: expected width and height > 0", self.width, self.height);
        }
        Ok(())
    }

    /// Horizontal field of view in degrees.
    pub fn hfov_deg(&self) -> f64 {
        2.0 * (self.width as f64 / (2.0 * self.fx)).atan().to_degrees()
    }

    pub fn project(&self, p: DVec3) -> DVec2 {
        DVec2::new(self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy)
    }

    /// Normalised camera coordinates: ((u - cx) / fx, (v - cy) / fy) = (x/z, y/z).
    pub fn to_nccs(&self, uv: DVec2) -> DVec2 {
        DVec2::new((uv.x - self.cx) / self.fx, (uv.y - self.cy) / self.fy)
    }

    pub fn in_image(&self, uv: DVec2) -> bool {
        uv.x >= 0.0 && uv.y >= 0.0 && uv.x <= self.width as f64 && uv.y <= self.height as f64
    }

    /// Pixels of 2D noise that correspond to `px_per_640` at this camera's width.
    pub fn noise_px(&self, px_per_640: f64) -> f64 {
        px_per_640 * self.width as f64 / 640.0
    }
}
