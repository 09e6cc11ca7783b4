//! Frame files `NNNNNN.json`.

use super::json::*;
use super::{LengthUnit, R_UE};
use crate::util::write_atomic;
use anyhow::{bail, Result};
use glam::{DAffine3, DMat3, DQuat, DVec2, DVec3};
use serde::ser::{SerializeMap, Serializer};
use serde::Serialize;
use serde_json::{Map, Value};
use std::path::Path;

// ---------------------------------------------------------------------------------------
// Frames.

/// One keypoint of a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameKeypoint {
    pub name: String,
    /// Camera frame, metres.
    pub location: Option<DVec3>,
    /// Pixels.
    pub projected_location: Option<DVec2>,
    /// A second guess at `projected_location`, pixels (`second_projected_location`, this
    /// project's own field: `detect --write-dream` writes the detector's second peak there,
    /// and the lifter's fits may take it instead).
    pub second_projected_location: Option<DVec2>,
    /// The detector's confidence in `projected_location`, in [0, 1] (`confidence`, this
    /// project's own field, written by `detect --write-dream`; the lifter's fits weigh
    /// points by it).
    pub confidence: Option<f64>,
    /// From a `visible` (bool) or `visibility` (number, non-zero = visible) field; written
    /// back as `visible`.
    pub visible: Option<bool>,
}

/// One DREAM frame (`objects[0]` and `sim_state`), in metres.
#[derive(Debug, Clone, PartialEq)]
pub struct DreamFrame {
    pub class: String,
    /// Robot base origin in the camera frame, metres.
    pub location: Option<DVec3>,
    /// R_cam_base (already converted from DREAM's `quaternion_xyzw`).
    pub rotation: Option<DMat3>,
    pub keypoints: Vec<FrameKeypoint>,
    /// `sim_state.joints`, names with any prefix up to the last '/' stripped, radians.
    pub joints: Vec<(String, f64)>,
    /// Top-level fields not interpreted here (e.g. `camera_data`), written back unchanged.
    pub extra: Map<String, Value>,
}

impl DreamFrame {
    /// T_cam_base, when both location and rotation are known.
    pub fn pose(&self) -> Option<DAffine3> {
        Some(DAffine3::from_mat3_translation(self.rotation?, self.location?))
    }

    pub fn keypoint(&self, name: &str) -> Option<&FrameKeypoint> {
        self.keypoints.iter().find(|k| k.name == name)
    }

    /// Joint position by (stripped) name.
    pub fn joint(&self, name: &str) -> Option<f64> {
        self.joints.iter().find(|(n, _)| n == name).map(|&(_, v)| v)
    }
}

fn strip_prefix(name: &str) -> &str {
    name.rsplit('/').next().unwrap_or(name)
}

/// Reads one frame file; `unit` is the unit of its `location` fields.
pub fn read_frame(path: &Path, unit: LengthUnit) -> Result<DreamFrame> {
    frame_from_json(read_json(path)?, path, unit)
}

/// Parses the text of one frame file as [`read_frame`] reads it; `path` names the file in
/// errors, `unit` is the unit of its `location` fields.
pub fn parse_frame(text: &str, path: &Path, unit: LengthUnit) -> Result<DreamFrame> {
    frame_from_json(parse_text(text, path)?, path, unit)
}

