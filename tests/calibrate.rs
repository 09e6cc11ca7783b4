//! Calibration from joint readings (`fit::calibrate`): one fixed camera, many frames with
//! known joints, some frames' keypoints wrong.

mod common;

use common::{dream_fixture, run_bin, run_err, scratch};
use glam::DVec2;
use rand::{Rng, SeedableRng};
use robokeygen::camera::Intrinsics;
use robokeygen::data::synth::{sample_joints, sample_view, CameraRig, IntrinsicsSource};
use robokeygen::fit::calibrate::{bootstrap, calibrate_static, rotation_deg, CalibFrame};
use robokeygen::robot::{PackageMap, RobotModel};

const K: Intrinsics = Intrinsics { fx: 300.0, fy: 300.0, cx: 160.0, cy: 120.0, width: 320, height: 240 };

fn panda() -> RobotModel {
    RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default()).unwrap()
}

/// `n` frames seen from one camera, keypoints with Gaussian noise of `noise` px; the
/// frames in `bad` get keypoints scattered over the image instead.
fn frames(robot: &RobotModel, n: usize, noise: f64, bad: &[usize], seed: u64) -> (glam::DAffine3, Vec<CalibFrame>) {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let rig = CameraRig { intrinsics: IntrinsicsSource::Fixed(K), ..CameraRig::default() };
    let pose = sample_view(robot, &rig, &mut rng).unwrap().t_cam_base;
    let gauss = rand_distr::Normal::new(0.0, noise.max(1e-12)).unwrap();
    let mut out = Vec::new();
    while out.len() < n {
        let q = sample_joints(robot, &mut rng);
        let pts = robot.model_points_cam(&pose, &q);
        let uv: Vec<Option<DVec2>> = pts.iter().map(|p| (p.z > 0.1).then(|| K.project(*p)).filter(|uv| K.in_image(*uv))).collect();
        if uv.iter().flatten().count() < 10 {
            continue;
        }
        let i = out.len();
        let uv = uv
            .into_iter()
            .map(|p| {
                p.map(|p| match bad.contains(&i) {
                    true => DVec2::new(rng.random_range(0.0..320.0), rng.random_range(0.0..240.0)),
                    false => p + DVec2::new(rand_distr::Distribution::sample(&gauss, &mut rng), rand_distr::Distribution::sample(&gauss, &mut rng)) * (noise > 0.0) as i32 as f64,
                })
            })
            .collect();
        out.push(CalibFrame { intrinsics: K, uv, weight: Vec::new(), q });
    }
    (pose, out)
}

#[test]
fn exact_keypoints_give_the_camera_back() {
    let robot = panda();
    let (truth, fr) = frames(&robot, 8, 0.0, &[], 1);
    let fit = calibrate_static(&robot, &fr, 20, &mut rand::rngs::StdRng::seed_from_u64(2)).unwrap();
    let dt = (fit.pose.translation - truth.translation).length();
    assert!(dt < 1e-5 && rotation_deg(&fit.pose, &truth) < 1e-3, "{dt} m, {} deg", rotation_deg(&fit.pose, &truth));
    assert!(fit.rms_px < 1e-3 && fit.let_go.iter().all(|g| !g));
}

#[test]
fn noisy_keypoints_and_wrong_frames_are_outvoted() {
    let robot = panda();
    let bad = [2, 7, 11];
    let (truth, fr) = frames(&robot, 24, 1.5, &bad, 3);
    let fit = calibrate_static(&robot, &fr, 20, &mut rand::rngs::StdRng::seed_from_u64(4)).unwrap();
    let dt = (fit.pose.translation - truth.translation).length();
    let dr = rotation_deg(&fit.pose, &truth);
    assert!(dt < 0.01 && dr < 0.5, "{dt} m, {dr} deg off");
    let gone: Vec<usize> = fit.let_go.iter().enumerate().filter(|(_, &g)| g).map(|(i, _)| i).collect();
    assert_eq!(gone, bad, "frames let go");
    assert!(fit.rms_px < 3.0, "rms {}", fit.rms_px);
    // the bootstrap's spread is small, and of the size of the error
    let u = bootstrap(&robot, &fr, &fit.pose, 10, 5).unwrap();
    assert!(u.translation_m > 0.0 && u.translation_m < 0.02 && u.rotation_deg < 1.0, "{u:?}");
}

