//! Weights: a config JSON plus a safetensors buffer, checked against each other in memory.
//! Input: 2 bytes (little-endian) config length n, n bytes of config text, then the
//! safetensors bytes.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    if data.len() < 2 {
        return;
    }
    let n = (u16::from_le_bytes([data[0], data[1]]) as usize).min(data.len() - 2);
    let Ok(config) = std::str::from_utf8(&data[2..2 + n]) else { return };
    let tensors = &data[2 + n..];
    let r = robokeygen::nn::check::check_weights(config, Path::new("fuzz-net.json"), tensors, Path::new("fuzz-net.safetensors"));
    if let Err(e) = r {
        let m = format!("{e:#}");
        assert!(m.contains("fuzz-net."), "error does not name the file: {m}");
    }
});
