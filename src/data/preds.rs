//! Prediction lines: one JSON object per frame, written by `robokeygen lift`, read by `eval`.
//!
//! ```text
//! {"frame": "seq00/000012", "ok": true,
//!  "pose": {"quaternion_xyzw": [x, y, z, w], "translation": [x, y, z]},
//!  "joints": {"panda_joint1": 0.1, ...}, "keypoints": {"panda_link0": [x, y, z], ...},
//!  "spread_m": 0.004, "residual_px": 1.2}
//! {"frame": "seq00/000013", "ok": false, "error": "..."}
//! ```
//! `spread_m` (how far the lifted candidates disagree) and `residual_px` (RMS reprojection
//! error after refinement) are the quality figures a user can threshold; `estimate` adds
//! `keypoints_2d` and `confidence` (the detector's mean). `ms` (time per stage) is written
//! only with `--timings`, so that the same seed and input give byte-identical lines.
//! `pose` is T_cam_base: the plain rotation R_cam_base as a quaternion (not DREAM's Unreal
//! convention) and the base origin in the camera frame, metres. `keypoints` are camera-frame
//! points, metres. Maps keep the order they were written in.

use anyhow::{bail, Context, Result};
use glam::{DAffine3, DMat3, DQuat, DVec3};
use serde::de::{Deserializer, MapAccess, Visitor};
use serde::ser::{SerializeMap, Serializer};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Base pose in the camera frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PosePred {
    /// R_cam_base as a quaternion (x, y, z, w).
    pub quaternion_xyzw: [f64; 4],
    /// Base origin in the camera frame, metres.
    pub translation: [f64; 3],
}

impl PosePred {
    /// T_cam_base (the quaternion normalised).
    pub fn affine(&self) -> DAffine3 {
        let [x, y, z, w] = self.quaternion_xyzw;
        let q = DQuat::from_xyzw(x, y, z, w).normalize();
        DAffine3::from_mat3_translation(DMat3::from_quat(q), DVec3::from_array(self.translation))
    }
}

/// One frame's prediction (or failure).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Prediction {
    /// The frame's name in its dataset (`FrameRef::name`).
    pub frame: String,
    pub ok: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose: Option<PosePred>,
    /// Joint angles, radians, by joint name.
    #[serde(default, skip_serializing_if = "Option::is_none", with = "ordered")]
    pub joints: Option<Vec<(String, f64)>>,
    /// Camera-frame keypoints, metres, by keypoint name.
    #[serde(default, skip_serializing_if = "Option::is_none", with = "ordered")]
    pub keypoints: Option<Vec<(String, [f64; 3])>>,
    /// Detected 2D keypoints, image pixels, by model-point name (`estimate` only).
    #[serde(default, skip_serializing_if = "Option::is_none", with = "ordered")]
    pub keypoints_2d: Option<Vec<(String, [f64; 2])>>,
    /// Spread of the lifted samples, metres.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spread_m: Option<f64>,
    /// Reprojection residual, pixels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub residual_px: Option<f64>,
    /// Mean confidence of the detected 2D keypoints, 0-1 (`estimate` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub confidence: Option<f64>,
    /// Time per stage, milliseconds.
    #[serde(default, skip_serializing_if = "Option::is_none", with = "ordered")]
    pub ms: Option<Vec<(String, f64)>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

impl Prediction {
    /// A successful prediction; `spread_m`, `residual_px` and `ms` are left for the caller.
    pub fn from_pose(frame: &str, t_cam_base: &DAffine3, joints: Vec<(String, f64)>, keypoints: Vec<(String, DVec3)>) -> Prediction {
        let q = DQuat::from_mat3(&t_cam_base.matrix3).normalize();
        Prediction {
            frame: frame.to_string(),
            ok: true,
            pose: Some(PosePred { quaternion_xyzw: q.to_array(), translation: t_cam_base.translation.to_array() }),
            joints: Some(joints),
            keypoints: Some(keypoints.into_iter().map(|(n, p)| (n, p.to_array())).collect()),
            keypoints_2d: None,
            spread_m: None,
            residual_px: None,
            confidence: None,
            ms: None,
            error: None,
        }
    }

    /// A frame the method failed on (a miss in the metrics).
    pub fn failed(frame: &str, error: &str) -> Prediction {
        Prediction {
            frame: frame.to_string(),
            ok: false,
            pose: None,
            joints: None,
            keypoints: None,
            keypoints_2d: None,
            spread_m: None,
            residual_px: None,
            confidence: None,
            ms: None,
            error: Some(error.to_string()),
        }
    }

    /// T_cam_base, when `pose` is present.
    pub fn pose(&self) -> Option<DAffine3> {
        self.pose.map(|p| p.affine())
    }

    pub fn keypoint(&self, name: &str) -> Option<DVec3> {
        self.keypoints.as_ref()?.iter().find(|(n, _)| n == name).map(|(_, p)| DVec3::from_array(*p))
    }

