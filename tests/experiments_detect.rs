//! `experiments detect` and `experiments estimate` on a tiny set (2 frames, one camera):
//! the reports and their JSON are written with one row per camera and mode (and the
//! estimate report's floor row).

mod common;

use common::run_bin as run;

#[test]
fn tiny_detect_and_estimate_reports() {
    if robokeygen::gpu::context_or_skip("experiments detect").unwrap().is_none() {
        return;
    }
    let dir = common::scratch("experiments-detect", "tiny");
    let work = dir.join("work");
    let (w, d, e) = (work.to_str().unwrap(), dir.join("detect.md"), dir.join("estimate.md"));
    run(&["experiments", "detect", "--frames", "2", "--seq-len", "2", "--cameras", "xbox62", "--work-dir", w, "--out", d.to_str().unwrap()]);
    let md = std::fs::read_to_string(&d).unwrap();
    assert!(md.contains("| xbox62 | single |") && md.contains("| xbox62 | online |"), "{md}");
    assert!(md.contains("GFLOP/s") && md.contains("### xbox62, online"));
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(d.with_extension("json")).unwrap()).unwrap();
    assert_eq!(json["rows"].as_array().unwrap().len(), 2);
    run(&["experiments", "estimate", "--frames", "2", "--seq-len", "2", "--cameras", "xbox62", "--gpu-seqs", "1", "--work-dir", w, "--out", e.to_str().unwrap()]);
    let md = std::fs::read_to_string(&e).unwrap();
    assert!(md.contains("| xbox62 | single-frame | cpu | 2 |") && md.contains("| xbox62 | online | gpu, first 1 sequences | 2 |"), "{md}");
    assert!(md.contains("*paper"));
    // the detector's floor: its online keypoints refined from the truth, one row per camera
    assert!(md.contains("| xbox62 | online, floor: detected 2D refined from the truth | cpu | 2 |"), "{md}");
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(e.with_extension("json")).unwrap()).unwrap();
    let rows = json["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 5);
    assert!(rows[4]["fps"].is_null() && rows[4]["auc"].as_f64().is_some(), "{:?}", rows[4]);
    // by camera-to-base distance: each row's frames fall in bands that hold them all
    assert!(md.contains("## By camera-to-base distance") && md.contains("| xbox62 | online | "), "{md}");
    for r in rows {
        let bands = r["bands"].as_array().unwrap();
        assert!(!bands.is_empty(), "{r:?}");
        assert_eq!(bands.iter().map(|b| b["frames"].as_u64().unwrap()).sum::<u64>(), r["frames"].as_u64().unwrap(), "{r:?}");
    }
}