#[test]
fn too_few_frames_or_keypoints_are_refused() {
    let robot = panda();
    let (_, mut fr) = frames(&robot, 3, 0.0, &[], 6);
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    assert!(calibrate_static(&robot, &fr[..1], 5, &mut rng).is_err(), "one frame");
    for f in &mut fr {
        f.uv.iter_mut().for_each(|p| *p = None);
    }
    let e = calibrate_static(&robot, &fr, 5, &mut rng).unwrap_err();
    assert!(format!("{e:#}").contains("no frame could be fitted"), "{e:#}");
}

/// The command: the pose as JSON with its ROS line, the dataset's own pose compared, and
/// clear errors for what it does not do.
#[test]
fn calibrate_writes_the_pose_and_refuses_what_it_cannot_do() {
    let dir = scratch("calibrate", "cli");
    let data = dream_fixture().join("seq00");
    let (d, out) = (data.to_str().unwrap(), dir.join("calib.json"));
    let o = out.to_str().unwrap();
    let text = run_bin(&["calibrate", d, "--static", "--bootstrap", "3", "--out", o]);
    assert!(text.contains("static_transform_publisher") && text.contains("against the dataset's own pose"), "{text}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let q: Vec<f64> = v["quaternion_xyzw"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    assert!((q.iter().map(|x| x * x).sum::<f64>() - 1.0).abs() < 1e-9, "{q:?}");
    assert_eq!(v["translation"].as_array().unwrap().len(), 3);
    assert!(v["vs_dataset_pose"]["translation_m"].as_f64().unwrap().is_finite());
    assert!(v["uncertainty"]["reps"].as_u64() == Some(3));
    let e = run_err(&["calibrate", d, "--out", o]);
    assert!(e.contains("--static"), "{e}");
    let e = run_err(&["calibrate", d, "--static", "--joints", "joints.csv", "--out", o]);
    assert!(e.contains("joints.csv") && e.contains("cannot read the joint readings"), "{e}");
    let e = run_err(&["calibrate", d, "--static", "--holdout", "0.9", "--out", o]);
    assert!(e.contains("at least 2"), "{e}");
    // --weights detects first, into OUT.detections, and never over an earlier one
    std::fs::create_dir_all(dir.join("calib.json.detections")).unwrap();
    let e = run_err(&["calibrate", d, "--static", "--weights", "weights/panda", "--out", o]);
    assert!(e.contains("calib.json.detections") && e.contains("already exists"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `calibrate --weights`: a rendered clip's images detected first with the shipped
/// detector, then calibrated; the detections stay beside the answer.
#[test]
fn calibrate_detects_a_video_first_with_weights() {
    if robokeygen::gpu::context_or_skip("calibrate --weights").unwrap().is_none() {
        return;
    }
    let dir = scratch("calibrate", "weights");
    let clip = dir.join("clip");
    let out = dir.join("calib.json");
    let weights = concat!(env!("CARGO_MANIFEST_DIR"), "/weights/panda");
    run_bin(&["synth", "--camera", "xbox62", "--frames", "4", "--seq-len", "4", "--seed", "3", "--no-msaa", "--out", clip.to_str().unwrap()]);
    let text = run_bin(&["calibrate", clip.to_str().unwrap(), "--weights", weights, "--static", "--bootstrap", "2", "--starts", "5", "--out", out.to_str().unwrap()]);
    assert!(text.contains("detected 4 frames (0 failed)"), "{text}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(v["frames_fitted"].as_u64(), Some(4));
    assert!(v["rms_px"].as_f64().unwrap().is_finite() && v["vs_dataset_pose"]["translation_m"].as_f64().unwrap().is_finite());
    assert!(dir.join("calib.json.detections/keypoints.jsonl").is_file() && dir.join("calib.json.detections/dream").is_dir());
    std::fs::remove_dir_all(&dir).unwrap();
}
