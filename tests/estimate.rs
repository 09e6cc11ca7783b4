//! End to end: images -> pose and joints with the shipped weights, one line per frame in
//! both modes, overlays written, bad frames recorded and skipped, and the demo command.

mod common;

use robokeygen::data::dream::LengthUnit;
use robokeygen::data::preds::read_predictions;
use robokeygen::data::synth::{CameraRig, IntrinsicsSource, Motion};
use robokeygen::estimate::run::{estimate_dataset, EstimateMode, EstimateRun};
use robokeygen::estimate::{Estimator, Frame};
use robokeygen::lift::{builtin_weights_dir, Backend};
use robokeygen::render::dataset::{write_rgb_dataset, RgbSetSpec};
use robokeygen::render::randomise::{RandomConfig, Randomiser, SceneMode};
use robokeygen::render::Renderer;
use robokeygen::robot::{PackageMap, RobotModel};
use std::path::Path;
use std::sync::Arc;

const K: robokeygen::camera::Intrinsics = robokeygen::camera::Intrinsics { fx: 262.5, fy: 262.5, cx: 160.0, cy: 120.0, width: 320, height: 240 };

fn render(out: &Path, frames: usize) -> bool {
    let Some(ctx) = robokeygen::gpu::context_or_skip("estimate").unwrap() else { return false };
    let robot = RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default()).unwrap();
    let r = Renderer::with_context(Arc::new(ctx), &robot).unwrap();
    let rig = CameraRig { intrinsics: IntrinsicsSource::Fixed(K), ..CameraRig::default() };
    let rz = Randomiser::new(RandomConfig::default(), None).unwrap();
    let spec = RgbSetSpec { rig: &rig, motion: Motion::default(), camera_name: "small", frames, seq_len: 3, seed: 21, randomiser: Some(&rz), scene: SceneMode::Frame, crop: None };
    write_rgb_dataset(std::slice::from_ref(&r), &robot, &spec, out, || {}).unwrap();
    true
}

#[test]
fn estimates_every_frame_in_both_modes_with_overlays() {
    let dir = common::scratch("estimate", "run");
    let data = dir.join("set");
    if !render(&data, 6) {
        return;
    }
    // a frame whose image is broken: recorded as failed, the run goes on
    std::fs::write(data.join("seq0001/000001.rgb.jpg"), b"not a jpeg").unwrap();
    let est = Estimator::load(&builtin_weights_dir(), &RobotModel::builtin_panda_dir(), Backend::Cpu).unwrap();
    for (mode, name) in [(EstimateMode::Single, "single"), (EstimateMode::Online, "online")] {
        let out = dir.join(format!("{name}.jsonl"));
        let ov = dir.join(format!("{name}-overlay"));
        let run = EstimateRun { input: &data, camera: None, out: &out, mode, overlay: Some(&ov), units: LengthUnit::M, output: Default::default() };
        let st = estimate_dataset(&est, &run, || {}).unwrap();
        let lines = read_predictions(&out).unwrap();
        assert_eq!((st.frames, lines.len()), (6, 6), "{name}: one line per frame");
        assert_eq!(st.failed, lines.iter().filter(|l| !l.ok).count(), "{name}");
        let bad = lines.iter().find(|l| l.frame == "seq0001/000001").unwrap();
        assert!(!bad.ok && bad.error.as_ref().unwrap().contains("000001.rgb.jpg"), "{:?}", bad.error);
        // any other failure is the lifter refusing keypoints no pose explains (these
        // 320 x 240 frames are small for the detector), never an error of the run
        for l in lines.iter().filter(|l| !l.ok && l.frame != "seq0001/000001") {
            assert!(l.error.as_ref().unwrap().contains("no pose of the robot explains"), "{}: {:?}", l.frame, l.error);
        }
        for l in lines.iter().filter(|l| l.ok) {
            assert_eq!(l.keypoints_2d.as_ref().unwrap().len(), 17);
            assert!(l.residual_px.unwrap().is_finite());
            assert!(ov.join(format!("{}.png", l.frame)).is_file(), "overlay of {}", l.frame);
        }
        assert!(st.mean_ms.iter().any(|(n, v)| n == "detect" && *v > 0.0));
    }
    // the tracker carries each frame to the next under the default limits, and a limit
    // every frame passes drops the track each time
    let seq: Vec<Frame> = (0..3)
        .map(|f| Frame { rgb: image::open(data.join(format!("seq0000/{f:06}.rgb.jpg"))).unwrap().to_rgb8(), intrinsics: K, id: f as u64 + 1 })
        .collect();
    let mut tr = est.tracker();
    let tracked: Vec<bool> = seq.iter().map(|f| tr.estimate(f).unwrap().tracked).collect();
    assert_eq!(tracked, [false, true, true], "default limits: the track is kept");
    tr.limits.spread_m = 0.0;
    tr.reset();
    let tracked: Vec<bool> = seq.iter().map(|f| tr.estimate(f).unwrap().tracked).collect();
    assert_eq!(tracked, [false, false, false], "a zero spread limit drops every track");
    // a folder of plain images with a camera
    let imgs = dir.join("images");
    std::fs::create_dir_all(&imgs).unwrap();
    std::fs::copy(data.join("seq0000/000000.rgb.jpg"), imgs.join("a.jpg")).unwrap();
    let out = dir.join("images.jsonl");
    let run = EstimateRun { input: &imgs, camera: Some(K), out: &out, mode: EstimateMode::Online, overlay: None, units: LengthUnit::M, output: Default::default() };
    estimate_dataset(&est, &run, || {}).unwrap();
    let lines = read_predictions(&out).unwrap();
    assert_eq!(lines.len(), 1);
    assert_eq!(lines[0].frame, "a");
}