fn frame_from_json(root: Value, path: &Path, unit: LengthUnit) -> Result<DreamFrame> {
    let c = Ctx { file: path };
    let f = unit.factor();
    let mut extra = c.object(&root, "(top level)")?.clone();
    extra.remove("objects");
    extra.remove("sim_state");

    let objects = c.field(&root, "", "objects", "an array with one object")?;
    let objects = c.array(objects, "objects")?;
    let obj = objects.first().ok_or_else(|| c.err("objects", "an array with one object", Some(&Value::Array(vec![]))))?;
    let at = "objects[0]";
    c.object(obj, at)?;
    let class = match obj.get("class") {
        Some(v) => c.string(v, "objects[0].class")?.to_string(),
        None => String::new(),
    };
    let location = match obj.get("location") {
        Some(v) => Some(DVec3::from_array(c.numbers::<3>(v, "objects[0].location")?) * f),
        None => None,
    };
    let rotation = match obj.get("quaternion_xyzw") {
        Some(v) => {
            let q_at = "objects[0].quaternion_xyzw";
            let [x, y, z, w] = c.numbers::<4>(v, q_at)?;
            let q = DQuat::from_xyzw(x, y, z, w);
            // A far-from-unit quaternion is another field in the wrong place, not rounding.
            if (q.length() - 1.0).abs() > 1e-3 {
                return Err(c.err(q_at, "a unit quaternion [x, y, z, w]", Some(v)));
            }
            Some(DMat3::from_quat(q.normalize()) * R_UE)
        }
        None => None,
    };

    let mut keypoints: Vec<FrameKeypoint> = Vec::new();
    if let Some(kps) = obj.get("keypoints") {
        for (i, kp) in c.array(kps, "objects[0].keypoints")?.iter().enumerate() {
            let at = format!("objects[0].keypoints[{i}]");
            c.object(kp, &at)?;
            let name = c.string(c.field(kp, &at, "name", "a string")?, &join(&at, "name"))?.to_string();
            if keypoints.iter().any(|k| k.name == name) {
                bail!("{}: {}: keypoint name {name:?} is used twice; expected distinct names", path.display(), join(&at, "name"));
            }
            let location = match kp.get("location") {
                Some(v) => Some(DVec3::from_array(c.numbers::<3>(v, &join(&at, "location"))?) * f),
                None => None,
            };
            let projected_location = match kp.get("projected_location") {
                Some(v) => Some(DVec2::from_array(c.numbers::<2>(v, &join(&at, "projected_location"))?)),
                None => None,
            };
            let second_projected_location = match kp.get("second_projected_location") {
                Some(v) => Some(DVec2::from_array(c.numbers::<2>(v, &join(&at, "second_projected_location"))?)),
                None => None,
            };
            let confidence = match kp.get("confidence") {
                Some(v) => match c.number(v, &join(&at, "confidence")) {
                    Ok(x) if (0.0..=1.0).contains(&x) => Some(x),
                    _ => return Err(c.err(&join(&at, "confidence"), "a number in [0, 1]", Some(v))),
                },
                None => None,
            };
            let visible = match kp.get("visible").map(|v| ("visible", v)).or(kp.get("visibility").map(|v| ("visibility", v))) {
                None => None,
                Some((_, Value::Bool(b))) => Some(*b),
                Some((key, v)) => Some(c.number(v, &join(&at, key)).map_err(|_| c.err(&join(&at, key), "a boolean or a number", Some(v)))? != 0.0),
            };
            keypoints.push(FrameKeypoint { name, location, projected_location, second_projected_location, confidence, visible });
        }
    }

    let mut joints: Vec<(String, f64)> = Vec::new();
    if let Some(sim) = root.get("sim_state") {
        c.object(sim, "sim_state")?;
        if let Some(js) = sim.get("joints") {
            for (i, j) in c.array(js, "sim_state.joints")?.iter().enumerate() {
                let at = format!("sim_state.joints[{i}]");
                c.object(j, &at)?;
                let full = c.string(c.field(j, &at, "name", "a string")?, &join(&at, "name"))?;
                let name = strip_prefix(full).to_string();
                if joints.iter().any(|(n, _)| *n == name) {
                    bail!("{}: {}: joint name {name:?} is used twice; expected distinct names", path.display(), join(&at, "name"));
                }
                let pos = c.number(c.field(j, &at, "position", "a finite number (radians)")?, &join(&at, "position"))?;
                joints.push((name, pos));
            }
        }
    }
    Ok(DreamFrame { class, location, rotation, keypoints, joints, extra })
}

#[derive(Serialize)]
struct KeypointOut<'a> {
    name: &'a str,
    #[serde(skip_serializing_if = "Option::is_none")]
    location: Option<[f64; 3]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    projected_location: Option<[f64; 2]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    second_projected_location: Option<[f64; 2]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    confidence: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    visible: Option<bool>,
}

