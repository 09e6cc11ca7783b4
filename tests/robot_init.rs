//! `robokeygen robot init`: a tiny arm written here (three links, two revolute joints, a
//! gripper finger) gets a robot.json that loads, with an off-axis point for each joint and
//! the link origins as metric keypoints, the finger left out; the Panda's hand-made kp13 is
//! found to have its look-alike; URDFs it cannot use are refused with what and where.

mod common;

use common::{run_bin, run_err, scratch};
use robokeygen::robot::{PackageMap, RobotModel};
use std::path::Path;

/// Three box links on two revolute joints (z, then y), and a finger on a prismatic joint.
/// A sphere on link2's side breaks its box's symmetry, so one point there has no look-alike.
fn tiny_urdf(limits: &str, finger_mesh: &str) -> String {
    format!(
        r#"<robot name="tiny">
  <link name="base"><visual><geometry><box size="0.2 0.2 0.1"/></geometry></visual></link>
  <link name="link1"><visual><origin xyz="0 0 0.15"/><geometry><box size="0.06 0.1 0.3"/></geometry></visual></link>
  <link name="link2"><visual><origin xyz="0.12 0 0"/><geometry><box size="0.24 0.05 0.05"/></geometry></visual>
    <visual><origin xyz="0.2 0.04 0"/><geometry><sphere radius="0.03"/></geometry></visual></link>
  <link name="finger"><visual><geometry>{finger_mesh}</geometry></visual></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="link1"/><origin xyz="0 0 0.05"/><axis xyz="0 0 1"/>{limits}</joint>
  <joint name="j2" type="revolute"><parent link="link1"/><child link="link2"/><origin xyz="0 0 0.3"/><axis xyz="0 1 0"/><limit lower="-1.5" upper="1.5" effort="1" velocity="1"/></joint>
  <joint name="f" type="prismatic"><parent link="link2"/><child link="finger"/><origin xyz="0.24 0 0"/><axis xyz="0 1 0"/><limit lower="0" upper="0.04" effort="1" velocity="1"/></joint>
</robot>"#
    )
}

const LIMITS: &str = r#"<limit lower="-2.5" upper="2.5" effort="1" velocity="1"/>"#;
const BOX: &str = r#"<box size="0.02 0.02 0.04"/>"#;

