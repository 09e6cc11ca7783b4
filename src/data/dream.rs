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

use crate::camera::Intrinsics;
use crate::util::write_atomic;
use anyhow::{bail, Context, Result};
use glam::{DAffine3, DMat3, DQuat, DVec2, DVec3};
use serde::ser::{SerializeMap, Serializer};
use serde::Serialize;
use serde_json::{Map, Value};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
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

// ---------------------------------------------------------------------------------------
// JSON helpers: every error names the file, the JSON path of the field and the expectation.

/// A JSON value for an error message, cut short.
fn shown(v: &Value) -> String {
    let s = v.to_string();
    if s.chars().count() > 60 {
        format!("{}...", s.chars().take(57).collect::<String>())
    } else {
        s
    }
}

fn read_json(path: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
    serde_json::from_str(&text).with_context(|| {
        format!("{}: not valid JSON (NaN and Infinity are not JSON numbers)", path.display())
    })
}

struct Ctx<'a> {
    file: &'a Path,
}

impl Ctx<'_> {
    fn err(&self, at: &str, expected: &str, got: Option<&Value>) -> anyhow::Error {
        match got {
            Some(v) => anyhow::anyhow!("{}: {at}: expected {expected}, got {}", self.file.display(), shown(v)),
            None => anyhow::anyhow!("{}: {at}: missing; expected {expected}", self.file.display()),
        }
    }

    fn field<'v>(&self, obj: &'v Value, at: &str, key: &str, expected: &str) -> Result<&'v Value> {
        obj.get(key).ok_or_else(|| self.err(&join(at, key), expected, None))
    }

    fn object<'v>(&self, v: &'v Value, at: &str) -> Result<&'v Map<String, Value>> {
        v.as_object().ok_or_else(|| self.err(at, "an object", Some(v)))
    }

    fn array<'v>(&self, v: &'v Value, at: &str) -> Result<&'v Vec<Value>> {
        v.as_array().ok_or_else(|| self.err(at, "an array", Some(v)))
    }

    fn number(&self, v: &Value, at: &str) -> Result<f64> {
        match v.as_f64() {
            Some(x) if x.is_finite() => Ok(x),
            _ => Err(self.err(at, "a finite number", Some(v))),
        }
    }

    fn positive(&self, v: &Value, at: &str) -> Result<f64> {
        match v.as_f64() {
            Some(x) if x.is_finite() && x > 0.0 => Ok(x),
            _ => Err(self.err(at, "a number > 0", Some(v))),
        }
    }

    /// A whole number >= 1 (640 and 640.0 both accepted).
    fn size(&self, v: &Value, at: &str) -> Result<u32> {
        match v.as_f64() {
            Some(x) if x >= 1.0 && x <= u32::MAX as f64 && x.fract() == 0.0 => Ok(x as u32),
            _ => Err(self.err(at, "a whole number > 0", Some(v))),
        }
    }

    fn numbers<const N: usize>(&self, v: &Value, at: &str) -> Result<[f64; N]> {
        let what = format!("an array of {N} finite numbers");
        let a = v.as_array().filter(|a| a.len() == N).ok_or_else(|| self.err(at, &what, Some(v)))?;
        let mut out = [0.0; N];
        for (i, x) in a.iter().enumerate() {
            out[i] = self.number(x, &format!("{at}[{i}]"))?;
        }
        Ok(out)
    }

    fn string<'v>(&self, v: &'v Value, at: &str) -> Result<&'v str> {
        v.as_str().ok_or_else(|| self.err(at, "a string", Some(v)))
    }
}

fn join(at: &str, key: &str) -> String {
    if at.is_empty() {
        key.to_string()
    } else {
        format!("{at}.{key}")
    }
}

// ---------------------------------------------------------------------------------------
// Camera settings.

fn read_size(c: &Ctx, v: &Value, at: &str) -> Result<(u32, u32)> {
    c.object(v, at)?;
    let w = c.size(c.field(v, at, "width", "a whole number > 0")?, &join(at, "width"))?;
    let h = c.size(c.field(v, at, "height", "a whole number > 0")?, &join(at, "height"))?;
    Ok((w, h))
}

