//! `_camera_settings.json`.

use super::json::*;
use crate::camera::Intrinsics;
use crate::util::write_atomic;
use anyhow::Result;
use serde_json::Value;
use std::path::Path;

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
    camera_settings_from_json(read_json(path)?, path)
}

/// Parses the text of a `_camera_settings.json` as [`read_camera_settings`] reads it; `path`
/// names the file in errors.
pub fn parse_camera_settings(text: &str, path: &Path) -> Result<Intrinsics> {
    camera_settings_from_json(parse_text(text, path)?, path)
}

fn camera_settings_from_json(root: Value, path: &Path) -> Result<Intrinsics> {
    let c = Ctx { file: path };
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

