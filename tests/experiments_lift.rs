//! `robokeygen experiments lift` on a tiny configuration (a few frames, networks trained for
//! two steps), so that the command behind docs/results-lift.md cannot rot. Also the three
//! training commands it needs, and `lift` with the baselines' flags.

mod common;

use std::path::Path;
use std::process::Command;

fn robokeygen(args: &[&str]) {
    let out = Command::new(env!("CARGO_BIN_EXE_robokeygen")).args(args).output().expect("runs");
    assert!(out.status.success(), "robokeygen {args:?} failed:\n{}", String::from_utf8_lossy(&out.stderr));
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn experiments_lift_tiny_writes_every_table_and_plot() {
    let dir = common::scratch("experiments-lift", "tiny");
    let tiny = ["--steps", "2", "--batch", "16", "--hidden", "32", "--ckpt-every", "1"];
    let reg = dir.join("regress");
    robokeygen(&[&["train-regress", "--out", s(&reg), "--work-dir", s(&dir.join("w-reg"))][..], &tiny].concat());
    let nccs = dir.join("nccs");
    robokeygen(&[&["train-lift", "--camera", "train65", "--time-dim", "16", "--out", s(&nccs), "--work-dir", s(&dir.join("w-n"))][..], &tiny].concat());
    let pix = dir.join("pixels");
    robokeygen(&[&["train-lift", "--camera", "train65", "--cond", "pixels", "--time-dim", "16", "--out", s(&pix), "--work-dir", s(&dir.join("w-p"))][..], &tiny].concat());
    let cfg: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(pix.join("lift.json")).unwrap()).unwrap();
    assert_eq!(cfg["cond"]["space"], "pixels", "the raw-pixel model records its condition space");

    // a model kept out of the tree: only its lift.json, whose recorded command remakes it
    std::fs::remove_file(pix.join("lift.safetensors")).unwrap();

    let out = dir.join("docs/results-lift.md");
    robokeygen(&[
        "experiments", "lift", "--out", s(&out), "--work-dir", s(&dir.join("work")), "--frames", "4", "--seq-len", "2", "--k", "2", "--steps", "2",
        "--ks", "1,2", "--starts", "1,2", "--ode-rtol", "1e-2", "--ode-atol", "1e-2",
        "--regressor", s(&reg), "--single-nccs", s(&nccs), "--single-pixels", s(&pix),
    ]);
    assert!(pix.join("lift.safetensors").is_file(), "experiments lift did not regenerate the missing single-camera model");
    let md = std::fs::read_to_string(&out).unwrap();
    for section in ["## A.", "## B.", "## C.", "## D.", "## E.", "## F.", "## Targets"] {
        assert!(md.contains(section), "report lacks {section}:\n{md}");
    }
    for row in ["regression + refine", "optimisation only, R = 2", "w/o NCCS (raw pixels) + refine", "ODE (Dormand-Prince), online", "K = 2", "known joints, online", "*paper: regression*"] {
        assert!(md.contains(row), "report lacks the row {row:?}");
    }
    let js: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.with_extension("json")).unwrap()).unwrap();
    let rows = js["rows"].as_array().unwrap();
    let measured: Vec<_> = rows.iter().filter(|r| r["paper"] == false).collect();
    // A: 2 cams x 2 conds x (oracle + 5 + 2 starts) = 32; B: 4 cams x 4 = 16; C: 5; D: 2; E: 9.
    assert_eq!(measured.len(), 32 + 16 + 5 + 2 + 9, "one row per configuration");
    for r in &measured {
        assert_eq!(r["frames"], 4, "every measured row covers the 4 test frames: {r}");
        let auc = r["auc"].as_f64().unwrap();
        assert!((0.0..=100.0).contains(&auc), "AUC in range: {r}");
    }
    // F: the stage errors on both rs70 sets, every figure a finite distance.
    let stages = js["stages"].as_array().unwrap();
    assert_eq!(stages.len(), 2, "Table F covers the exact and the noisy rs70 set");
    for st in stages {
        assert_eq!(st["errors"]["frames"], 4, "{st}");
        for key in ["candidate", "best_candidate", "mean", "add_net_mean", "add_ik_truth"] {
            let v = st["errors"][key].as_f64().unwrap_or(f64::NAN);
            assert!(v.is_finite() && v >= 0.0, "Table F {key}: {st}");
        }
        assert!(st["errors"]["best_candidate"].as_f64() <= st["errors"]["candidate"].as_f64().map(|c| c + 1e-12), "the best candidate is no worse than the median one: {st}");
    }
    for png in ["results-lift-k.png", "results-lift-add.png"] {
        let img = image::open(dir.join("docs").join(png)).unwrap();
        assert_eq!((img.width(), img.height()), (900, 560));
    }

    // experiments stages on the same sets: one row per setting and set, every ratio to the
    // baseline's time, and the targets section
    let stages_md = dir.join("docs/results-stages.md");
    robokeygen(&["experiments", "stages", "--out", s(&stages_md), "--work-dir", s(&dir.join("work")), "--frames", "4", "--seq-len", "2", "--cameras", "rs70"]);
    let md = std::fs::read_to_string(&stages_md).unwrap();
    assert!(md.contains("## Targets") && md.contains("optimisation only, R = 20") && md.contains("online, every frame lifted, K = 1, 1 steps"), "{md}");
    // each target is also checked against the default
    assert_eq!(md.matches("| the default: ").count(), 4, "{md}");
    let rows: Vec<serde_json::Value> = serde_json::from_str(&std::fs::read_to_string(stages_md.with_extension("json")).unwrap()).unwrap();
    assert_eq!(rows.len(), 2 * 37, "37 settings on the exact and the noisy set");
    for r in &rows {
        let auc = r["auc"].as_f64().unwrap();
        assert!((0.0..=100.0).contains(&auc), "{r}");
        // every row carries the time of the baseline run beside it
        let b = r["baseline_ms"].as_f64().unwrap_or(f64::NAN);
        assert!(b.is_finite() && b > 0.0, "{r}");
    }

    // --repeats: every run's ratio is kept, and the row is the median run
    let rep_md = dir.join("docs/results-stages-repeats.md");
    robokeygen(&["experiments", "stages", "--out", s(&rep_md), "--work-dir", s(&dir.join("work")), "--frames", "4", "--seq-len", "2", "--cameras", "rs70", "--only", "tracked within 3 px", "--repeats", "3"]);
    let rows: Vec<serde_json::Value> = serde_json::from_str(&std::fs::read_to_string(rep_md.with_extension("json")).unwrap()).unwrap();
    assert_eq!(rows.len(), 2 * 2, "the baseline and the online default on each set");
    for r in &rows {
        let mut ratios: Vec<f64> = r["ratios"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
        assert_eq!(ratios.len(), 3, "{r}");
        ratios.sort_by(f64::total_cmp);
        let total = r["ms"].as_array().unwrap().iter().find(|x| x[0] == "total").unwrap()[1].as_f64().unwrap();
        let ratio = total / r["baseline_ms"].as_f64().unwrap();
        assert!((ratio - ratios[1]).abs() < 1e-12, "the row is the median run: {ratio} against {ratios:?}");
    }
    assert!(std::fs::read_to_string(&rep_md).unwrap().contains("(runs: "));
}

