//! The lifter on the GPU backend (lavapipe in CI) gives the CPU backend's answers
//! (robokeygen::gpu::selftest::lift, which `robokeygen selftest gpu` runs too): same
//! weights, same seeds, a few frames with small K and few steps so lavapipe stays quick.

use robokeygen::gpu::selftest::Size;

#[test]
fn gpu_backend_lifts_like_the_cpu_backend() {
    let Some(_ctx) = robokeygen::gpu::context_or_skip("gpu_backend_lifts_like_the_cpu_backend").unwrap() else { return };
    let c = robokeygen::gpu::selftest::lift::backends_agree(Size::Full).unwrap();
    eprintln!("{}", c.line());
    c.assert_passed();
}

/// `robokeygen experiments backends` on a tiny configuration: the report is written and
/// every row agrees (so the command behind the GPU parity figures cannot rot).
#[test]
fn experiments_backends_tiny_agrees() {
    let Some(_ctx) = robokeygen::gpu::context_or_skip("experiments_backends_tiny_agrees").unwrap() else { return };
    let dir = std::env::temp_dir().join(format!("robokeygen-test-backends-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = dir.join("gpu.md");
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_robokeygen"))
        .args(["experiments", "backends", "--frames", "2", "--seq-len", "2", "--cameras", "azure93", "--k", "3", "--steps", "3"])
        .arg("--out")
        .arg(&out)
        .arg("--work-dir")
        .arg(dir.join("work"))
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let md = std::fs::read_to_string(&out).unwrap();
    assert_eq!(md.lines().filter(|l| l.starts_with("| azure93 |")).count(), 4, "{md}");
    assert!(md.contains("All rows within 0.5 AUC: yes."), "{md}");
}
