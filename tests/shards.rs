//! Sharded batch runs: `synth`, `lift`, `detect` and `estimate` with `--shard I/N`, three
//! shards as three processes at once writing into one shared folder, give together exactly
//! what the unsharded run gives, file for file and line for line; `merge` joins the
//! per-sequence files into the unsharded one-file output. Bad `--shard` values are usage
//! errors that say what was expected.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

const N: usize = 3;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_robokeygen"))
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Runs `args --shard I/N` for every I at once (as a job array would), each to success.
fn run_shards(args: &[&str]) {
    let children: Vec<_> = (0..N)
        .map(|i| {
            let child = bin().args(args).arg("--shard").arg(format!("{i}/{N}")).stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap();
            (i, child)
        })
        .collect();
    for (i, c) in children {
        let o = c.wait_with_output().unwrap();
        assert!(o.status.success(), "{args:?} --shard {i}/{N}: {}", String::from_utf8_lossy(&o.stderr));
    }
}

/// Every file under `dir` by relative name, with its bytes.
fn tree(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(p.strip_prefix(dir).unwrap().to_path_buf(), std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

fn assert_same_tree(a: &Path, b: &Path, what: &str) {
    let (ta, tb) = (tree(a), tree(b));
    assert_eq!(ta.keys().collect::<Vec<_>>(), tb.keys().collect::<Vec<_>>(), "{what}: the same files");
    for (name, bytes) in &ta {
        assert!(bytes == &tb[name], "{what}: {} differs", name.display());
    }
}

#[test]
fn three_shards_together_equal_the_unsharded_run() {
    let dir = common::scratch("shards", "runs");
    if robokeygen::gpu::context_or_skip("shards").unwrap().is_none() {
        return;
    }
    let cam = dir.join("small.json");
    std::fs::write(&cam, r#"{"fx": 262.5, "fy": 262.5, "cx": 160.0, "cy": 120.0, "width": 320, "height": 240}"#).unwrap();
    // 4 sequences of 2 frames: shards of 1, 1 and 2 sequences
    let synth = ["synth", "--camera", s(&cam), "--frames", "8", "--seq-len", "2", "--seed", "31", "--renderers", "1", "--out"];
    let full = dir.join("set-full");
    common::run_bin(&[&synth[..], &[s(&full)]].concat());
    let set = dir.join("set-sharded");
    run_shards(&[&synth[..], &[s(&set)]].concat());
    assert_same_tree(&full, &set, "synth");
    // a shard's sequences are not rendered twice by mistake
    let o = bin().args([&synth[..], &[s(&set), "--shard", "1/3"]].concat()).output().unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("sequences of shard 1/3"), "{}", String::from_utf8_lossy(&o.stderr));

    let commands: [&[&str]; 3] = [
        &["lift", s(&set), "--mode", "online", "--k", "4", "--steps", "4", "--backend", "cpu"],
        &["detect", s(&set), "--mode", "online", "--backend", "cpu"],
        &["estimate", s(&set), "--mode", "online", "--backend", "cpu"],
    ];
    for args in commands {
        let cmd = args[0];
        let one = dir.join(format!("{cmd}.jsonl"));
        common::run_bin(&[args, &["--out", s(&one)]].concat());
        let per_seq = dir.join(format!("{cmd}-shards"));
        run_shards(&[args, &["--per-sequence", "--out", s(&per_seq)]].concat());
        let names: Vec<String> = tree(&per_seq).keys().map(|p| p.display().to_string()).collect();
        assert_eq!(names, ["seq0000.jsonl", "seq0001.jsonl", "seq0002.jsonl", "seq0003.jsonl"], "{cmd}: one finished file per sequence, nothing else");
        let merged = dir.join(format!("{cmd}-merged.jsonl"));
        common::run_bin(&["merge", s(&set), s(&per_seq), "--out", s(&merged)]);
        let (a, b) = (std::fs::read_to_string(&one).unwrap(), std::fs::read_to_string(&merged).unwrap());
        assert_eq!(a.lines().count(), 8, "{cmd}: one line per frame");
        assert!(a == b, "{cmd}: the shards differ from the unsharded run\nunsharded:\n{a}\nshards merged:\n{b}");
    }

    // one-file shards, concatenated in shard order, are the unsharded file too
    let lift = commands[0];
    let parts: Vec<PathBuf> = (0..N).map(|i| dir.join(format!("lift-part{i}.jsonl"))).collect();
    for (i, p) in parts.iter().enumerate() {
        common::run_bin(&[lift, &["--shard", &format!("{i}/{N}"), "--out", s(p)]].concat());
    }
    let joined: String = parts.iter().map(|p| std::fs::read_to_string(p).unwrap()).collect();
    assert_eq!(joined, std::fs::read_to_string(dir.join("lift.jsonl")).unwrap(), "lift: one-file shards concatenated");

    // merge refuses a folder with a sequence missing or unfinished, naming the file
    let per_seq = dir.join("lift-shards");
    std::fs::rename(per_seq.join("seq0002.jsonl"), per_seq.join("seq0002.jsonl.partial")).unwrap();
    let o = bin().args(["merge", s(&set), s(&per_seq), "--out", s(&dir.join("m.jsonl"))]).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.code() == Some(1) && err.contains("seq0002.jsonl.partial") && err.contains("--resume"), "{err}");
    assert!(!dir.join("m.jsonl").exists());
    // and a per-sequence run does not overwrite that unfinished file without --resume
    let o = bin().args([lift, &["--per-sequence", "--out", s(&per_seq)]].concat()).output().unwrap();
    assert!(o.status.code() == Some(1) && String::from_utf8_lossy(&o.stderr).contains("--resume"), "{}", String::from_utf8_lossy(&o.stderr));
    std::fs::remove_file(per_seq.join("seq0002.jsonl.partial")).unwrap();
    let o = bin().args(["merge", s(&set), s(&per_seq), "--out", s(&dir.join("m.jsonl"))]).output().unwrap();
    assert!(String::from_utf8_lossy(&o.stderr).contains("seq0002.jsonl: missing"), "{}", String::from_utf8_lossy(&o.stderr));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_shard_values_are_usage_errors_that_say_what_was_expected() {
    let dir = common::scratch("shards", "bad");
    let ds = common::dream_fixture();
    let out = dir.join("out.jsonl");
    let runs: [Vec<&str>; 4] = [
        vec!["synth", "--frames", "2", "--out", s(&dir)],
        vec!["lift", s(&ds), "--out", s(&out)],
        vec!["detect", s(&ds), "--out", s(&out)],
        vec!["estimate", s(&ds), "--out", s(&out)],
    ];
    for args in &runs {
        for (bad, says) in [("0/0", "at least 1"), ("3/3", "out of range"), ("a/b", "expected I/N"), ("2", "expected I/N")] {
            let o = bin().args(args).args(["--shard", bad]).output().unwrap();
            let err = String::from_utf8_lossy(&o.stderr);
            assert_eq!(o.status.code(), Some(2), "{args:?} --shard {bad}: {err}");
            assert!(err.contains("--shard") && err.contains(says), "{args:?} --shard {bad}: {err}");
        }
    }
    assert!(!out.exists() && std::fs::read_dir(&dir).unwrap().count() == 0, "nothing written");
    // a per-sequence run needs a folder of sequence folders
    let o = bin().args(["lift", s(&ds.join("seq00")), "--per-sequence", "--out", s(&dir.join("o"))]).output().unwrap();
    assert!(o.status.code() == Some(1) && String::from_utf8_lossy(&o.stderr).contains("folder of sequence folders"), "{}", String::from_utf8_lossy(&o.stderr));
}
