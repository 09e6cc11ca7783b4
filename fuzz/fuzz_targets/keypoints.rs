//! Keypoint files (`detect` output, in memory) and prediction files (`lift`/`estimate`
//! output, through a temp file: `read_predictions` reads a path). The first byte picks one.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

fn dir() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let d = scratch().join(format!("robokeygen-fuzz-keypoints-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    })
}

fuzz_target!(|data: &[u8]| {
    let Some((&sel, rest)) = data.split_first() else { return };
    let Ok(text) = std::str::from_utf8(rest) else { return };
    let err = if sel % 2 == 0 {
        robokeygen::data::keypoints2d::parse_keypoint_lines(text, Path::new("fuzz-keypoints.jsonl")).err().map(|e| (e, "fuzz-keypoints"))
    } else {
        let p = dir().join("fuzz-preds.jsonl");
        std::fs::write(&p, text).unwrap();
        robokeygen::data::preds::read_predictions(&p).err().map(|e| (e, "fuzz-preds"))
    };
    if let Some((e, name)) = err {
        let m = format!("{e:#}");
        assert!(m.contains(name), "error does not name the file: {m}");
    }
});

/// A RAM-backed folder when there is one (the target writes a file per input).
fn scratch() -> PathBuf {
    let shm = PathBuf::from("/dev/shm");
    if shm.is_dir() { shm } else { std::env::temp_dir() }
}
