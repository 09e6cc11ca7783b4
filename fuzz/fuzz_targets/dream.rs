//! DREAM frame files (in metres or centimetres) and `_camera_settings.json`, through temp
//! files (the in-memory `parse_frame` / `parse_camera_settings` are not re-exported by
//! `data::dream` yet; the path readers share all of their code). The first byte picks one.
#![no_main]
use libfuzzer_sys::fuzz_target;
use robokeygen::data::dream::{read_camera_settings, read_frame, LengthUnit};
use std::path::PathBuf;
use std::sync::OnceLock;

fn dir() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let d = scratch().join(format!("robokeygen-fuzz-dream-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    })
}

fuzz_target!(|data: &[u8]| {
    let Some((&sel, rest)) = data.split_first() else { return };
    let Ok(text) = std::str::from_utf8(rest) else { return };
    let (name, err) = match sel % 3 {
        0 | 1 => {
            let p = dir().join("000000.json");
            std::fs::write(&p, text).unwrap();
            let unit = if sel % 3 == 0 { LengthUnit::M } else { LengthUnit::Cm };
            ("000000.json", read_frame(&p, unit).err())
        }
        _ => {
            let p = dir().join("_camera_settings.json");
            std::fs::write(&p, text).unwrap();
            ("_camera_settings.json", read_camera_settings(&p).err())
        }
    };
    if let Some(e) = err {
        let m = format!("{e:#}");
        assert!(m.contains(name), "error does not name the file: {m}");
    }
});

/// A RAM-backed folder when there is one (the target writes a file per input).
fn scratch() -> PathBuf {
    let shm = PathBuf::from("/dev/shm");
    if shm.is_dir() { shm } else { std::env::temp_dir() }
}