#[test]
fn a_frame_whose_size_disagrees_with_its_camera_is_an_error() {
    let est = Estimator::load(&builtin_weights_dir(), &RobotModel::builtin_panda_dir(), Backend::Cpu).unwrap();
    let f = Frame { rgb: image::RgbImage::new(100, 80), intrinsics: K, id: 0 };
    let e = format!("{:#}", est.estimate(&f).err().unwrap());
    assert!(e.contains("100x80") && e.contains("320x240"), "{e}");
}

#[test]
fn demo_runs_end_to_end() {
    if robokeygen::gpu::context_or_skip("demo").unwrap().is_none() {
        return;
    }
    let dir = common::scratch("estimate", "demo");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_robokeygen"))
        .args(["demo", "--frames", "4", "--clips", "2", "--backend", "cpu", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains("demo: 4 frames online at 1.0-2.0 m, AUC@0.1"), "{text}");
    assert!(text.contains("90 % interval over the 2 clips") && text.contains("frames/s"), "{text}");
    // one row of four tiles, each an overlay cut to the arm at 320 px
    let sheet = image::open(dir.join("overlays.png")).unwrap();
    assert_eq!((sheet.width(), sheet.height()), (4 * 322 + 2, 324));
    assert_eq!(read_predictions(&dir.join("preds.jsonl")).unwrap().len(), 4);
    // the clips sit where --distance puts them
    for f in robokeygen::data::dream::scan_dataset(&dir.join("clip")).unwrap().frames() {
        let d = robokeygen::data::dream::read_frame(&f.1.path, robokeygen::data::dream::LengthUnit::M).unwrap();
        let base = d.keypoints.iter().find(|k| k.name == "panda_link0").and_then(|k| k.location).unwrap();
        assert!((0.6..2.6).contains(&base.length()), "camera to base {} m", base.length());
    }
    let bad = std::process::Command::new(env!("CARGO_BIN_EXE_robokeygen")).args(["demo", "--frames", "2", "--clips", "3", "--out"]).arg(&dir).output().unwrap();
    assert!(!bad.status.success() && String::from_utf8_lossy(&bad.stderr).contains("at least one frame per clip"));
}
