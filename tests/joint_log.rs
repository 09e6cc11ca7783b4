//! Joint readings from a file (`calibrate --joints FILE`): CSV and JSON lines, matched to
//! frames by timestamp and interpolated; a file that does not fit the robot or the video
//! is a clear error.

mod common;

use common::{dream_fixture, run_bin, run_err, scratch};
use robokeygen::data::joint_log::JointLog;
use robokeygen::robot::{PackageMap, RobotModel};
use std::path::Path;

fn panda() -> RobotModel {
    RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default()).unwrap()
}

const NAMES: [&str; 7] = ["panda_joint1", "panda_joint2", "panda_joint3", "panda_joint4", "panda_joint5", "panda_joint6", "panda_joint7"];

fn write(dir: &Path, name: &str, text: &str) -> std::path::PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn csv_and_ros_joint_states_interpolate_by_time() {
    let dir = scratch("joint_log", "formats");
    let robot = panda();
    // columns in another order than the robot's: read by name
    let mut header: Vec<&str> = NAMES.to_vec();
    header.reverse();
    let row = |t: f64, base: f64| format!("{t},{}", (0..7).rev().map(|j| (base + j as f64 * 0.1).to_string()).collect::<Vec<_>>().join(","));
    let csv = write(&dir, "j.csv", &format!("time,{}\n{}\n{}\n", header.join(","), row(10.0, 0.0), row(12.0, 1.0)));
    let log = JointLog::read(&csv, &robot).unwrap();
    let mid = log.at(11.5).unwrap();
    for (j, q) in mid.iter().enumerate() {
        assert!((q - (0.75 + j as f64 * 0.1)).abs() < 1e-12, "joint {j}: {q}");
    }
    // the same readings as ROS JointState lines (and the `joints` object form)
    let names = serde_json::to_string(&NAMES).unwrap();
    let line = |t: f64, base: f64| format!("{{\"time\": {t}, \"name\": {names}, \"position\": {:?}}}", (0..7).map(|j| base + j as f64 * 0.1).collect::<Vec<_>>());
    let jl = write(&dir, "j.jsonl", &format!("{}\n{}\n", line(10.0, 0.0), line(12.0, 1.0)));
    assert_eq!(JointLog::read(&jl, &robot).unwrap().at(11.5).unwrap(), mid);
    let obj = NAMES.iter().enumerate().map(|(j, n)| format!("\"{n}\": {}", j as f64 * 0.1)).collect::<Vec<_>>().join(", ");
    let jo = write(&dir, "o.jsonl", &format!("{{\"time\": 1, \"joints\": {{{obj}}}}}\n{{\"time\": 2, \"joints\": {{{obj}}}}}\n"));
    assert!((JointLog::read(&jo, &robot).unwrap().at(1.5).unwrap()[3] - 0.3).abs() < 1e-12);
    // half an interval of slack at the ends, no more
    assert!(log.at(9.2).is_ok() && log.at(8.9).is_err());
    let e = format!("{:#}", log.at(13.5).unwrap_err());
    assert!(e.contains("cover 10 to 12"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn joint_files_that_do_not_fit_are_named() {
    let dir = scratch("joint_log", "bad");
    let robot = panda();
    let all = NAMES.join(",");
    let cases: Vec<(&str, String, &str)> = vec![
        ("names.csv", format!("time,{all},panda_finger_joint9\n1,0,0,0,0,0,0,0,0\n2,0,0,0,0,0,0,0,0\n"), "\"panda_finger_joint9\" is not a joint of the robot"),
        ("missing.csv", format!("time,{}\n1,0,0,0,0,0,0\n2,0,0,0,0,0,0\n", NAMES[..6].join(",")), "\"panda_joint7\" is missing"),
        ("count.csv", format!("time,{all}\n1,0,0,0,0,0,0,0\n2,0,0,0,0,0,0\n"), "line 3: 7 values; the header names 8"),
        ("order.csv", format!("time,{all}\n2,0,0,0,0,0,0,0\n1,0,0,0,0,0,0,0\n"), "expected increasing times"),
        ("word.csv", format!("time,{all}\n1,0,0,x,0,0,0,0\n2,0,0,0,0,0,0,0\n"), "column \"panda_joint3\": \"x\" is not a number"),
        ("notime.csv", format!("t,{all}\n1,0,0,0,0,0,0,0\n"), "expected `time`"),
        ("one.csv", format!("time,{all}\n1,0,0,0,0,0,0,0\n"), "at least 2"),
        ("lens.jsonl", "{\"time\": 1, \"name\": [\"panda_joint1\"], \"position\": [0, 1]}\n".into(), "1 names and 2 positions"),
    ];
    for (name, text, want) in cases {
        let p = write(&dir, name, &text);
        let e = format!("{:#}", JointLog::read(&p, &robot).unwrap_err());
        assert!(e.contains(name) && e.contains(want), "{name}: {e}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `calibrate --joints FILE` on frames with timestamps gives the pose `--joints dataset`
/// gives; frames without a timestamp, or outside the readings, are refused by name.
#[test]
fn calibrate_reads_a_joint_file_by_timestamp() {
    let dir = scratch("joint_log", "calibrate");
    let video = dir.join("video");
    std::fs::create_dir_all(&video).unwrap();
    let src = dream_fixture().join("seq00");
    let mut csv = format!("time,{}\n", NAMES.join(","));
    for e in std::fs::read_dir(&src).unwrap() {
        let p = e.unwrap().path();
        std::fs::copy(&p, video.join(p.file_name().unwrap())).unwrap();
    }
    let mut frames: Vec<_> = std::fs::read_dir(&video).unwrap().map(|e| e.unwrap().path()).filter(|p| p.file_name().unwrap().to_str().unwrap().starts_with("0000")).collect();
    frames.sort();
    for (i, p) in frames.iter().enumerate() {
        let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap();
        let t = 100.0 + 0.2 * i as f64;
        v["timestamp"] = serde_json::json!(t);
        let q: Vec<String> = v["sim_state"]["joints"].as_array().unwrap().iter().map(|j| j["position"].as_f64().unwrap().to_string()).collect();
        csv.push_str(&format!("{t},{}\n", q.join(",")));
        std::fs::write(p, serde_json::to_string(&v).unwrap()).unwrap();
    }
    let joints = write(&dir, "joints.csv", &csv);
    let (v, j) = (video.to_str().unwrap(), joints.to_str().unwrap());
    let pose = |out: &str| -> Vec<f64> {
        let x: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out).unwrap()).unwrap();
        x["translation"].as_array().unwrap().iter().chain(x["quaternion_xyzw"].as_array().unwrap()).map(|a| a.as_f64().unwrap()).collect()
    };
    let (a, b) = (dir.join("a.json"), dir.join("b.json"));
    run_bin(&["calibrate", v, "--static", "--bootstrap", "0", "--out", a.to_str().unwrap()]);
    run_bin(&["calibrate", v, "--static", "--bootstrap", "0", "--joints", j, "--out", b.to_str().unwrap()]);
    assert_eq!(pose(a.to_str().unwrap()), pose(b.to_str().unwrap()));
    // readings that stop before the last frame
    let short: String = csv.lines().take(5).map(|l| format!("{l}\n")).collect();
    let s = write(&dir, "short.csv", &short);
    let e = run_err(&["calibrate", v, "--static", "--joints", s.to_str().unwrap(), "--out", b.to_str().unwrap()]);
    assert!(e.contains("000004.json") && e.contains("outside them"), "{e}");
    // a frame without a timestamp
    let mut f0: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&frames[0]).unwrap()).unwrap();
    f0.as_object_mut().unwrap().remove("timestamp");
    std::fs::write(&frames[0], serde_json::to_string(&f0).unwrap()).unwrap();
    let e = run_err(&["calibrate", v, "--static", "--joints", j, "--out", b.to_str().unwrap()]);
    assert!(e.contains("000000.json") && e.contains("no `timestamp`"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}
