//! `robokeygen selftest gpu` fails without an adapter (a device check must not pass on a
//! machine whose GPU it never saw), and ROBOKEYGEN_ROOT moves where the shipped robot and
//! weights are read from (a binary carried to a machine without its build folder).

#[test]
fn selftest_gpu_without_an_adapter_exits_1() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_robokeygen")).args(["selftest", "gpu", "--quick"]).env("WGPU_ADAPTER_NAME", "no-such-adapter-anywhere").output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("no GPU adapter fits") && err.contains("no-such-adapter-anywhere"), "{err}");
}

#[test]
fn robokeygen_root_moves_the_shipped_files() {
    let root = std::env::temp_dir().join(format!("robokeygen-test-root-{}", std::process::id()));
    std::fs::create_dir_all(&root).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_robokeygen")).args(["bench", "lift", "--backend", "cpu", "--batches", "1", "--reps", "1"]).env("ROBOKEYGEN_ROOT", &root).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    let _ = std::fs::remove_dir_all(&root);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains(&root.join("assets/robots/panda").display().to_string()), "{err}");
}
