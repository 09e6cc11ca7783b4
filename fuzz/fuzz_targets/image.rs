//! Image decoding (format guessed from the bytes) within the size and allocation limits.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;
use std::sync::Once;

fuzz_target!(|data: &[u8]| {
    // decode_rgb catches the JPEG decoder's own panics and turns them into errors (a plain
    // hook lets them unwind to it); a panic anywhere else still aborts: libfuzzer-sys
    // aborts on any panic that reaches it.
    static HOOK: Once = Once::new();
    HOOK.call_once(|| std::panic::set_hook(Box::new(|info| eprintln!("panic: {info}"))));
    match robokeygen::util::decode_rgb(data, Path::new("fuzz-image.png")) {
        Ok(img) => assert!(img.width() <= robokeygen::util::MAX_IMAGE_SIDE && img.height() <= robokeygen::util::MAX_IMAGE_SIDE),
        Err(e) => {
            let m = format!("{e:#}");
            assert!(m.contains("fuzz-image.png"), "error does not name the file: {m}");
        }
    }
});
