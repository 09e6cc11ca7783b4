//! DREAM-format reading and writing against the shared fixture, and errors on bad input.

mod common;
use common::{dream_fixture, scratch};

use glam::{DAffine3, DVec2, DVec3};
use robokeygen::camera::Intrinsics;
use robokeygen::data::dream::{
    image_path, read_camera_settings, read_frame, scan_dataset, write_camera_settings, write_frame, DreamFrame,
    FrameKeypoint, LengthUnit, R_UE,
};
use robokeygen::robot::{PackageMap, RobotModel};
use std::path::Path;


fn write(path: &Path, text: &str) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    std::fs::write(path, text).unwrap();
}

const XBOX62: Intrinsics = Intrinsics { fx: 525.0, fy: 525.0, cx: 320.0, cy: 240.0, width: 640, height: 480 };

#[test]
fn r_ue_has_the_documented_rows() {
    assert_eq!(R_UE.row(0), DVec3::new(0.0, -1.0, 0.0));
    assert_eq!(R_UE.row(1), DVec3::new(0.0, 0.0, -1.0));
    assert_eq!(R_UE.row(2), DVec3::new(1.0, 0.0, 0.0));
    assert!((R_UE.determinant() - 1.0).abs() < 1e-15);
}

#[test]
fn length_units_parse_and_scale() {
    assert_eq!("m".parse::<LengthUnit>().unwrap().factor(), 1.0);
    assert_eq!("cm".parse::<LengthUnit>().unwrap().factor(), 0.01);
    assert_eq!("mm".parse::<LengthUnit>().unwrap().factor(), 0.001);
    let err = "inch".parse::<LengthUnit>().unwrap_err().to_string();
    assert!(err.contains("inch") && err.contains("cm"), "{err}");
}

#[test]
fn fixture_intrinsics_and_frame_names() {
    let root = dream_fixture();
    let k = read_camera_settings(&root.join("seq00/_camera_settings.json")).unwrap();
    assert_eq!(k, XBOX62);
    let ds = scan_dataset(&root).unwrap();
    assert_eq!(ds.sequences.len(), 2);
    assert_eq!(ds.len(), 10);
    let names: Vec<&str> = ds.frames().map(|(_, f)| f.name.as_str()).collect();
    let want: Vec<String> = ["seq00", "seq01"].iter().flat_map(|s| (0..5).map(move |i| format!("{s}/{i:06}"))).collect();
    assert_eq!(names, want);
    for s in &ds.sequences {
        assert_eq!(s.intrinsics, XBOX62);
    }
    assert_eq!(ds.sequences[0].frames[3].path, root.join("seq00/000003.json"));
    // The sample carries no images.
    assert_eq!(image_path(&ds.sequences[0].frames[0]), None);
}

/// Pins the quaternion convention: the GT pose (location + quaternion_xyzw in Unreal's
/// convention) and sim_state joints, through the Panda's FK, must give every keypoint.
#[test]
fn fixture_pose_and_joints_reproduce_every_keypoint() {
    let root = dream_fixture();
    let robot = RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default()).unwrap();
    let ds = scan_dataset(&root).unwrap();
    let mut checked = 0;
    for (seq, fr) in ds.frames() {
        let f = read_frame(&fr.path, LengthUnit::M).unwrap();
        assert_eq!(f.class, "panda");
        assert_eq!(f.keypoints.len(), 21, "{}", fr.name);
        let pose = f.pose().expect("fixture frames carry location and quaternion");
        let q: Vec<f64> = robot.chain.dof_names().iter().map(|n| f.joint(n).unwrap_or_else(|| panic!("{}: joint {n}", fr.name))).collect();
        let pts = robot.model_points_cam(&pose, &q);
        for kp in &f.keypoints {
            let i = robot.keypoints.find(&kp.name).unwrap_or_else(|| panic!("{}: {} is not a Panda keypoint", fr.name, kp.name));
            let loc = kp.location.unwrap();
            let d = (pts[i] - loc).length();
            assert!(d < 1e-6, "{} {}: FK is {d} m away from location", fr.name, kp.name);
            let uv = seq.intrinsics.project(pts[i]);
            let e = (uv - kp.projected_location.unwrap()).length();
            assert!(e < 1e-6, "{} {}: projection is {e} px away", fr.name, kp.name);
            checked += 1;
        }
        // The base origin is kp00 / panda_link0.
        assert!((f.keypoint("panda_link0").unwrap().location.unwrap() - f.location.unwrap()).length() < 1e-9);
    }
    assert_eq!(checked, 210);
}

