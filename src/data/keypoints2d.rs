//! Detected 2D keypoint lines: one JSON object per frame, written by `robokeygen detect`,
//! read by `eval-2d`.
//!
//! ```text
//! {"frame": "seq0000/000012", "ok": true,
//!  "keypoints": {"kp00": {"uv": [u, v], "confidence": c, "second": [u2, v2]}, ...}, "ms": {...}}
//! {"frame": "seq0000/000013", "ok": false, "error": "..."}
//! ```
//! `uv` in image pixels (pixel centres at whole numbers), one entry per model point under
//! its own name.

use super::preds::ordered;
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Keypoint2d {
    pub uv: [f64; 2],
    pub confidence: f64,
    /// The detector's second peak, image pixels, where it found one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub second: Option<[f64; 2]>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KeypointLine {
    pub frame: String,
    pub ok: bool,
    #[serde(default, skip_serializing_if = "Option::is_none", with = "ordered")]
    pub keypoints: Option<Vec<(String, Keypoint2d)>>,
    /// Milliseconds per step (crop, network, decode).
    #[serde(default, skip_serializing_if = "Option::is_none", with = "ordered")]
    pub ms: Option<Vec<(String, f64)>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

impl KeypointLine {
    pub fn failed(frame: &str, error: &str) -> Self {
        KeypointLine { frame: frame.into(), ok: false, keypoints: None, ms: None, error: Some(error.into()) }
    }

    pub fn keypoint(&self, name: &str) -> Option<&Keypoint2d> {
        self.keypoints.as_ref()?.iter().find(|(n, _)| n == name).map(|(_, k)| k)
    }
}

/// Every line of a keypoint file; errors name the file and line.
pub fn read_keypoint_lines(path: &Path) -> Result<Vec<KeypointLine>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
    parse_keypoint_lines(&text, path)
}

/// Every line of the text of a keypoint file; `path` names the file in errors.
pub fn parse_keypoint_lines(text: &str, path: &Path) -> Result<Vec<KeypointLine>> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let l: KeypointLine = super::fields::from_json(line).with_context(|| format!("{}: line {}: expected a keypoint line {{\"frame\", \"ok\", \"keypoints\"}}", path.display(), i + 1))?;
        for (name, k) in l.keypoints.iter().flatten() {
            if !(k.uv.iter().all(|v| v.is_finite()) && k.confidence.is_finite()) {
                bail!("{}: line {}: keypoint {name:?}: expected finite uv and confidence", path.display(), i + 1);
            }
            if k.second.is_some_and(|s| !s.iter().all(|v| v.is_finite())) {
                bail!("{}: line {}: keypoint {name:?}: expected a finite second", path.display(), i + 1);
            }
        }
        out.push(l);
    }
    Ok(out)
}