    pub fn joint(&self, name: &str) -> Option<f64> {
        self.joints.as_ref()?.iter().find(|(n, _)| n == name).map(|&(_, v)| v)
    }

    /// JSON has no NaN or infinity (serde_json would write null); a non-finite number is a bug
    /// upstream, reported rather than written.
    pub fn check_finite(&self) -> Result<()> {
        let bad = |what: &str| anyhow::anyhow!("prediction for frame {:?}: {what}: expected finite numbers", self.frame);
        if let Some(p) = &self.pose {
            if p.quaternion_xyzw.iter().chain(&p.translation).any(|v| !v.is_finite()) {
                return Err(bad("pose"));
            }
            if DQuat::from_array(p.quaternion_xyzw).length() < 1e-6 {
                return Err(bad("pose.quaternion_xyzw is zero"));
            }
        }
        for (field, list) in [("joints", &self.joints), ("ms", &self.ms)] {
            if let Some((n, _)) = list.iter().flatten().find(|(_, v)| !v.is_finite()) {
                return Err(bad(&format!("{field}.{n}")));
            }
        }
        if let Some((n, _)) = self.keypoints.iter().flatten().find(|(_, p)| p.iter().any(|v| !v.is_finite())) {
            return Err(bad(&format!("keypoints.{n}")));
        }
        if let Some((n, _)) = self.keypoints_2d.iter().flatten().find(|(_, p)| p.iter().any(|v| !v.is_finite())) {
            return Err(bad(&format!("keypoints_2d.{n}")));
        }
        for (field, v) in [("spread_m", self.spread_m), ("residual_px", self.residual_px), ("confidence", self.confidence)] {
            if v.is_some_and(|v| !v.is_finite()) {
                return Err(bad(field));
            }
        }
        Ok(())
    }
}

/// `Option<Vec<(String, V)>>` as a JSON object whose key order is kept (serde_json's own map
/// sorts its keys unless its `preserve_order` feature is on). Repeated keys are an error.
pub mod ordered {
    use super::*;
    use std::fmt;
    use std::marker::PhantomData;

    pub fn serialize<S: Serializer, V: Serialize>(v: &Option<Vec<(String, V)>>, s: S) -> std::result::Result<S::Ok, S::Error> {
        match v {
            None => s.serialize_none(),
            Some(list) => {
                let mut m = s.serialize_map(Some(list.len()))?;
                for (k, x) in list {
                    m.serialize_entry(k, x)?;
                }
                m.end()
            }
        }
    }

    struct ListVisitor<V>(PhantomData<V>);

    impl<'de, V: Deserialize<'de>> Visitor<'de> for ListVisitor<V> {
        type Value = Option<Vec<(String, V)>>;
        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            f.write_str("an object of named values, or null")
        }
        fn visit_none<E: serde::de::Error>(self) -> std::result::Result<Self::Value, E> {
            Ok(None)
        }
        fn visit_unit<E: serde::de::Error>(self) -> std::result::Result<Self::Value, E> {
            Ok(None)
        }
        fn visit_some<D: Deserializer<'de>>(self, d: D) -> std::result::Result<Self::Value, D::Error> {
            d.deserialize_map(self)
        }
        fn visit_map<A: MapAccess<'de>>(self, mut a: A) -> std::result::Result<Self::Value, A::Error> {
            let mut out: Vec<(String, V)> = Vec::new();
            while let Some((k, v)) = a.next_entry::<String, V>()? {
                if out.iter().any(|(n, _)| *n == k) {
                    return Err(serde::de::Error::custom(format!("name {k:?} appears twice")));
                }
                out.push((k, v));
            }
            Ok(Some(out))
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>, V: Deserialize<'de>>(d: D) -> std::result::Result<Option<Vec<(String, V)>>, D::Error> {
        d.deserialize_option(ListVisitor(PhantomData))
    }
}

/// Reads a prediction file. Blank lines are skipped. A last line cut short (no newline at
/// the end and not valid JSON) is what a killed run leaves behind: it is skipped, so that
/// frame counts as unanswered.
pub fn read_predictions(path: &Path) -> Result<Vec<Prediction>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read the prediction file", path.display()))?;
    parse_predictions(&text, path)
}

/// Parses the text of a prediction file as [`read_predictions`] reads it; `path` names the
/// file in errors.
pub fn parse_predictions(text: &str, path: &Path) -> Result<Vec<Prediction>> {
    let complete = text.ends_with('\n');
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::with_capacity(lines.len());
    for (i, line) in lines.iter().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        match super::fields::from_json::<Prediction>(line) {
            Ok(p) => {
                if p.ok && p.error.is_some() {
                    bail!("{}: line {}: frame {:?}: ok is true but error is set; expected one or the other", path.display(), i + 1, p.frame);
                }
                out.push(p);
            }
            Err(_) if !complete && i + 1 == lines.len() => {}
            Err(e) => bail!("{}: line {}: not a prediction line: {e:#}", path.display(), i + 1),
        }
    }
    Ok(out)
}