#[derive(Serialize)]
struct ObjectOut<'a> {
    class: &'a str,
    #[serde(skip_serializing_if = "Option::is_none")]
    location: Option<[f64; 3]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    quaternion_xyzw: Option<[f64; 4]>,
    keypoints: Vec<KeypointOut<'a>>,
}

#[derive(Serialize)]
struct JointOut<'a> {
    name: &'a str,
    position: f64,
}

#[derive(Serialize)]
struct SimStateOut<'a> {
    joints: Vec<JointOut<'a>>,
}

/// The top level: extra fields first (as DREAM puts `camera_data` first), then the rest.
struct FrameOut<'a> {
    extra: &'a Map<String, Value>,
    objects: [ObjectOut<'a>; 1],
    sim_state: Option<SimStateOut<'a>>,
}

impl Serialize for FrameOut<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(None)?;
        for (k, v) in self.extra.iter().filter(|(k, _)| *k != "objects" && *k != "sim_state") {
            m.serialize_entry(k, v)?;
        }
        m.serialize_entry("objects", &self.objects)?;
        if let Some(sim) = &self.sim_state {
            m.serialize_entry("sim_state", sim)?;
        }
        m.end()
    }
}

fn finite(path: &Path, what: &str, v: &[f64]) -> Result<()> {
    if v.iter().any(|x| !x.is_finite()) {
        bail!("cannot write {}: {what} = {v:?}: expected finite numbers", path.display());
    }
    Ok(())
}

/// Writes one frame file (atomically) in DREAM's spelling, in metres; `quaternion_xyzw` in
/// the Unreal convention when `rotation` is known; `sim_state` when there are joints.
pub fn write_frame(path: &Path, frame: &DreamFrame) -> Result<()> {
    let location = frame.location.map(|l| l.to_array());
    if let Some(l) = &location {
        finite(path, "location", l)?;
    }
    let quaternion_xyzw = match frame.rotation {
        Some(r) => {
            finite(path, "rotation", &r.to_cols_array())?;
            let q = DQuat::from_mat3(&(r * R_UE.transpose())).normalize();
            let a = q.to_array();
            finite(path, "rotation (as a quaternion)", &a)?;
            Some(a)
        }
        None => None,
    };
    let mut keypoints = Vec::with_capacity(frame.keypoints.len());
    for (i, k) in frame.keypoints.iter().enumerate() {
        if frame.keypoints[..i].iter().any(|o| o.name == k.name) {
            bail!("cannot write {}: keypoint name {:?} is used twice", path.display(), k.name);
        }
        let location = k.location.map(|l| l.to_array());
        let projected_location = k.projected_location.map(|p| p.to_array());
        if let Some(l) = &location {
            finite(path, &format!("keypoint {:?} location", k.name), l)?;
        }
        if let Some(p) = &projected_location {
            finite(path, &format!("keypoint {:?} projected_location", k.name), p)?;
        }
        let second_projected_location = k.second_projected_location.map(|p| p.to_array());
        if let Some(p) = &second_projected_location {
            finite(path, &format!("keypoint {:?} second_projected_location", k.name), p)?;
        }
        if let Some(c) = k.confidence.filter(|c| !(0.0..=1.0).contains(c)) {
            bail!("cannot write {}: keypoint {:?} confidence {c}: expected a number in [0, 1]", path.display(), k.name);
        }
        keypoints.push(KeypointOut { name: &k.name, location, projected_location, second_projected_location, confidence: k.confidence, visible: k.visible });
    }
    let mut joints = Vec::with_capacity(frame.joints.len());
    for (name, position) in &frame.joints {
        finite(path, &format!("joint {name:?} position"), &[*position])?;
        joints.push(JointOut { name, position: *position });
    }
    let out = FrameOut {
        extra: &frame.extra,
        objects: [ObjectOut { class: &frame.class, location, quaternion_xyzw, keypoints }],
        sim_state: if joints.is_empty() { None } else { Some(SimStateOut { joints }) },
    };
    write_atomic(path, &to_pretty(&out)?)
}

