//! Image decoding (format guessed from the bytes) within the size and allocation limits.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    match robokeygen::util::decode_rgb(data, Path::new("fuzz-image.png")) {
        Ok(img) => assert!(img.width() <= robokeygen::util::MAX_IMAGE_SIDE && img.height() <= robokeygen::util::MAX_IMAGE_SIDE),
        Err(e) => {
            let m = format!("{e:#}");
            assert!(m.contains("fuzz-image.png"), "error does not name the file: {m}");
        }
    }
});
