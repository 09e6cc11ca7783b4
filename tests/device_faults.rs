//! Device faults: the GPU is lost mid-run (`Device::destroy`), and a batch too large for the
//! device's buffers. Loss stops the run with an error that says so, the lines written so far
//! stay in OUT.partial, and a new Estimator on a new device resumes the run to the same
//! lines as an unbroken one. Skips without a GPU adapter unless ROBOKEYGEN_REQUIRE_GPU=1.

mod common;

use robokeygen::data::dream::LengthUnit;
use robokeygen::data::resume::OutputOptions;
use robokeygen::estimate::run::{estimate_dataset, EstimateMode, EstimateRun};
use robokeygen::estimate::Estimator;
use robokeygen::lift::{builtin_weights_dir, Backend, FrameInput, LiftModels, LiftOptions, Lifter};
use robokeygen::robot::{PackageMap, RobotModel};
use std::path::{Path, PathBuf};

fn partial(out: &Path) -> PathBuf {
    PathBuf::from(format!("{}.partial", out.display()))
}

fn run_to<'a>(set: &'a Path, out: &'a Path, resume: bool) -> EstimateRun<'a> {
    EstimateRun { input: set, camera: None, out, mode: EstimateMode::Online, overlay: None, units: LengthUnit::M, output: OutputOptions { resume, ..Default::default() } }
}

fn render_set(dir: &Path) -> PathBuf {
    let set = dir.join("set");
    common::run_bin(&["synth", "--camera", "xbox62", "--frames", "5", "--seq-len", "5", "--seed", "12", "--out", set.to_str().unwrap()]);
    set
}

#[test]
fn losing_the_device_mid_run_keeps_the_lines_and_a_new_estimator_resumes() {
    if robokeygen::gpu::context_or_skip("device loss").unwrap().is_none() {
        return;
    }
    let dir = common::scratch("device_faults", "loss");
    let set = render_set(&dir);
    let load = || Estimator::load(&builtin_weights_dir(), &RobotModel::builtin_panda_dir(), Backend::Gpu).unwrap();

    let full = dir.join("full.jsonl");
    estimate_dataset(&load(), &run_to(&set, &full, false), || {}).unwrap();

    let out = dir.join("lost.jsonl");
    let est = load();
    let ctx = est.gpu_context().expect("the GPU backend holds a device").clone();
    let mut frames = 0;
    let e = estimate_dataset(&est, &run_to(&set, &out, false), || {
        frames += 1;
        if frames == 2 {
            ctx.device.destroy();
        }
    })
    .unwrap_err();
    let msg = format!("{e:#}");
    assert!(msg.contains(robokeygen::gpu::DEVICE_LOST) && msg.contains("--resume") && msg.contains("lost.jsonl.partial"), "{msg}");
    assert_eq!(frames, 2, "the run stops at the loss");
    assert!(!out.exists());
    let kept = std::fs::read_to_string(partial(&out)).unwrap();
    assert_eq!(kept.lines().count(), 2, "the frames done before the loss are kept");
    // every later call on the lost device fails the same way
    assert!(robokeygen::gpu::is_device_lost(&est.estimate(&robokeygen::estimate::Frame { rgb: image::RgbImage::new(640, 480), intrinsics: robokeygen::camera::Intrinsics::preset("xbox62").unwrap(), id: 0 }).unwrap_err()));
    drop(est);

    // a new Estimator (a new device) goes on from the kept lines
    estimate_dataset(&load(), &run_to(&set, &out, true), || {}).unwrap();
    assert_eq!(std::fs::read_to_string(&out).unwrap(), std::fs::read_to_string(&full).unwrap());
}

#[test]
fn a_batch_too_large_for_the_device_names_the_batch_size() {
    let Some(ctx) = robokeygen::gpu::context_or_skip("out of memory").unwrap() else { return };
    let ctx = std::sync::Arc::new(ctx);
    let robot = RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default()).unwrap();
    let models = LiftModels::load_on_context(&builtin_weights_dir(), &robot, Some(ctx.clone())).unwrap();
    let k = 30;
    // enough frames that one (frames x K, hidden) activation passes the binding limit
    let row_bytes = (models.lift_cfg.arch.hidden * 4) as u64;
    let frames = (ctx.limits.max_storage_buffer_binding_size / (row_bytes * k as u64)) as usize + 1;
    let lifter = Lifter::new(&robot, &models, LiftOptions { k, steps: 2, ..Default::default() }).unwrap();
    let intrinsics = robokeygen::camera::Intrinsics::preset("xbox62").unwrap();
    let q: Vec<f64> = robot.chain.limits().iter().map(|(lo, hi)| 0.5 * (lo + hi)).collect();
    let pose = glam::DAffine3::from_translation(glam::DVec3::new(0.0, 0.0, 1.5));
    let uv: Vec<Option<glam::DVec2>> = robot.model_points_cam(&pose, &q).iter().map(|p| Some(intrinsics.project(*p))).collect();
    let inputs: Vec<FrameInput> = (0..frames).map(|i| FrameInput { alt: Vec::new(), confidence: Vec::new(), intrinsics, uv: uv.clone(), id: i as u64, joints: None }).collect();
    let prev = vec![None; frames];
    let out = lifter.lift(&inputs, &prev);
    assert_eq!(out.len(), frames);
    let e = format!("{:#}", out[0].as_ref().err().expect("the batch cannot fit"));
    assert!(e.contains(&format!("batch of {frames} frames x {k} candidates")) && e.contains("smaller"), "{e}");
}
