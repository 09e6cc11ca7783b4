//! Metrics (DREAM's AUC, ADD, summary), prediction lines, and evaluate() on the fixture.

mod common;
use common::{dream_fixture, scratch};

use glam::DVec3;
use robokeygen::data::dream::{read_frame, scan_dataset, LengthUnit};
use robokeygen::data::preds::{read_predictions, Prediction};
use robokeygen::data::resume::PredictionWriter;
use robokeygen::eval::{add, auc, evaluate, Summary};
use robokeygen::robot::{PackageMap, RobotModel};


const INF: f64 = f64::INFINITY;


/// DREAM's loop, literally: 10^4 thresholds, a scan of all frames at each.
fn naive_auc(adds: &[f64], max: f64) -> f64 {
    let n = (max / 1e-5).ceil() as usize;
    let counts: Vec<f64> = (0..n).map(|i| adds.iter().filter(|&&a| a <= i as f64 * 1e-5).count() as f64 / adds.len() as f64).collect();
    let trapz: f64 = counts.windows(2).map(|w| 0.5 * (w[0] + w[1]) * 1e-5).sum();
    100.0 * trapz / max
}

#[test]
fn add_is_the_mean_distance() {
    let gt = [DVec3::ZERO, DVec3::X, DVec3::new(0.0, 0.0, 5.0)];
    let pred = [DVec3::new(0.0, 3.0, 4.0), DVec3::X, DVec3::new(0.0, 0.0, 4.0)];
    assert!((add(&pred, &gt) - 2.0).abs() < 1e-15);
}

#[test]
fn auc_extremes_and_a_hand_computed_case() {
    // Perfect: DREAM's thresholds stop at 0.1 - 1e-5, so the area is 9999 steps of 10^4.
    assert!((auc(&[0.0; 7], 0.1) - 99.99).abs() < 1e-9, "{}", auc(&[0.0; 7], 0.1));
    assert_eq!(auc(&[INF, INF], 0.1), 0.0);
    assert_eq!(auc(&[], 0.1), 0.0);
    assert_eq!(auc(&[0.5, 0.2], 0.1), 0.0);
    // One frame at 0.025001 m (first counted at threshold 2501e-5), one miss:
    // counts 0.5 at thresholds 2501..9999 (7499 of them); trapezoid = 1e-5 * (7499 * 0.5 - 0.25).
    let a = auc(&[0.025001, INF], 0.1);
    assert!((a - 37.4925).abs() < 1e-9, "{a}");
    // NaN counts as a miss.
    assert_eq!(auc(&[0.025001, f64::NAN], 0.1), a);
}