fn assert_same(a: &DreamFrame, b: &DreamFrame) {
    assert_eq!(a.class, b.class);
    assert_eq!(a.location, b.location);
    assert_eq!(a.keypoints, b.keypoints);
    assert_eq!(a.joints, b.joints);
    assert_eq!(a.extra, b.extra);
    match (a.rotation, b.rotation) {
        (None, None) => {}
        (Some(x), Some(y)) => {
            // Through a quaternion: exact up to rounding.
            let d = (x - y).to_cols_array().iter().map(|v| v.abs()).fold(0.0, f64::max);
            assert!(d < 1e-14, "rotation differs by {d}");
        }
        _ => panic!("rotation present in one frame only"),
    }
}

#[test]
fn write_read_round_trip() {
    let root = dream_fixture();
    let dir = scratch("dream", "roundtrip");
    for i in 0..5 {
        let src = root.join(format!("seq01/{i:06}.json"));
        let a = read_frame(&src, LengthUnit::M).unwrap();
        let out = dir.join(format!("{i:06}.json"));
        write_frame(&out, &a).unwrap();
        let b = read_frame(&out, LengthUnit::M).unwrap();
        assert_same(&a, &b);
        // The written quaternion is the fixture's, up to sign; the rest is the same JSON
        // except for the object's `visibility`, which is not kept.
        let mut orig: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&src).unwrap()).unwrap();
        let mut mine: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
        let qo: Vec<f64> = serde_json::from_value(orig["objects"][0]["quaternion_xyzw"].take()).unwrap();
        let qm: Vec<f64> = serde_json::from_value(mine["objects"][0]["quaternion_xyzw"].take()).unwrap();
        let same = qo.iter().zip(&qm).all(|(a, b)| (a - b).abs() < 1e-14);
        let flipped = qo.iter().zip(&qm).all(|(a, b)| (a + b).abs() < 1e-14);
        assert!(same || flipped, "{qo:?} vs {qm:?}");
        orig["objects"][0].as_object_mut().unwrap().remove("visibility");
        assert_eq!(orig, mine);
    }
    // A frame with every optional part absent and one of each kind present.
    let f = DreamFrame {
        class: "panda".into(),
        location: None,
        rotation: None,
        keypoints: vec![
            FrameKeypoint { name: "a".into(), location: Some(DVec3::new(0.1, -0.2, 1.0 / 3.0)), projected_location: None, second_projected_location: Some(DVec2::new(-3.5, 2.0)), confidence: Some(0.25), visible: Some(false) },
            FrameKeypoint { name: "b".into(), location: None, projected_location: Some(DVec2::new(1e-300, 7.25)), second_projected_location: None, confidence: None, visible: None },
        ],
        joints: vec![],
        extra: serde_json::Map::new(),
    };
    write_frame(&dir.join("000099.json"), &f).unwrap();
    assert_eq!(read_frame(&dir.join("000099.json"), LengthUnit::M).unwrap(), f);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn centimetres_scale_locations_only() {
    let root = dream_fixture();
    let p = root.join("seq00/000002.json");
    let m = read_frame(&p, LengthUnit::M).unwrap();
    let cm = read_frame(&p, LengthUnit::Cm).unwrap();
    assert!((cm.location.unwrap() - m.location.unwrap() * 0.01).length() < 1e-15);
    for (a, b) in m.keypoints.iter().zip(&cm.keypoints) {
        assert!((b.location.unwrap() - a.location.unwrap() * 0.01).length() < 1e-15);
        assert_eq!(a.projected_location, b.projected_location);
    }
    assert_eq!(m.rotation, cm.rotation);
    assert_eq!(m.joints, cm.joints);
}

