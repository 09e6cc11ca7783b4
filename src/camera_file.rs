//! Camera files users point the engine at: JSON `{fx, fy, cx, cy, width, height}`, or the
//! ROS `camera_info` YAML, either as camera calibration writes it (`image_width`,
//! `image_height`, `camera_matrix: {rows: 3, cols: 3, data: [...]}`) or as a `CameraInfo`
//! message dump (`width`, `height`, `K` / `k`: 9 numbers, row-major).

use crate::camera::Intrinsics;
use anyhow::{bail, Context, Result};
use serde::Deserialize;
use std::path::Path;

#[derive(Deserialize)]
struct Matrix {
    rows: usize,
    cols: usize,
    data: Vec<f64>,
}

#[derive(Deserialize)]
struct RosCameraInfo {
    image_width: Option<u32>,
    image_height: Option<u32>,
    camera_matrix: Option<Matrix>,
    width: Option<u32>,
    height: Option<u32>,
    #[serde(alias = "k")]
    #[serde(rename = "K")]
    k: Option<Vec<f64>>,
}

fn from_ros(c: RosCameraInfo, f: &str) -> Result<Intrinsics> {
    let width = c.image_width.or(c.width).with_context(|| format!("{f}: image_width (or width) is missing; expected the image width in pixels"))?;
    let height = c.image_height.or(c.height).with_context(|| format!("{f}: image_height (or height) is missing; expected the image height in pixels"))?;
    let k = match (c.camera_matrix, c.k) {
        (Some(m), _) => {
            if m.rows != 3 || m.cols != 3 || m.data.len() != 9 {
                bail!("{f}: camera_matrix: {}x{} with {} numbers; expected rows 3, cols 3 and 9 numbers", m.rows, m.cols, m.data.len());
            }
            m.data
        }
        (None, Some(k)) if k.len() == 9 => k,
        (None, Some(k)) => bail!("{f}: K: {} numbers; expected 9 (row-major 3x3)", k.len()),
        (None, None) => bail!("{f}: camera_matrix (or K) is missing; expected the 3x3 camera matrix"),
    };
    let intr = Intrinsics { fx: k[0], fy: k[4], cx: k[2], cy: k[5], width, height };
    intr.validate(f)?;
    Ok(intr)
}

/// Reads a camera file (`.yaml` / `.yml`: ROS camera_info; anything else: JSON).
pub fn read_camera_file(path: &Path) -> Result<Intrinsics> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read the camera file", path.display()))?;
    parse_camera_file(&text, path)
}

/// Parses the text of a camera file; `path` picks the format by its extension (`.yaml` /
/// `.yml`: ROS camera_info; anything else: JSON) and names the file in errors.
pub fn parse_camera_file(text: &str, path: &Path) -> Result<Intrinsics> {
    let f = path.display().to_string();
    let yaml = matches!(path.extension().and_then(|e| e.to_str()), Some("yaml" | "yml"));
    let k = if yaml {
        let c: RosCameraInfo = serde_yaml_ng::from_str(text).with_context(|| format!("{f}: not a ROS camera_info YAML (image_width, image_height, camera_matrix)"))?;
        from_ros(c, &f)?
    } else {
        let k: Intrinsics = crate::data::fields::from_json(text).with_context(|| format!("{f}: expected a JSON object with fx, fy, cx, cy (numbers), width, height (whole numbers)"))?;
        k.validate(&f)?;
        k
    };
    Ok(k)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(name: &str, text: &str) -> std::path::PathBuf {
        let p = std::env::temp_dir().join(format!("robokeygen-camfile-{}-{name}", std::process::id()));
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn reads_ros_calibration_and_message_yaml_and_json() {
        let cal = "image_width: 640\nimage_height: 480\ncamera_name: cam\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [525.0, 0.0, 319.5, 0.0, 526.0, 239.5, 0.0, 0.0, 1.0]\ndistortion_model: plumb_bob\n";
        let k = read_camera_file(&write("cal.yaml", cal)).unwrap();
        assert_eq!((k.fx, k.fy, k.cx, k.cy, k.width, k.height), (525.0, 526.0, 319.5, 239.5, 640, 480));
        let msg = "header:\n  frame_id: cam\nheight: 720\nwidth: 1280\nk: [910.0, 0, 640, 0, 910.0, 360, 0, 0, 1]\n";
        let k = read_camera_file(&write("msg.yml", msg)).unwrap();
        assert_eq!((k.fx, k.cx, k.width), (910.0, 640.0, 1280));
        let js = r#"{"fx": 500, "fy": 500, "cx": 320, "cy": 240, "width": 640, "height": 480}"#;
        assert_eq!(read_camera_file(&write("c.json", js)).unwrap().fx, 500.0);
    }

    #[test]
    fn errors_name_the_file_and_field() {
        let e = format!("{:#}", read_camera_file(&write("bad.yaml", "image_width: 640\nimage_height: 480\n")).unwrap_err());
        assert!(e.contains("bad.yaml") && e.contains("camera_matrix"), "{e}");
        let e = format!("{:#}", read_camera_file(&write("neg.yaml", "width: 10\nheight: 10\nK: [-1, 0, 5, 0, 1, 5, 0, 0, 1]\n")).unwrap_err());
        assert!(e.contains("fx"), "{e}");
    }
}