#[test]
fn sweep_equals_dreams_loop() {
    let mut state = 7u64;
    let mut next = || {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let adds: Vec<f64> = (0..40).map(|i| if i % 9 == 0 { INF } else { next() * 0.13 }).collect();
    for max in [0.1, 0.05, 0.123456] {
        let (fast, slow) = (auc(&adds, max), naive_auc(&adds, max));
        assert!((fast - slow).abs() < 1e-9, "max {max}: {fast} vs {slow}");
    }
}

#[test]
fn summary_counts_misses() {
    let s = Summary::from_adds(&[0.01, 0.02, INF, 0.03]);
    assert_eq!((s.frames, s.misses), (4, 1));
    assert!((s.median - 0.025).abs() < 1e-15, "{}", s.median);
    assert!((s.mean - 0.02).abs() < 1e-15, "{}", s.mean);
    assert!((s.auc - naive_auc(&[0.01, 0.02, INF, 0.03], 0.1)).abs() < 1e-9);
    // Most frames missed: the median is a miss; the mean still covers the answered one.
    let s = Summary::from_adds(&[INF, 0.04, f64::NAN]);
    assert_eq!(s.misses, 2);
    assert_eq!(s.median, INF);
    assert!((s.mean - 0.04).abs() < 1e-15);
    let j = s.to_json();
    assert_eq!(j["median_m"], serde_json::Value::Null);
    assert_eq!(j["frames"], 3);
    assert_eq!(j["misses"], 2);
    let text = s.to_string();
    assert!(text.contains("2 missed") && text.contains("inf") && text.contains("0.0400 m"), "{text}");
    let none = Summary::from_adds(&[INF]);
    assert!(none.mean.is_nan() && none.auc == 0.0);
    assert_eq!(none.to_json()["mean_m"], serde_json::Value::Null);
}

#[test]
fn prediction_lines_round_trip_in_order() {
    let dir = scratch("eval", "preds");
    let path = dir.join("preds.jsonl");
    let pose = glam::DAffine3::from_rotation_translation(glam::DQuat::from_rotation_y(0.7) * glam::DQuat::from_rotation_x(-2.0), DVec3::new(0.1, 0.2, 1.5));
    // Names out of alphabetical order, to see the order kept.
    let joints = vec![("j_b".to_string(), 0.5), ("j_a".to_string(), -1.25)];
    let kps = vec![("z".to_string(), DVec3::new(1.0, 2.0, 3.0)), ("a".to_string(), DVec3::new(-1.0, 0.5, 1.0 / 3.0))];
    let mut p = Prediction::from_pose("seq00/000001", &pose, joints.clone(), kps);
    p.spread_m = Some(0.004);
    p.residual_px = Some(1.5);
    p.ms = Some(vec![("sampler".into(), 3.0), ("fit".into(), 0.25)]);
    let q = Prediction::failed("seq00/000002", "no keypoints");
    {
        let mut w = PredictionWriter::create(&path).unwrap();
        w.write(&p).unwrap();
        w.write(&q).unwrap();
        let mut bad = p.clone();
        bad.spread_m = Some(f64::NAN);
        let msg = format!("{:#}", w.write(&bad).unwrap_err());
        assert!(msg.contains("spread_m") && msg.contains("preds.jsonl"), "{msg}");
    }
    let text = std::fs::read_to_string(&path).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 2);
    assert!(lines[0].starts_with(r#"{"frame":"seq00/000001","ok":true,"pose":{"quaternion_xyzw":["#), "{}", lines[0]);
    assert!(lines[0].contains(r#""joints":{"j_b":0.5,"j_a":-1.25}"#), "{}", lines[0]);
    assert!(lines[0].contains(r#""ms":{"sampler":3.0,"fit":0.25}"#), "{}", lines[0]);
    assert_eq!(lines[1], r#"{"frame":"seq00/000002","ok":false,"error":"no keypoints"}"#);
    let back = read_predictions(&path).unwrap();
    assert_eq!(back, vec![p.clone(), q]);
    assert!(back[0].pose().unwrap().abs_diff_eq(pose, 1e-14));
    assert_eq!(back[0].joint("j_a"), Some(-1.25));
    // Appending keeps what is there; a cut-short last line (a killed run) is skipped.
    PredictionWriter::append(&path).unwrap().write(&Prediction::failed("seq00/000003", "x")).unwrap();
    std::fs::write(&path, format!("{}{}", std::fs::read_to_string(&path).unwrap(), r#"{"frame": "seq00/00"#)).unwrap();
    assert_eq!(read_predictions(&path).unwrap().len(), 3);
    // A broken line elsewhere names its line number.
    std::fs::write(&path, format!("\n{}\n{{\"frame\": 3}}\n", lines[1])).unwrap();
    let msg = format!("{:#}", read_predictions(&path).unwrap_err());
    assert!(msg.contains("preds.jsonl: line 3"), "{msg}");
    std::fs::write(&path, r#"{"frame":"a","ok":true,"joints":{"j":1,"j":2}}"#.to_string() + "\n").unwrap();
    let msg = format!("{:#}", read_predictions(&path).unwrap_err());
    assert!(msg.contains("line 1") && msg.contains("twice"), "{msg}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn evaluate_on_the_fixture() {
    let root = dream_fixture();
    let robot = RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default()).unwrap();
    let names = &robot.keypoints.metric_names;
    let ds = scan_dataset(&root).unwrap();
    let dir = scratch("eval", "evaluate");
    let path = dir.join("preds.jsonl");
    // Perfect predictions: the ground truth itself, through the prediction format.
    let mut w = PredictionWriter::create(&path).unwrap();
    for (_, fr) in ds.frames() {
        let f = read_frame(&fr.path, LengthUnit::M).unwrap();
        let kps = names.iter().map(|n| (n.clone(), f.keypoint(n).unwrap().location.unwrap())).collect();
        w.write(&Prediction::from_pose(&fr.name, &f.pose().unwrap(), f.joints.clone(), kps)).unwrap();
    }
    drop(w);
    let (s, per_frame) = evaluate(&root, &path, LengthUnit::M, names).unwrap();
    assert_eq!((s.frames, s.misses), (10, 0));
    assert!((s.auc - 99.99).abs() < 1e-9, "{}", s.auc);
    assert_eq!(s.median, 0.0);
    assert_eq!(per_frame.len(), 10);
    assert_eq!(per_frame[5].0, "seq01/000000");

    // One frame off by 2 cm on every keypoint, one failed, one absent.
    let mut preds = read_predictions(&path).unwrap();
    for kp in preds[0].keypoints.as_mut().unwrap() {
        kp.1[2] += 0.02;
    }
    preds[1] = Prediction::failed(&preds[1].frame, "lost");
    preds.remove(2);
    let mut w = PredictionWriter::create(&path).unwrap();
    for p in &preds {
        w.write(p).unwrap();
    }
    drop(w);
    let (s, per_frame) = evaluate(&root, &path, LengthUnit::M, names).unwrap();
    assert_eq!((s.frames, s.misses), (10, 2));
    assert!((per_frame[0].1 - 0.02).abs() < 1e-12, "{}", per_frame[0].1);
    assert_eq!(per_frame[1].1, INF);
    assert_eq!(per_frame[2].1, INF);
    let want = naive_auc(&per_frame.iter().map(|p| p.1).collect::<Vec<_>>(), 0.1);
    assert!((s.auc - want).abs() < 1e-9);

    // A prediction for a frame the dataset does not have.
    let mut w = PredictionWriter::append(&path).unwrap();
    w.write(&Prediction::failed("seq07/000000", "x")).unwrap();
    drop(w);
    let msg = format!("{:#}", evaluate(&root, &path, LengthUnit::M, names).unwrap_err());
    assert!(msg.contains("seq07/000000") && msg.contains("preds.jsonl"), "{msg}");
    // An ok prediction without a metric keypoint.
    let mut p = preds[0].clone();
    p.keypoints.as_mut().unwrap().retain(|(n, _)| n != "panda_hand");
    PredictionWriter::create(&path).unwrap().write(&p).unwrap();
    let msg = format!("{:#}", evaluate(&root, &path, LengthUnit::M, names).unwrap_err());
    assert!(msg.contains("panda_hand") && msg.contains(&p.frame), "{msg}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The AUC's bootstrap resamples whole sequences: sequences that all score alike leave no
/// spread however many frames they have, and one sequence's frames count as one draw.
#[test]
fn the_auc_interval_resamples_whole_sequences() {
    use robokeygen::eval::spread::auc_spread;
    let frames = |seqs: usize, per: usize, add: &dyn Fn(usize) -> f64| -> Vec<(String, f64)> {
        (0..seqs).flat_map(|s| (0..per).map(move |f| (format!("seq{s:04}/{f:06}"), add(s)))).collect::<Vec<_>>()
    };
    // every sequence at 1 cm: no spread, the interval is the AUC itself
    let same = auc_spread(&frames(20, 5, &|_| 0.01)).unwrap();
    assert_eq!(same.sequences, 20);
    assert!(same.sd < 1e-9 && (same.lo - same.hi).abs() < 1e-9 && (same.lo - 90.0).abs() < 0.01, "{same:?}");
    // half the sequences right (1 cm), half wholly wrong (missed): the AUC is 45, and with
    // 20 sequences its interval is wide (binomial: sd 100 * 0.9 * sqrt(0.25 / 20) = 10).
    let half = frames(20, 5, &|s| if s % 2 == 0 { 0.01 } else { f64::INFINITY });
    let h = auc_spread(&half).unwrap();
    assert!((h.sd - 10.0).abs() < 2.0 && h.lo < 35.0 && h.hi > 55.0, "{h:?}");
    // the same frames, each its own sequence: 100 draws, so the interval narrows by sqrt(5)
    let single: Vec<(String, f64)> = half.iter().enumerate().map(|(i, (_, a))| (format!("{i:06}"), *a)).collect();
    let s = auc_spread(&single).unwrap();
    assert_eq!(s.sequences, 100);
    assert!(s.sd < 0.6 * h.sd, "{s:?} against {h:?}");
    // one sequence: nothing to resample
    assert!(auc_spread(&frames(1, 5, &|_| 0.01)).is_none());
}
