//! `robokeygen adapt`: a rendered clip with its joints, adapted on its first frames at a
//! budget of a step per network; the held-out frames are never read, the starting weights
//! are left as they were, and what it cannot do is a clear error.

mod common;

use common::{run_bin, run_err, scratch};
use std::path::Path;

fn sha(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap()
}

#[test]
fn adapt_trains_on_the_first_frames_only_and_writes_new_weights() {
    if robokeygen::gpu::context_or_skip("adapt").unwrap().is_none() {
        return;
    }
    let dir = scratch("adapt", "clip");
    let clip = dir.join("clip");
    let weights = concat!(env!("CARGO_MANIFEST_DIR"), "/weights/panda");
    run_bin(&["synth", "--camera", "xbox62", "--frames", "5", "--seq-len", "5", "--seed", "4", "--no-msaa", "--out", clip.to_str().unwrap()]);
    let video = clip.join("seq0000");
    let v = video.to_str().unwrap();
    let out = dir.join("adapted");
    let o = out.to_str().unwrap();
    let before = sha(&Path::new(weights).join("detector.safetensors"));
    let text = run_bin(&["adapt", v, "--weights", weights, "--static", "--holdout", "0.4", "--budget-cpu-min", "0.05", "--rounds", "1", "--variants", "1", "--out", o]);
    assert!(text.contains("3 frames of 5 used"), "{text}");
    let rec: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("adapt.json")).unwrap()).unwrap();
    let used: Vec<&str> = rec["frames_used"].as_array().unwrap().iter().map(|f| f.as_str().unwrap()).collect();
    assert_eq!(used, ["000000", "000001", "000002"]);
    assert_eq!(rec["frames_held_out"].as_u64(), Some(2));
    assert!(rec["calibration"]["translation"].as_array().is_some_and(|t| t.len() == 3), "{rec}");
    assert!(rec["command"].as_str().unwrap().contains("adapt"));
    for f in ["detector.json", "detector.safetensors", "lift.safetensors", "angles.safetensors"] {
        assert!(out.join(f).is_file(), "{f} missing from the adapted weights");
    }
    // new weights; the starting ones untouched
    assert_ne!(sha(&out.join("detector.safetensors")), before);
    assert_eq!(sha(&Path::new(weights).join("detector.safetensors")), before);
    // the frames adaptation saw: the first three, never the held-out two
    let seen = dir.join("adapted.work/video");
    assert!(seen.join("000002.json").exists() && !seen.join("000003.json").exists() && !seen.join("000004.rgb.jpg").exists());
    // the labels are the crops and whole frames of those three frames
    let labelled = dir.join("adapted.work/round0/labels/frames");
    assert!(labelled.join("000002.mask.png").is_file() && !labelled.join("000003.json").exists());
    // the adapted weights estimate the held-out frames
    run_bin(&["estimate", v, "--weights", o, "--mode", "online", "--out", dir.join("est.jsonl").to_str().unwrap()]);

    // a round killed while training resumes on the plan it made, not on one resized from
    // what is left of the budget
    let round = dir.join("adapted.work/round0");
    let read = |p: &Path| -> serde_json::Value { serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap() };
    let plan = read(&round.join("plan.json"));
    let steps_of = |t: &serde_json::Value| -> Vec<u64> { t["training"].as_array().unwrap().iter().map(|n| n["steps"].as_u64().unwrap()).collect() };
    let trained = read(&round.join("trained.json"));
    assert_eq!(plan["steps"].as_array().unwrap().iter().map(|n| n.as_u64().unwrap()).collect::<Vec<_>>()[1], *steps_of(&trained).last().unwrap());
    std::fs::remove_file(round.join("trained.json")).unwrap();
    std::fs::remove_file(dir.join("adapted.work/calib.json")).unwrap();
    std::fs::remove_dir_all(&out).unwrap();
    run_bin(&["adapt", v, "--weights", weights, "--static", "--holdout", "0.4", "--budget-cpu-min", "0.05", "--rounds", "1", "--variants", "1", "--resume", "--out", o]);
    assert_eq!(steps_of(&read(&round.join("trained.json"))), steps_of(&trained));
    assert!(out.join("detector.safetensors").is_file());

    // without joints: the pipeline's own answers label the frames, and no calibration is made
    let o3 = dir.join("no-joints");
    let text = run_bin(&["adapt", v, "--weights", weights, "--joints", "none", "--holdout", "0.4", "--max-residual-px", "50", "--max-spread-m", "10", "--budget-cpu-min", "0.05", "--rounds", "1", "--variants", "1", "--out", o3.to_str().unwrap()]);
    assert!(text.contains("of 3 frames fitted within 50 px"), "{text}");
    let rec: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(o3.join("adapt.json")).unwrap()).unwrap();
    assert!(rec["calibration"].is_null() && rec["rounds"][0]["calibration"].is_null(), "{rec}");
    assert!(o3.join("detector.safetensors").is_file() && !dir.join("no-joints.work/round0/calib.json").exists());
    let e = run_err(&["adapt", v, "--joints", "none", "--max-residual-px", "0", "--budget-cpu-min", "0.05", "--out", dir.join("none2").to_str().unwrap()]);
    assert!(e.contains("fitted no frame"), "{e}");
    let e = run_err(&["calibrate", v, "--static", "--joints", "none", "--out", dir.join("c.json").to_str().unwrap()]);
    assert!(e.contains("--joints none") && e.contains("needs joint readings"), "{e}");

    // clear errors
    let e = run_err(&["adapt", v, "--weights", weights, "--static", "--out", o]);
    assert!(e.contains("adapt.json") && e.contains("another --out"), "{e}");
    let o2 = dir.join("other");
    let o2 = o2.to_str().unwrap();
    let e = run_err(&["adapt", v, "--holdout", "0.4", "--out", o2]);
    assert!(e.contains("--static"), "{e}");
    let e = run_err(&["adapt", v, "--static", "--holdout", "1.5", "--out", o2]);
    assert!(e.contains("--holdout") && e.contains("[0, 1)"), "{e}");
    let e = run_err(&["adapt", v, "--static", "--holdout", "0.9", "--out", o2]);
    assert!(e.contains("at least 2"), "{e}");
    let e = run_err(&["adapt", v, "--static", "--joints", "joints.csv", "--out", o2]);
    assert!(e.contains("joints.csv") && e.contains("cannot read the joint readings"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}