#[test]
fn real_dream_style_frames_are_tolerated() {
    let dir = scratch("dream", "realstyle");
    let p = dir.join("000000.json");
    write(
        &p,
        r#"{"camera_data": {"anything": [1, 2]}, "objects": [{"class": "panda_robot", "visibility": 1,
            "location": [10.0, 20.0, 150.0], "something": "else",
            "keypoints": [
              {"name": "panda_link0", "location": [10.0, 20.0, 150.0], "projected_location": [300.5, 200.25], "extra": 3},
              {"name": "panda_link2", "location": [1, 2, 3], "visible": false},
              {"name": "panda_hand", "projected_location": [-5, 900], "visibility": 1}
            ]}],
          "sim_state": {"joints": [{"name": "panda/panda_link0/panda_joint1", "position": 0.5, "velocity": 0},
                                   {"name": "panda_finger_joint1", "position": 0.01}]}}"#,
    );
    let f = read_frame(&p, LengthUnit::Cm).unwrap();
    assert_eq!(f.class, "panda_robot");
    assert_eq!(f.rotation, None);
    assert_eq!(f.pose(), None);
    assert!((f.location.unwrap() - DVec3::new(0.1, 0.2, 1.5)).length() < 1e-15);
    assert_eq!(f.keypoints.len(), 3);
    assert_eq!(f.keypoint("panda_link0").unwrap().projected_location, Some(DVec2::new(300.5, 200.25)));
    assert_eq!(f.keypoint("panda_link2").unwrap().visible, Some(false));
    assert_eq!(f.keypoint("panda_link2").unwrap().projected_location, None);
    assert_eq!(f.keypoint("panda_hand").unwrap().visible, Some(true));
    assert_eq!(f.keypoint("panda_hand").unwrap().location, None);
    assert_eq!(f.joints, vec![("panda_joint1".to_string(), 0.5), ("panda_finger_joint1".to_string(), 0.01)]);
    assert_eq!(f.extra.get("camera_data"), Some(&serde_json::json!({"anything": [1, 2]})));
    // No sim_state at all.
    write(&p, r#"{"objects": [{"class": "panda", "keypoints": []}]}"#);
    let f = read_frame(&p, LengthUnit::M).unwrap();
    assert!(f.joints.is_empty() && f.keypoints.is_empty() && f.location.is_none());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_pose_written_in_ue_convention_reads_back() {
    let dir = scratch("dream", "pose");
    let pose = DAffine3::from_rotation_translation(
        glam::DQuat::from_euler(glam::EulerRot::ZYX, 0.3, -1.2, 2.9),
        DVec3::new(0.1, -0.3, 1.7),
    );
    let f = DreamFrame {
        class: "panda".into(),
        location: Some(pose.translation),
        rotation: Some(pose.matrix3),
        keypoints: vec![],
        joints: vec![("panda_joint1".into(), -0.25)],
        extra: Default::default(),
    };
    let p = dir.join("000001.json");
    write_frame(&p, &f).unwrap();
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    let q: Vec<f64> = serde_json::from_value(v["objects"][0]["quaternion_xyzw"].clone()).unwrap();
    let rq = glam::DMat3::from_quat(glam::DQuat::from_xyzw(q[0], q[1], q[2], q[3]));
    assert!((rq * R_UE - pose.matrix3).to_cols_array().iter().all(|d| d.abs() < 1e-14));
    let back = read_frame(&p, LengthUnit::M).unwrap().pose().unwrap();
    assert!(back.abs_diff_eq(pose, 1e-14));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn camera_settings_round_trip_and_size_choice() {
    let dir = scratch("dream", "camera");
    let p = dir.join("_camera_settings.json");
    write_camera_settings(&p, &XBOX62, "xbox62").unwrap();
    assert_eq!(read_camera_settings(&p).unwrap(), XBOX62);
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    let is = &v["camera_settings"][0]["intrinsic_settings"];
    assert!((is["hfov"].as_f64().unwrap() - 62.72660442790012).abs() < 1e-9);
    assert_eq!(is["s"], serde_json::json!(0));
    assert_eq!(v["camera_settings"][0]["name"], "xbox62");
    assert_eq!(v["camera_settings"][0]["captured_image_size"], serde_json::json!({"width": 640, "height": 480}));
    // Only the resolution: used. Both, disagreeing: captured_image_size wins.
    let only_res = r#"{"camera_settings": [{"intrinsic_settings": {"fx": 500, "fy": 501, "cx": 319.5, "cy": 179.5,
        "resolution": {"width": 640, "height": 360}}}]}"#;
    write(&p, only_res);
    let k = read_camera_settings(&p).unwrap();
    assert_eq!((k.width, k.height, k.fy), (640, 360, 501.0));
    let both = r#"{"camera_settings": [{"intrinsic_settings": {"fx": 500, "fy": 500, "cx": 319.5, "cy": 179.5,
        "resolution": {"width": 1280, "height": 720}}, "captured_image_size": {"width": 640, "height": 360}}]}"#;
    write(&p, both);
    assert_eq!(read_camera_settings(&p).unwrap().width, 640);
    std::fs::remove_dir_all(&dir).unwrap();
}