/// Reads `_camera_settings.json`: `camera_settings[0].intrinsic_settings` {fx, fy, cx, cy, s}
/// and the image size. The size is `camera_settings[0].captured_image_size` when present
/// (the size of the images written to disk, which `projected_location` refers to), else
/// `intrinsic_settings.resolution`; when both are present and disagree, `captured_image_size`
/// wins. `hfov` is not read (fx and the width define it). A non-zero skew `s` is an error:
/// no stage models skew.
pub fn read_camera_settings(path: &Path) -> Result<Intrinsics> {
    let c = Ctx { file: path };
    let root = read_json(path)?;
    c.object(&root, "(top level)")?;
    let list = c.field(&root, "", "camera_settings", "an array with one camera")?;
    let list = c.array(list, "camera_settings")?;
    let cam = list.first().ok_or_else(|| c.err("camera_settings", "an array with one camera", Some(&Value::Array(vec![]))))?;
    let at = "camera_settings[0]";
    c.object(cam, at)?;
    let is = c.field(cam, at, "intrinsic_settings", "an object {fx, fy, cx, cy, ...}")?;
    let at_is = "camera_settings[0].intrinsic_settings";
    c.object(is, at_is)?;
    let fx = c.positive(c.field(is, at_is, "fx", "a number > 0")?, &join(at_is, "fx"))?;
    let fy = c.positive(c.field(is, at_is, "fy", "a number > 0")?, &join(at_is, "fy"))?;
    let cx = c.number(c.field(is, at_is, "cx", "a finite number")?, &join(at_is, "cx"))?;
    let cy = c.number(c.field(is, at_is, "cy", "a finite number")?, &join(at_is, "cy"))?;
    if let Some(s) = is.get("s") {
        let s_at = join(at_is, "s");
        if c.number(s, &s_at)? != 0.0 {
            return Err(c.err(&s_at, "0 (skew is not modelled)", Some(s)));
        }
    }
    let captured = cam.get("captured_image_size").map(|v| read_size(&c, v, "camera_settings[0].captured_image_size")).transpose()?;
    let resolution = is.get("resolution").map(|v| read_size(&c, v, &join(at_is, "resolution"))).transpose()?;
    let (width, height) = captured.or(resolution).ok_or_else(|| {
        c.err("camera_settings[0].captured_image_size", "{width, height} (or intrinsic_settings.resolution)", None)
    })?;
    let k = Intrinsics { fx, fy, cx, cy, width, height };
    k.validate(&path.display().to_string())?;
    Ok(k)
}

/// Writes `_camera_settings.json` in DREAM's spelling (atomically): skew 0, hfov from fx and
/// the width, `resolution` and `captured_image_size` both the image size.
pub fn write_camera_settings(path: &Path, k: &Intrinsics, name: &str) -> Result<()> {
    k.validate(&format!("cannot write {}", path.display()))?;
    let size = serde_json::json!({"width": k.width, "height": k.height});
    let v = serde_json::json!({
        "camera_settings": [{
            "id": "",
            "name": name,
            "intrinsic_settings": {
                "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy, "s": 0,
                "hfov": k.hfov_deg(),
                "resolution": size.clone(),
            },
            "captured_image_size": size,
        }]
    });
    // serde_json's maps are sorted; the struct-like order above is not kept, which JSON
    // readers do not care about.
    write_atomic(path, &to_pretty(&v)?)
}

/// Pretty JSON with DREAM's one-space indent.
fn to_pretty<T: Serialize>(v: &T) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    let mut ser = serde_json::Serializer::with_formatter(&mut out, serde_json::ser::PrettyFormatter::with_indent(b" "));
    v.serialize(&mut ser).context("cannot encode JSON")?;
    Ok(out)
}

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
    let c = Ctx { file: path };
    let f = unit.factor();
    let root = read_json(path)?;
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
            let visible = match kp.get("visible").map(|v| ("visible", v)).or(kp.get("visibility").map(|v| ("visibility", v))) {
                None => None,
                Some((_, Value::Bool(b))) => Some(*b),
                Some((key, v)) => Some(c.number(v, &join(&at, key)).map_err(|_| c.err(&join(&at, key), "a boolean or a number", Some(v)))? != 0.0),
            };
            keypoints.push(FrameKeypoint { name, location, projected_location, visible });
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
        keypoints.push(KeypointOut { name: &k.name, location, projected_location, visible: k.visible });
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

// ---------------------------------------------------------------------------------------
// Dataset scanning.

/// One frame file of a dataset.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameRef {
    /// Path relative to the dataset root, no extension, '/' separators, e.g. "seq00/000012".
    pub name: String,
    pub path: PathBuf,
}

/// A folder that holds frames, with the intrinsics that apply to it.
#[derive(Debug, Clone)]
pub struct Sequence {
    pub dir: PathBuf,
    pub intrinsics: Intrinsics,
    /// Sorted by name.
    pub frames: Vec<FrameRef>,
}

#[derive(Debug, Clone)]
pub struct Dataset {
    pub root: PathBuf,
    /// Sorted by folder.
    pub sequences: Vec<Sequence>,
}

impl Dataset {
    /// Every frame in order, with its sequence.
    pub fn frames(&self) -> impl Iterator<Item = (&Sequence, &FrameRef)> {
        self.sequences.iter().flat_map(|s| s.frames.iter().map(move |f| (s, f)))
    }

