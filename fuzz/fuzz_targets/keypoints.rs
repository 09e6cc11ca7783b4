//! Keypoint files (`detect` output) and prediction files (`lift`/`estimate` output), in
//! memory through `parse_keypoint_lines` / `parse_predictions`. The first byte picks one.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let Some((&sel, rest)) = data.split_first() else { return };
    let Ok(text) = std::str::from_utf8(rest) else { return };
    let err = if sel % 2 == 0 {
        robokeygen::data::keypoints2d::parse_keypoint_lines(text, Path::new("fuzz-keypoints.jsonl")).err().map(|e| (e, "fuzz-keypoints"))
    } else {
        robokeygen::data::preds::parse_predictions(text, Path::new("fuzz-preds.jsonl")).err().map(|e| (e, "fuzz-preds"))
    };
    if let Some((e, name)) = err {
        let m = format!("{e:#}");
        assert!(m.contains(name), "error does not name the file: {m}");
    }
});
