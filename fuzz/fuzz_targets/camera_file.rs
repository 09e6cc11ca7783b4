//! Camera files: the first byte picks the format (even: ROS camera_info YAML, odd: JSON),
//! the rest is the file's text. Errors must name the file.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let Some((&sel, rest)) = data.split_first() else { return };
    let Ok(text) = std::str::from_utf8(rest) else { return };
    let path = Path::new(if sel % 2 == 0 { "fuzz-camera.yaml" } else { "fuzz-camera.json" });
    if let Err(e) = robokeygen::camera_file::parse_camera_file(text, path) {
        let m = format!("{e:#}");
        assert!(m.contains("fuzz-camera"), "error does not name the file: {m}");
    }
});
