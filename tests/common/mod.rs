//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;

/// The DREAM-format sample vendored in tests/fixtures (two sequences of five frames).
pub fn dream_fixture() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/dream-sample"))
}

/// Runs the `robokeygen` binary, asserts that it succeeded (stderr in the message), and
/// returns its stdout.
pub fn run_bin(args: &[&str]) -> String {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_robokeygen")).args(args).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(out.status.success(), "{args:?}: {text}\n{}", String::from_utf8_lossy(&out.stderr));
    text
}

/// A fresh, empty scratch folder, unique to this test process.
pub fn scratch(test: &str, name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("robokeygen-test-{test}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Runs the `robokeygen` binary, asserts that it failed, and returns its stderr.
pub fn run_err(args: &[&str]) -> String {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_robokeygen")).args(args).output().unwrap();
    assert!(!out.status.success(), "{args:?} succeeded: {}", String::from_utf8_lossy(&out.stdout));
    String::from_utf8_lossy(&out.stderr).into_owned()
}