#[test]
fn robot_init_chooses_observable_keypoints_for_a_tiny_arm() {
    let dir = scratch("robot-init", "tiny");
    let urdf = dir.join("tiny.urdf");
    std::fs::write(&urdf, tiny_urdf(LIMITS, BOX)).unwrap();
    let out = dir.join("robot");
    let report = dir.join("report.md");
    let text = run_bin(&["robot", "init", urdf.to_str().unwrap(), "--out", out.to_str().unwrap(), "--views", "12", "--report", report.to_str().unwrap()]);
    assert!(text.contains("the networks estimate 2 joints: j1, j2"), "{text}");
    assert!(text.contains("finger") && text.contains("left out"), "the finger is named as left out: {text}");
    assert_eq!(std::fs::read_to_string(&report).unwrap(), text);
    let robot = RobotModel::load(&out, &PackageMap::default()).unwrap();
    let chain = &robot.chain;
    // metric: the link origins on the arm, by link name
    assert_eq!(robot.keypoints.metric_names, ["base", "link1", "link2"]);
    // each revolute joint observed by a point of its child at least 3 cm off its axis
    for jn in ["j1", "j2"] {
        let j = chain.joints.iter().find(|j| j.name == jn).unwrap();
        let off = robot.keypoints.lifting.iter().map(|&i| &robot.keypoints.points[i]).filter(|p| p.link == j.child).map(|p| (p.offset - j.axis * p.offset.dot(j.axis)).length()).fold(0.0, f64::max);
        assert!(off >= 0.03, "joint {jn}: the farthest point of its link is {off} m off the axis");
    }
    // the root's pose comes from its own points: three that span a plane
    let root: Vec<glam::DVec3> = robot.keypoints.points.iter().filter(|p| p.link == chain.root).map(|p| p.offset).collect();
    assert!(root.len() >= 3, "{root:?}");
    assert!((root[1] - root[0]).cross(root[2] - root[0]).length() > 1e-3, "the root's points are collinear: {root:?}");
    // the sphere breaks link2's box's symmetry: its point is where no look-alike is
    let file: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("robot.json")).unwrap()).unwrap();
    let on2: Vec<&serde_json::Value> = file["lifting"].as_array().unwrap().iter().filter(|k| k["link"] == "link2" && k["offset"][0].as_f64().unwrap() > 0.05).collect();
    assert_eq!(on2.len(), 1, "{file}");
    assert!(on2[0].get("twin").is_none(), "{file}");
    // the URDF path is written relative to the robot folder
    assert_eq!(file["urdf"], "../tiny.urdf");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_pandas_hand_made_look_alikes_are_found() {
    let dir = scratch("robot-init", "panda");
    let urdf = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/robots/panda/panda.urdf");
    let panda = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/robots/panda");
    let text = run_bin(&["robot", "init", urdf.to_str().unwrap(), "--out", dir.join("p").to_str().unwrap(), "--views", "4", "--compare", panda.to_str().unwrap()]);
    let row = |name: &str| text.lines().filter(|l| l.starts_with(&format!("| {name} |"))).last().unwrap_or_else(|| panic!("{name}: {text}")).to_string();
    // kp13 (the flange's corner) and kp07 (a joint cap) have twins in robot.json; the
    // measure finds them; kp04 (the first link's side) has none
    assert!(row("kp13").contains("under a half turn about z"), "{}", row("kp13"));
    assert!(row("kp07").contains("under"), "{}", row("kp07"));
    assert!(!row("kp04").contains("under"), "{}", row("kp04"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn robot_init_refuses_what_it_cannot_use() {
    let dir = scratch("robot-init", "bad");
    let write = |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p.to_str().unwrap().to_string()
    };
    let out = dir.join("o");
    let o = out.to_str().unwrap();
    let no_limits = write("nolimits.urdf", &tiny_urdf("", BOX));
    let e = run_err(&["robot", "init", &no_limits, "--out", o]);
    assert!(e.contains("nolimits.urdf") && e.contains("\"j1\"") && e.contains("<limit"), "{e}");
    let no_mesh = write("nomesh.urdf", &tiny_urdf(LIMITS, r#"<mesh filename="missing/finger.stl"/>"#));
    let e = run_err(&["robot", "init", &no_mesh, "--out", o]);
    assert!(e.contains("finger") && e.contains("does not exist"), "{e}");
    let fixed = write(
        "fixed.urdf",
        r#"<robot name="statue"><link name="a"><visual><geometry><box size="0.1 0.1 0.1"/></geometry></visual></link><link name="b"/>
<joint name="weld" type="fixed"><parent link="a"/><child link="b"/></joint></robot>"#,
    );
    let e = run_err(&["robot", "init", &fixed, "--out", o]);
    assert!(e.contains("fixed.urdf") && e.contains("no revolute or continuous joint"), "{e}");
    assert!(!out.join("robot.json").exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `train-robot` takes the tiny arm from `robot init` to trained weights within a minute's
/// CPU budget: every stage runs, each network's record names its own command, the page has
/// every figure, `estimate` then runs on the arm's renders with those weights, a second run
/// in the same folder is refused without `--resume`, and `--resume` of a finished run
/// trains nothing again.
#[test]
fn train_robot_trains_a_tiny_arm_from_its_urdf_and_estimate_runs() {
    // the crops and test frames are rendered on the wgpu device (lavapipe in CI)
    if robokeygen::gpu::context_or_skip("train-robot").unwrap().is_none() {
        return;
    }
    let dir = scratch("train-robot", "tiny");
    let urdf = dir.join("tiny.urdf");
    std::fs::write(&urdf, tiny_urdf(LIMITS, BOX)).unwrap();
    let robot = dir.join("tiny");
    run_bin(&["robot", "init", urdf.to_str().unwrap(), "--out", robot.to_str().unwrap(), "--views", "8"]);
    let (out, work, page) = (dir.join("weights"), dir.join("work"), dir.join("tiny.md"));
    let args = ["train-robot", robot.to_str().unwrap(), "--out", out.to_str().unwrap(), "--budget-cpu-h", "0.0167", "--work-dir", work.to_str().unwrap(), "--report", page.to_str().unwrap(), "--eval-frames", "20"];
    let text = run_bin(&args);
    assert!(text.contains("train-robot:") && text.contains("CPU hours"), "{text}");
    let record: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("train-robot.json")).unwrap()).unwrap();
    let stages: Vec<&str> = record["stages"].as_array().unwrap().iter().map(|s| s["stage"].as_str().unwrap()).collect();
    assert_eq!(stages, ["angles", "lift", "crops", "detector"]);
    for net in ["angles", "lift", "detector"] {
        let cfg: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join(format!("{net}.json"))).unwrap()).unwrap();
        let cmd = cfg["training"]["command"].as_str().unwrap();
        assert!(cmd.starts_with(&format!("robokeygen train-{net} ")) && cmd.contains(robot.to_str().unwrap()), "{net}: {cmd}");
        let stage = record["stages"].as_array().unwrap().iter().find(|s| s["stage"] == net).unwrap();
        assert_eq!(stage["command"].as_str().unwrap(), cmd, "the run's record and the weights name the same command");
        assert!(stage["cpu_s"].as_f64().unwrap() > 0.0);
    }
    // the page: the exact-2D lifting near the top (two joints, refined), the noisy rows
    // below their floor, and the image rows with theirs
    let md = std::fs::read_to_string(&page).unwrap();
    for row in ["| exact 2D | single-frame + refine | 20 |", "| 2D with 1.5 px of noise | oracle floor", "| rendered images | online |", "| rendered images | floor:"] {
        assert!(md.contains(row), "no row {row:?} in\n{md}");
    }
    // the learning curves, logged on the fixed validation sets as the stages trained
    assert!(md.contains("## Learning curves") && md.contains("![lift](tiny-lift.png)") && md.contains("![detector](tiny-detector.png)"), "{md}");
    for png in ["tiny-lift.png", "tiny-detector.png"] {
        assert!(image::open(dir.join(png)).is_ok(), "{png}");
    }
    let lifting = record["evaluation"]["lifting"].as_array().unwrap();
    let exact = lifting.iter().find(|r| r["set"] == "exact 2D" && r["method"] == "single-frame + refine").unwrap();
    assert!(exact["auc"].as_f64().unwrap() >= 90.0, "{exact}");
    // estimate with the new weights on the arm's own renders: a line per frame
    let renders = work.join("eval").join("test-xbox62");
    let lines = dir.join("est.jsonl");
    run_bin(&["estimate", renders.to_str().unwrap(), "--weights", out.to_str().unwrap(), "--robot", robot.to_str().unwrap(), "--mode", "online", "--out", lines.to_str().unwrap()]);
    assert_eq!(std::fs::read_to_string(&lines).unwrap().lines().count(), 20);
    // and the demo renders the arm and estimates each frame with them (a minute's detector
    // may answer none, which the demo reports as an error after writing every line)
    let demo = std::process::Command::new(env!("CARGO_BIN_EXE_robokeygen"))
        .args(["demo", "--robot", robot.to_str().unwrap(), "--weights", out.to_str().unwrap(), "--frames", "4", "--clips", "2", "--backend", "cpu", "--out", dir.join("demo").to_str().unwrap()])
        .output()
        .unwrap();
    let said = format!("{}{}", String::from_utf8_lossy(&demo.stdout), String::from_utf8_lossy(&demo.stderr));
    assert!(said.contains("demo: 4 frames online") && (demo.status.success() || said.contains("every frame failed")), "{said}");
    assert_eq!(std::fs::read_to_string(dir.join("demo").join("preds.jsonl")).unwrap().lines().count(), 4);
    // the same folder again: refused without --resume; with it, nothing is trained again
    let e = run_err(&args);
    assert!(e.contains("--resume") && e.contains("train-robot.state.json"), "{e}");
    let before = std::fs::read(out.join("detector.safetensors")).unwrap();
    let again = std::process::Command::new(env!("CARGO_BIN_EXE_robokeygen")).args(args).arg("--resume").output().unwrap();
    assert!(again.status.success(), "{}", String::from_utf8_lossy(&again.stderr));
    let all = format!("{}{}", String::from_utf8_lossy(&again.stdout), String::from_utf8_lossy(&again.stderr));
    assert!(!all.contains("final loss") && !all.contains("probing"), "a finished stage ran again: {all}");
    assert_eq!(std::fs::read(out.join("detector.safetensors")).unwrap(), before);
    // a budget that is no budget
    let e = run_err(&["train-robot", robot.to_str().unwrap(), "--out", out.to_str().unwrap(), "--budget-cpu-h", "0", "--work-dir", dir.join("w2").to_str().unwrap()]);
    assert!(e.contains("--budget-cpu-h"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}
