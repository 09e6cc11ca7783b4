//! A headless run prints no complaint from the Vulkan loader: without XDG_RUNTIME_DIR,
//! Mesa's drivers used to print `error: XDG_RUNTIME_DIR is invalid or not set` on every
//! device they opened (gpu::device::quiet_headless_loader).

mod common;

#[test]
fn no_xdg_runtime_dir_complaint_without_a_session() {
    let out = common::scratch("headless", "synth");
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_robokeygen"))
        .args(["synth", "--camera", "rs70", "--frames", "1", "--seq-len", "1", "--seed", "1", "--out"])
        .arg(out.join("set"))
        .env_remove("XDG_RUNTIME_DIR")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(!err.contains("XDG_RUNTIME_DIR"), "{err}");
    // and with a folder that does not exist
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_robokeygen"))
        .args(["synth", "--camera", "rs70", "--frames", "1", "--seq-len", "1", "--seed", "1", "--out"])
        .arg(out.join("set2"))
        .env("XDG_RUNTIME_DIR", out.join("no-such-folder"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(!err.contains("XDG_RUNTIME_DIR"), "{err}");
}