    pub fn len(&self) -> usize {
        self.sequences.iter().map(|s| s.frames.len()).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

pub const CAMERA_SETTINGS: &str = "_camera_settings.json";

/// Folder depth past which scanning stops (a guard against symlink loops).
const MAX_DEPTH: usize = 32;

/// A frame file: `*.json` whose name starts with a digit.
fn is_frame_file(name: &str) -> bool {
    name.ends_with(".json") && name.chars().next().is_some_and(|c| c.is_ascii_digit())
}

/// Finds every folder under `root` (root included) that holds frame files. A sequence's
/// intrinsics come from its own `_camera_settings.json`, else from the nearest ancestor's
/// (up to the root). Hidden entries (names starting with '.') are skipped. Frames and
/// sequences are in byte order of their names, so the order does not depend on the file
/// system.
pub fn scan_dataset(root: &Path) -> Result<Dataset> {
    if !root.is_dir() {
        bail!("{}: not a folder; expected a DREAM dataset folder", root.display());
    }
    let mut found: Vec<(PathBuf, Option<PathBuf>, Vec<FrameRef>)> = Vec::new();
    visit(root, root, None, 0, &mut found)?;
    let mut cache: HashMap<PathBuf, Intrinsics> = HashMap::new();
    let mut sequences = Vec::new();
    for (dir, cam, mut frames) in found {
        let cam = cam.with_context(|| {
            format!(
                "{}: holds frames but neither it nor a parent folder up to {} has a {CAMERA_SETTINGS}",
                dir.display(),
                root.display()
            )
        })?;
        let intrinsics = match cache.get(&cam) {
            Some(k) => *k,
            None => {
                let k = read_camera_settings(&cam)?;
                cache.insert(cam.clone(), k);
                k
            }
        };
        frames.sort_by(|a, b| a.name.cmp(&b.name));
        sequences.push(Sequence { dir, intrinsics, frames });
    }
    sequences.sort_by(|a, b| a.dir.cmp(&b.dir));
    if sequences.is_empty() {
        bail!(
            "{}: no frames found; expected NNNNNN.json frame files (in this folder or below) and a {CAMERA_SETTINGS}",
            root.display()
        );
    }
    Ok(Dataset { root: root.to_path_buf(), sequences })
}

fn visit(
    root: &Path,
    dir: &Path,
    inherited: Option<PathBuf>,
    depth: usize,
    found: &mut Vec<(PathBuf, Option<PathBuf>, Vec<FrameRef>)>,
) -> Result<()> {
    if depth > MAX_DEPTH {
        bail!("{}: folders nested deeper than {MAX_DEPTH} levels (a symlink loop?)", dir.display());
    }
    let mut entries: Vec<(String, PathBuf)> = Vec::new();
    for e in std::fs::read_dir(dir).with_context(|| format!("{}: cannot list the folder", dir.display()))? {
        let e = e.with_context(|| format!("{}: cannot list the folder", dir.display()))?;
        let name = e.file_name().to_string_lossy().into_owned();
        if !name.starts_with('.') {
            entries.push((name, e.path()));
        }
    }
    entries.sort();
    let own = dir.join(CAMERA_SETTINGS);
    let cam = if own.is_file() { Some(own) } else { inherited };
    let rel_dir = dir.strip_prefix(root).unwrap_or(Path::new(""));
    let prefix: Vec<String> = rel_dir.components().map(|c| c.as_os_str().to_string_lossy().into_owned()).collect();
    let mut frames = Vec::new();
    let mut subdirs = Vec::new();
    for (name, path) in entries {
        if path.is_dir() {
            subdirs.push(path);
        } else if is_frame_file(&name) && path.is_file() {
            let stem = &name[..name.len() - ".json".len()];
            let mut parts = prefix.clone();
            parts.push(stem.to_string());
            frames.push(FrameRef { name: parts.join("/"), path });
        }
    }
    if !frames.is_empty() {
        found.push((dir.to_path_buf(), cam.clone(), frames));
    }
    for sub in subdirs {
        visit(root, &sub, cam.clone(), depth + 1, found)?;
    }
    Ok(())
}

/// The frame's image, if one is present: `NNNNNN.rgb.jpg`, `.rgb.png`, `.jpg`, `.png`.
pub fn image_path(frame: &FrameRef) -> Option<PathBuf> {
    let dir = frame.path.parent()?;
    let stem = frame.path.file_stem()?.to_string_lossy().into_owned();
    ["rgb.jpg", "rgb.png", "jpg", "png"]
        .iter()
        .map(|ext| dir.join(format!("{stem}.{ext}")))
        .find(|p| p.is_file())
}
