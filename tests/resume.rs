//! Batch runs that lose nothing: `lift`, `detect`, `estimate` and `synth` are killed part-way
//! (SIGKILL), resumed with `--resume`, and must give exactly what an unbroken run gives,
//! byte for byte, one line per frame.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_robokeygen"))
}

fn partial(out: &Path) -> PathBuf {
    PathBuf::from(format!("{}.partial", out.display()))
}

fn run_ok(args: &[&str], out: &Path, extra: &[&str]) {
    common::run_bin(&[args, &["--out", out.to_str().unwrap()], extra].concat());
}

fn count_lines(p: &Path) -> usize {
    std::fs::read(p).map(|b| b.iter().filter(|&&c| c == b'\n').count()).unwrap_or(0)
}

/// Starts the command and SIGKILLs it once `done()` says enough is written. Returns false
/// when the command finished first (the caller then cuts its output back by hand).
fn run_killed(args: &[&str], out: &Path, mut done: impl FnMut() -> bool) -> bool {
    let mut child = bin().args(args).arg("--out").arg(out).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    let t0 = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            assert!(status.success(), "{args:?} failed before it could be killed");
            return false;
        }
        if done() {
            child.kill().unwrap(); // SIGKILL on Unix
            child.wait().unwrap();
            return true;
        }
        assert!(t0.elapsed() < Duration::from_secs(300), "{args:?}: no progress");
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// Kills a line-writing run after `after` lines (or, when it finished first, keeps only its
/// first `after` lines, as a kill would), adds the half line a kill mid-write leaves, resumes
/// it, and checks the result against `full`.
fn kill_and_resume(args: &[&str], full: &Path, out: &Path, after: usize) {
    let killed = run_killed(args, out, || count_lines(&partial(out)) >= after);
    eprintln!("{args:?}: killed mid-run: {killed}");
    if !killed {
        let text = std::fs::read_to_string(out).unwrap();
        let keep: String = text.split_inclusive('\n').take(after).collect();
        std::fs::remove_file(out).unwrap();
        std::fs::write(partial(out), keep).unwrap();
    }
    assert!(!out.exists(), "a killed run leaves only OUT.partial");
    let total = count_lines(full);
    assert!(count_lines(&partial(out)) < total, "{args:?}: killed after every line was written; the test needs a longer run");
    use std::io::Write;
    std::fs::OpenOptions::new().append(true).open(partial(out)).unwrap().write_all(b"{\"frame\": \"seq00").unwrap();
    // without --resume the lines are not thrown away
    let o = bin().args(args).arg("--out").arg(out).output().unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--resume"), "{}", String::from_utf8_lossy(&o.stderr));
    run_ok(args, out, &["--resume"]);
    assert!(!partial(out).exists());
    let (a, b) = (std::fs::read_to_string(full).unwrap(), std::fs::read_to_string(out).unwrap());
    assert_eq!(a.lines().count(), total);
    assert!(a == b, "{args:?}: the resumed run differs from the unbroken one\nunbroken:\n{a}\nresumed:\n{b}");
    // resuming a finished run changes nothing
    run_ok(args, out, &["--resume"]);
    assert_eq!(std::fs::read_to_string(out).unwrap(), a);
}

#[test]
fn lift_killed_and_resumed_equals_an_unbroken_run() {
    let dir = common::scratch("resume", "lift");
    let ds = dir.join("ds");
    let o = bin().args(["synth-keypoints", "--frames", "60", "--seq-len", "20", "--noise-px", "1.5", "--seed", "4", "--out"]).arg(&ds).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let ds = ds.to_str().unwrap().to_string();
    for (mode, batch) in [("online", "1"), ("single", "4")] {
        let args = ["lift", ds.as_str(), "--mode", mode, "--batch", batch, "--k", "8", "--steps", "6", "--backend", "cpu"];
        let full = dir.join(format!("{mode}-full.jsonl"));
        run_ok(&args, &full, &[]);
        // single-frame batches of 4: a kill after 6 lines leaves a half-done batch
        kill_and_resume(&args, &full, &dir.join(format!("{mode}.jsonl")), 6);
    }
}

/// A rendered set of 2 sequences of 4 frames (None without a GPU adapter for the renderer).
fn rendered_set(dir: &Path) -> Option<PathBuf> {
    robokeygen::gpu::context_or_skip("resume").unwrap()?;
    let set = dir.join("set");
    run_ok(&["synth", "--camera", "xbox62", "--frames", "8", "--seq-len", "4", "--seed", "5"], &set, &[]);
    Some(set)
}

#[test]
fn detect_and_estimate_killed_and_resumed_equal_unbroken_runs() {
    let dir = common::scratch("resume", "rgb");
    let Some(set) = rendered_set(&dir) else { return };
    let set = set.to_str().unwrap().to_string();
    for cmd in ["detect", "estimate"] {
        for mode in ["online", "single"] {
            let args = [cmd, set.as_str(), "--mode", mode, "--backend", "cpu"];
            let full = dir.join(format!("{cmd}-{mode}-full.jsonl"));
            run_ok(&args, &full, &[]);
            kill_and_resume(&args, &full, &dir.join(format!("{cmd}-{mode}.jsonl")), 3);
        }
    }
}

/// Every file under `dir` (relative names, sorted); folders being written may vanish.
fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(rd) = std::fs::read_dir(&d) else { continue };
        for p in rd.flatten().map(|e| e.path()) {
            if p.is_dir() {
                stack.push(p);
            } else if let Ok(r) = p.strip_prefix(dir) {
                out.push(r.to_path_buf());
            }
        }
    }
    out.sort();
    out
}

fn files_of(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    walk(dir).into_iter().map(|n| (n.clone(), std::fs::read(dir.join(&n)).unwrap())).collect()
}

/// Frame JSONs written (a frame's JSON is written last).
fn frames_written(dir: &Path) -> usize {
    walk(dir).iter().filter(|n| n.parent().is_some_and(|p| !p.as_os_str().is_empty()) && n.extension().is_some_and(|e| e == "json") && !n.ends_with("_camera_settings.json")).count()
}

#[test]
fn synth_killed_and_resumed_equals_an_unbroken_run() {
    let dir = common::scratch("resume", "synth");
    if robokeygen::gpu::context_or_skip("resume synth").unwrap().is_none() {
        return;
    }
    let args = ["synth", "--camera", "xbox62", "--frames", "6", "--seq-len", "3", "--seed", "8"];
    let full = dir.join("full");
    run_ok(&args, &full, &[]);
    let out = dir.join("killed");
    if !run_killed(&args, &out, || frames_written(&out) >= 2) {
        // finished first: take back its last sequence's frames, as a kill would have
        for f in 0..3 {
            std::fs::remove_file(out.join(format!("seq0001/{f:06}.json"))).unwrap();
        }
    }
    let o = bin().args(args).arg("--out").arg(&out).output().unwrap();
    assert_eq!(o.status.code(), Some(1), "an existing set needs --resume");
    assert!(String::from_utf8_lossy(&o.stderr).contains("--resume"));
    let o = bin().args(["synth", "--camera", "xbox62", "--frames", "6", "--seq-len", "3", "--seed", "9", "--resume", "--out"]).arg(&out).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1));
    assert!(err.contains("synth.json") && err.contains("seed"), "other settings are refused: {err}");
    run_ok(&args, &out, &["--resume"]);
    let (a, b) = (files_of(&full), files_of(&out));
    assert_eq!(a.len(), b.len());
    for ((na, da), (nb, db)) in a.iter().zip(&b) {
        assert_eq!(na, nb);
        assert!(da == db, "{} differs after resuming", na.display());
    }
}