/// `experiments targets` (the command behind docs/results.md and docs/results-unseen.md) on
/// a few frames of the camera no test set uses, with the shipped weights (and a two-step
/// regression baseline): the seeds follow
/// --seed-base, and every target row is there for the camera.
#[test]
fn experiments_targets_tiny_checks_every_target_on_a_new_camera() {
    let dir = common::scratch("experiments-lift", "targets");
    // the regression baseline is not tracked (an absent one would be retrained for an hour)
    let reg = dir.join("regress");
    robokeygen(&["train-regress", "--out", s(&reg), "--work-dir", s(&dir.join("w-reg")), "--steps", "2", "--batch", "16", "--hidden", "32", "--ckpt-every", "1"]);
    let out = dir.join("results-unseen.md");
    robokeygen(&["experiments", "targets", "--out", s(&out), "--work-dir", s(&dir.join("work")), "--frames", "4", "--seq-len", "2", "--cameras", "fhd81", "--seed-base", "9000", "--skip-bench", "--regressor", s(&reg)]);
    let md = std::fs::read_to_string(&out).unwrap();
    assert!(md.contains("seeds 9000 + 1000*(camera index)+1"), "{md}");
    let rows = md.lines().filter(|l| l.starts_with("| fhd81 | ") && (l.ends_with("| yes |") || l.ends_with("| **no** |"))).count();
    assert_eq!(rows, 11, "one row per target:\n{md}");
    assert!(md.contains("online >= the oracle floor + 1"), "{md}");
}

#[test]
fn lift_baseline_flags_run_on_a_dataset() {
    let dir = common::scratch("experiments-lift", "flags");
    let ds = dir.join("ds");
    robokeygen(&["synth-keypoints", "--camera", "rs70", "--frames", "3", "--seq-len", "3", "--seed", "9", "--out", s(&ds)]);
    for extra in [&["--joints-from-dataset"][..], &["--opt-starts", "3"], &["--sampler", "ode", "--ode-rtol", "1e-2", "--ode-atol", "1e-2"]] {
        let preds = dir.join("p.jsonl");
        robokeygen(&[&["lift", s(&ds), "--out", s(&preds), "--k", "2", "--steps", "2"][..], extra].concat());
        let text = std::fs::read_to_string(&preds).unwrap();
        assert_eq!(text.lines().filter(|l| l.contains("\"ok\":true")).count(), 3, "{extra:?}: every frame answered:\n{text}");
        if extra[0] == "--joints-from-dataset" {
            // The answer carries the dataset's joints unchanged: only the pose was fitted.
            for line in text.lines() {
                let p: serde_json::Value = serde_json::from_str(line).unwrap();
                let frame = p["frame"].as_str().unwrap();
                let gt: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(ds.join(format!("{frame}.json"))).unwrap()).unwrap();
                for j in gt["sim_state"]["joints"].as_array().unwrap() {
                    let name = j["name"].as_str().unwrap();
                    let want = j["position"].as_f64().unwrap();
                    let got = p["joints"][name].as_f64().unwrap();
                    assert!((got - want).abs() < 1e-9, "{frame} {name}: {got} vs the dataset's {want}");
                }
            }
        }
    }
}