fn err_of(r: anyhow::Result<impl std::fmt::Debug>) -> String {
    format!("{:#}", r.expect_err("expected an error"))
}

#[test]
fn bad_camera_settings_name_file_and_field() {
    let dir = scratch("dream", "badcam");
    let p = dir.join("_camera_settings.json");
    let cases = [
        (r#"{"camera_settings": [{"intrinsic_settings": {"fx": -3, "fy": 5, "cx": 1, "cy": 1, "resolution": {"width": 2, "height": 2}}}]}"#,
         "camera_settings[0].intrinsic_settings.fx: expected a number > 0, got -3"),
        (r#"{"camera_settings": [{"intrinsic_settings": {"fx": 3, "fy": "5", "cx": 1, "cy": 1, "resolution": {"width": 2, "height": 2}}}]}"#,
         "camera_settings[0].intrinsic_settings.fy"),
        (r#"{"camera_settings": [{"intrinsic_settings": {"fx": 3, "fy": 5, "cy": 1, "resolution": {"width": 2, "height": 2}}}]}"#,
         "camera_settings[0].intrinsic_settings.cx: missing"),
        (r#"{"camera_settings": [{"intrinsic_settings": {"fx": 3, "fy": 5, "cx": 1, "cy": 1, "resolution": {"width": 2.5, "height": 2}}}]}"#,
         "camera_settings[0].intrinsic_settings.resolution.width"),
        (r#"{"camera_settings": [{"intrinsic_settings": {"fx": 3, "fy": 5, "cx": 1, "cy": 1}}]}"#,
         "camera_settings[0].captured_image_size: missing"),
        (r#"{"camera_settings": [{"intrinsic_settings": {"fx": 3, "fy": 5, "cx": 1, "cy": 1, "s": 0.5, "resolution": {"width": 2, "height": 2}}}]}"#,
         "camera_settings[0].intrinsic_settings.s"),
        (r#"{"camera_settings": []}"#, "camera_settings: expected an array with one camera"),
        (r#"{"cameras": []}"#, "camera_settings: missing"),
        (r#"{"camera_settings": [{"intrinsic_settings": {"fx": 3"#, "not valid JSON"),
    ];
    for (text, field) in cases {
        write(&p, text);
        let msg = err_of(read_camera_settings(&p));
        assert!(msg.contains("_camera_settings.json") && msg.contains(field), "{text}\n -> {msg}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_frames_name_file_and_field() {
    let dir = scratch("dream", "badframe");
    let p = dir.join("000007.json");
    let cases = [
        (r#"{"sim_state": {}}"#, "objects: missing"),
        (r#"{"objects": []}"#, "objects: expected an array with one object"),
        (r#"{"objects": {}}"#, "objects: expected an array"),
        (r#"{"objects": [{"location": [1, "2", 3]}]}"#, "objects[0].location[1]: expected a finite number"),
        (r#"{"objects": [{"location": [1, 2]}]}"#, "objects[0].location: expected an array of 3 finite numbers"),
        (r#"{"objects": [{"quaternion_xyzw": [0, 0, 0]}]}"#, "objects[0].quaternion_xyzw: expected an array of 4"),
        (r#"{"objects": [{"quaternion_xyzw": [0.1, 2, 3, 0]}]}"#, "objects[0].quaternion_xyzw: expected a unit quaternion"),
        (r#"{"objects": [{"keypoints": [{"location": [1, 2, 3]}]}]}"#, "objects[0].keypoints[0].name: missing"),
        (r#"{"objects": [{"keypoints": [{"name": "a"}, {"name": "b"}, {"name": "a"}]}]}"#, "objects[0].keypoints[2].name: keypoint name \"a\" is used twice"),
        (r#"{"objects": [{"keypoints": [{"name": "a", "projected_location": [1, 2, 3]}]}]}"#, "objects[0].keypoints[0].projected_location: expected an array of 2"),
        (r#"{"objects": [{"keypoints": [{"name": "a", "visible": "yes"}]}]}"#, "objects[0].keypoints[0].visible: expected a boolean or a number"),
        (r#"{"objects": [{"keypoints": [{"name": "a", "confidence": 1.5}]}]}"#, "objects[0].keypoints[0].confidence: expected a number in [0, 1], got 1.5"),
        (r#"{"objects": [{"keypoints": [{"name": "a", "confidence": "high"}]}]}"#, "objects[0].keypoints[0].confidence: expected a number in [0, 1]"),
        (r#"{"objects": [{}], "sim_state": {"joints": [{"name": "j", "position": null}]}}"#, "sim_state.joints[0].position: expected a finite number"),
        (r#"{"objects": [{}], "sim_state": {"joints": [{"name": "a/j", "position": 1}, {"name": "b/j", "position": 2}]}}"#, "sim_state.joints[1].name"),
        (r#"{"objects": [{"location": [NaN, 0, 1]}]}"#, "not valid JSON"),
        (r#"{"objects": [{"location": [1e999, 0, 1]}]}"#, "not valid JSON"),
    ];
    for (text, field) in cases {
        write(&p, text);
        let msg = err_of(read_frame(&p, LengthUnit::M));
        assert!(msg.contains("000007.json") && msg.contains(field), "{text}\n -> {msg}");
    }
    // Writing refuses numbers JSON cannot hold.
    let f = DreamFrame { class: "x".into(), location: Some(DVec3::new(f64::NAN, 0.0, 1.0)), rotation: None, keypoints: vec![], joints: vec![], extra: Default::default() };
    let msg = err_of(write_frame(&p, &f));
    assert!(msg.contains("000007.json") && msg.contains("location"), "{msg}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn scanning_nested_folders_inherits_intrinsics_and_orders_frames() {
    let dir = scratch("dream", "scan");
    write_camera_settings(&dir.join("_camera_settings.json"), &XBOX62, "xbox62").unwrap();
    let other = Intrinsics { fx: 600.0, ..XBOX62 };
    write_camera_settings(&dir.join("b/_camera_settings.json"), &other, "other").unwrap();
    let frame = r#"{"objects": [{"class": "panda"}]}"#;
    for f in ["000010.json", "000002.json", "b/000001.json", "b/c/000000.json", "a/000003.json", "a/notes.json", "a/_object_settings.json", "a/000003.rgb.jpg", ".hidden/000000.json"] {
        write(&dir.join(f), frame);
    }
    let ds = scan_dataset(&dir).unwrap();
    let names: Vec<&str> = ds.frames().map(|(_, f)| f.name.as_str()).collect();
    assert_eq!(names, ["000002", "000010", "a/000003", "b/000001", "b/c/000000"]);
    let fx: Vec<f64> = ds.sequences.iter().map(|s| s.intrinsics.fx).collect();
    assert_eq!(fx, [525.0, 525.0, 600.0, 600.0]);
    let a = &ds.sequences[1].frames[0];
    assert_eq!(image_path(a), Some(dir.join("a/000003.rgb.jpg")));
    // Without any camera settings: the error names the folder.
    std::fs::remove_file(dir.join("_camera_settings.json")).unwrap();
    let msg = err_of(scan_dataset(&dir));
    assert!(msg.contains("_camera_settings.json") && msg.contains(&dir.display().to_string()), "{msg}");
    // A bad camera file names itself.
    write(&dir.join("_camera_settings.json"), "{}");
    let msg = err_of(scan_dataset(&dir));
    assert!(msg.contains("_camera_settings.json: camera_settings: missing"), "{msg}");
    std::fs::remove_dir_all(&dir).unwrap();
    // Empty and absent datasets.
    let empty = scratch("dream", "scan-empty");
    let msg = err_of(scan_dataset(&empty));
    assert!(msg.contains("no frames found") && msg.contains(&empty.display().to_string()), "{msg}");
    std::fs::remove_dir_all(&empty).unwrap();
    let msg = err_of(scan_dataset(&empty));
    assert!(msg.contains("not a folder"), "{msg}");
}

#[test]
fn image_path_prefers_rgb_jpg() {
    let dir = scratch("dream", "images");
    write(&dir.join("_camera_settings.json"), "");
    write(&dir.join("000001.json"), "{}");
    let fr = robokeygen::data::dream::FrameRef { name: "000001".into(), path: dir.join("000001.json") };
    assert_eq!(image_path(&fr), None);
    write(&dir.join("000001.png"), "");
    assert_eq!(image_path(&fr), Some(dir.join("000001.png")));
    write(&dir.join("000001.jpg"), "");
    assert_eq!(image_path(&fr), Some(dir.join("000001.jpg")));
    write(&dir.join("000001.rgb.png"), "");
    assert_eq!(image_path(&fr), Some(dir.join("000001.rgb.png")));
    write(&dir.join("000001.rgb.jpg"), "");
    assert_eq!(image_path(&fr), Some(dir.join("000001.rgb.jpg")));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `label` gives frames that hold only a pose and joints (a real video's encoders and
/// calibration) the keypoints the fixture has; a frame without a pose is recorded by name,
/// left as it was, and the others are labelled.
#[test]
fn label_fills_keypoints_from_pose_and_joints() {
    let robot = RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default()).unwrap();
    let dir = scratch("dream", "label");
    let seq = dir.join("seq00");
    std::fs::create_dir_all(&seq).unwrap();
    let src = dream_fixture().join("seq00");
    std::fs::copy(src.join("_camera_settings.json"), seq.join("_camera_settings.json")).unwrap();
    for i in 0..3 {
        let mut f = read_frame(&src.join(format!("{i:06}.json")), LengthUnit::M).unwrap();
        f.keypoints.clear();
        if i == 2 {
            f.rotation = None;
        }
        write_frame(&seq.join(format!("{i:06}.json")), &f).unwrap();
    }
    let st = robokeygen::data::label::label_dataset(&robot, &dir, LengthUnit::M, None).unwrap();
    assert_eq!((st.frames, st.cut), (3, 0));
    assert_eq!(st.failed.len(), 1);
    assert_eq!(st.failed[0].0, "seq00/000002");
    assert!(st.failed[0].1.contains("000002.json") && st.failed[0].1.contains("quaternion_xyzw"), "{}", st.failed[0].1);
    for i in 0..2 {
        let want = read_frame(&src.join(format!("{i:06}.json")), LengthUnit::M).unwrap();
        let got = read_frame(&seq.join(format!("{i:06}.json")), LengthUnit::M).unwrap();
        for kp in &want.keypoints {
            let g = got.keypoint(&kp.name).unwrap_or_else(|| panic!("frame {i}: no {}", kp.name));
            assert!((g.location.unwrap() - kp.location.unwrap()).length() < 1e-9, "frame {i} {}", kp.name);
            assert!((g.projected_location.unwrap() - kp.projected_location.unwrap()).length() < 1e-6, "frame {i} {}", kp.name);
        }
        assert_eq!(got.joints, want.joints);
    }
    assert!(read_frame(&seq.join("000002.json"), LengthUnit::M).unwrap().keypoints.is_empty());
}
