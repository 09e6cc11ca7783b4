//! DREAM frame files (in metres or centimetres) and `_camera_settings.json`, in memory
//! through `parse_frame` / `parse_camera_settings` (the path readers call them on the
//! file's text). The first byte picks one.
#![no_main]
use libfuzzer_sys::fuzz_target;
use robokeygen::data::dream::{parse_camera_settings, parse_frame, LengthUnit};
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let Some((&sel, rest)) = data.split_first() else { return };
    let Ok(text) = std::str::from_utf8(rest) else { return };
    let (name, err) = match sel % 3 {
        0 | 1 => {
            let unit = if sel % 3 == 0 { LengthUnit::M } else { LengthUnit::Cm };
            ("000000.json", parse_frame(text, Path::new("000000.json"), unit).err())
        }
        _ => ("_camera_settings.json", parse_camera_settings(text, Path::new("_camera_settings.json")).err()),
    };
    if let Some(e) = err {
        let m = format!("{e:#}");
        assert!(m.contains(name), "error does not name the file: {m}");
    }
});
