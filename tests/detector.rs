//! The 2D keypoint detector: batch-norm folding, the FLOP budget, the dataset run in both
//! modes with the shipped weights, the DREAM copy for `lift`, eval-2d, and a tiny training run.

mod common;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use robokeygen::data::dream::{read_frame, scan_dataset, LengthUnit};
use robokeygen::data::keypoints2d::{read_keypoint_lines, Keypoint2d, KeypointLine};
use robokeygen::data::resume::PredictionWriter;
use robokeygen::data::synth::{CameraRig, IntrinsicsSource, Motion};
use robokeygen::detect::run::{detect_dataset, DetectMode, DetectRun};
use robokeygen::detect::Detector;
use robokeygen::eval::keypoints2d::evaluate_2d;
use robokeygen::lift::{builtin_weights_dir, Backend};
use robokeygen::nn::detector::{DetectorNet, DetectorNetConfig};
use robokeygen::render::dataset::{write_rgb_dataset, CropSpec, RgbSetSpec};
use robokeygen::render::randomise::{RandomConfig, Randomiser, SceneMode};
use robokeygen::render::Renderer;
use robokeygen::robot::{PackageMap, RobotModel};
use std::path::Path;
use std::sync::{Arc, OnceLock};

fn panda() -> RobotModel {
    RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default()).unwrap()
}

fn renderer() -> Option<&'static Renderer> {
    static R: OnceLock<Option<Renderer>> = OnceLock::new();
    R.get_or_init(|| {
        let ctx = robokeygen::gpu::context_or_skip("detector").unwrap()?;
        Some(Renderer::with_context(Arc::new(ctx), &panda()).unwrap())
    })
    .as_ref()
}

/// A rendered DREAM set at 320 x 240 (or crops of `crop` px), randomised, in 2-frame clips.
fn render_set(out: &Path, frames: usize, crop: Option<u32>, seed: u64) -> bool {
    let Some(r) = renderer() else { return false };
    let robot = panda();
    let k = robokeygen::camera::Intrinsics { fx: 262.5, fy: 262.5, cx: 160.0, cy: 120.0, width: 320, height: 240 };
    let rig = CameraRig { intrinsics: IntrinsicsSource::Fixed(k), ..CameraRig::default() };
    let rz = Randomiser::new(RandomConfig::default(), None).unwrap();
    let crop = crop.map(|size| CropSpec { size, ..CropSpec::detector_default() });
    let spec = RgbSetSpec { rig: &rig, motion: Motion::default(), camera_name: "small", frames, seq_len: 2, seed, randomiser: Some(&rz), scene: SceneMode::Frame, crop };
    write_rgb_dataset(std::slice::from_ref(r), &robot, &spec, out, || {}).unwrap();
    true
}

fn tiny_arch() -> DetectorNetConfig {
    DetectorNetConfig { input: 32, stem: 4, widths: [8, 8, 16], keypoints: 17, head: 20, heat_stride: 2 }
}

#[test]
fn folded_program_matches_the_batch_norm_network() {
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let net = DetectorNet::new(&tiny_arch(), VarBuilder::from_varmap(&varmap, DType::F32, &dev)).unwrap();
    // train-mode passes move the running statistics away from 0 / 1
    for i in 0..5 {
        let x = (Tensor::randn(0f32, 1.0, (4, 4, 32, 32), &dev).unwrap() * (1.0 + i as f64)).unwrap();
        net.forward(&x, true).unwrap();
    }
    let prog = net.fold().unwrap();
    let x = Tensor::randn(0f32, 1.0, (3, 4, 32, 32), &dev).unwrap();
    let a = net.forward(&x, false).unwrap();
    let b = prog.forward(&x).unwrap();
    assert_eq!(a.dims(), &[3, 18, 16, 16]);
    let diff = (a - b).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
    assert!(diff < 1e-4, "folded network differs by {diff}");
}

#[test]
fn shipped_detector_is_within_the_flop_budget() {
    let det = Detector::load(&builtin_weights_dir(), &panda(), Backend::Cpu).unwrap();
    let gflops = det.flops() as f64 / 1e9;
    // two passes on a first frame, one online
    assert!(2.0 * gflops <= 3.0, "{gflops} GFLOP per pass");
    assert!(DetectorNetConfig::compact(17).flops() as f64 / 1e9 <= 1.5);
}

#[test]
fn eval_2d_scores_perfect_lines_and_counts_misses() {
    let robot = panda();
    let ds_dir = common::dream_fixture();
    let ds = scan_dataset(&ds_dir).unwrap();
    let dir = common::scratch("detector", "eval2d");
    let path = dir.join("kps.jsonl");
    let mut w = PredictionWriter::create(&path).unwrap();
    let mut skipped = 0;
    for (i, (_, fr)) in ds.frames().enumerate() {
        if i == 0 {
            skipped = read_frame(&fr.path, LengthUnit::M).unwrap().keypoints.iter().filter(|k| k.projected_location.is_some() && robot.keypoints.find(&k.name).is_some()).count();
            continue; // a frame without a line: all its keypoints are misses
        }
        let f = read_frame(&fr.path, LengthUnit::M).unwrap();
        let kps = f.keypoints.iter().filter_map(|k| Some((k.name.clone(), Keypoint2d { uv: k.projected_location?.to_array(), confidence: 1.0, second: None }))).collect();
        w.write_line(&KeypointLine { frame: fr.name.clone(), ok: true, keypoints: Some(kps), ms: None, error: None }).unwrap();
    }
    drop(w);
    let e = evaluate_2d(&robot, &ds_dir, &path, LengthUnit::M).unwrap();
    assert_eq!(e.frames, ds.len());
    assert_eq!(e.failed_frames, 1);
    assert_eq!(e.all.median_px, 0.0);
    assert!(skipped > 0 && e.all.misses > 0 && e.all.misses <= skipped);
    let total = (e.all.n + e.all.misses) as f64;
    assert!((e.all.pck[0] - 100.0 * e.all.n as f64 / total).abs() < 1e-9);
    // every answer said confidence 1: all in the top band, and the skeletons exact
    let top = e.by_confidence.last().unwrap();
    assert_eq!((top.n, top.median_px), (e.all.n, 0.0));
    assert!(e.by_confidence[..e.by_confidence.len() - 1].iter().all(|r| r.n == 0));
    assert!((e.inlier_scale[1] - 1.0).abs() < 1e-9 && (e.skeleton_scale[1] - 1.0).abs() < 1e-9, "{:?} {:?}", e.inlier_scale, e.skeleton_scale);
}

#[test]
fn shipped_detector_runs_a_rendered_set_in_every_mode() {
    let dir = common::scratch("detector", "run");
    let data = dir.join("set");
    if !render_set(&data, 4, None, 11) {
        return;
    }
    let robot = panda();
    let det = Detector::load(&builtin_weights_dir(), &robot, Backend::Cpu).unwrap();
    for (mode, name) in [(DetectMode::Single, "single"), (DetectMode::Online, "online"), (DetectMode::TruthCrop, "truth-crop"), (DetectMode::TruthMask, "truth-mask")] {
        let out = dir.join(format!("{name}.jsonl"));
        let copy = dir.join(format!("{name}-dream"));
        let run = DetectRun { dataset: &data, out: &out, mode, dream_out: Some(&copy), units: LengthUnit::M, output: Default::default() };
        let st = detect_dataset(&robot, &det, &run, || {}).unwrap();
        assert_eq!((st.frames, st.failed), (4, 0));
        let lines = read_keypoint_lines(&out).unwrap();
        assert_eq!(lines.len(), 4);
        assert!(lines.iter().all(|l| l.ok && l.keypoints.as_ref().unwrap().len() == 17));
        // the DREAM copy carries the detections where lift reads them
        let copied = scan_dataset(&copy).unwrap();
        assert_eq!(copied.len(), 4);
        let (_, fr) = copied.frames().next().unwrap();
        let f = read_frame(&fr.path, LengthUnit::M).unwrap();
        let line = lines.iter().find(|l| l.frame == fr.name).unwrap();
        let kp = line.keypoint("panda_hand").unwrap();
        assert_eq!(f.keypoint("panda_hand").unwrap().projected_location.unwrap().to_array(), kp.uv);
        assert!(f.keypoint("panda_hand").unwrap().location.is_some(), "ground truth kept");
        // the shipped weights find the arm (a guess anywhere in the image is off by about
        // 150 px per 640); docs/results-detect.md has their real accuracy
        let e = evaluate_2d(&robot, &data, &out, LengthUnit::M).unwrap();
        assert!(e.all.median_px < 80.0, "{name}: median {:.1} px per 640", e.all.median_px);
        match mode {
            DetectMode::Single => assert!((st.passes - 2.0).abs() < 1e-9),
            DetectMode::Online => assert!(st.passes < 2.0, "online frames after the first take one pass"),
            // the crop from the truth: one pass a frame
            DetectMode::TruthCrop | DetectMode::TruthMask => assert!((st.passes - 1.0).abs() < 1e-9),
        }
    }
    // a detector trained on plain RGB reads no mask: the true one changes nothing
    let uv = |n: &str| read_keypoint_lines(&dir.join(format!("{n}.jsonl"))).unwrap().into_iter().map(|l| l.keypoint("kp07").unwrap().uv).collect::<Vec<_>>();
    assert_eq!(uv("truth-mask"), uv("truth-crop"));
}

/// Two training steps of batch 2 checkpointed under `work_dir`: the tiny runs' options.
fn two_steps(work_dir: &Path) -> robokeygen::train::TrainOptions {
    robokeygen::train::TrainOptions {
        steps: 2, batch: 2, lr: 1e-3, lr_min: 1e-5, warmup: 1, weight_decay: 0.0, clip: 1.0, ema_decay: 0.9, seed: 1,
        work_dir: work_dir.to_path_buf(), ckpt_every: 1, resume: false, stop_at: None, command: "test".into(), started_from: Vec::new(),
    }
}

/// The tiny network trained two steps on `data` from scratch, written under `dir/weights`
/// (work files under `dir/work`): that folder and the written config.
fn train_tiny(robot: &RobotModel, dir: &Path, data: &Path, augment: robokeygen::train::detector_data::DetectorAugment, loss: robokeygen::train::detector::DetectorLoss) -> (std::path::PathBuf, robokeygen::nn::detector::DetectorConfig) {
    let t = robokeygen::train::detector::DetectorTraining { arch: tiny_arch(), data: vec![data.to_path_buf()], augment, loss, init: None, opts: two_steps(&dir.join("work")), engine: Default::default(), validation: None, pretrained: None, freeze_layers: 0 };
    let weights = dir.join("weights");
    let cfg = robokeygen::train::detector::train_detector(robot, &t, &weights).unwrap().cfg;
    (weights, cfg)
}

#[test]
fn tiny_training_run_writes_weights_that_load_and_detect() {
    let dir = common::scratch("detector", "train");
    let data = dir.join("crops");
    if !render_set(&data, 4, Some(40), 5) {
        return;
    }
    let robot = panda();
    let loss = robokeygen::train::detector::DetectorLoss { peak_weight: 5.0, coord_weight: 0.2, ..Default::default() };
    let (weights, cfg) = train_tiny(&robot, &dir, &data, Default::default(), loss);
    assert_eq!(cfg.training.steps, 2);
    assert!(cfg.training.final_loss.is_finite());
    let det = Detector::load(&weights, &robot, Backend::Cpu).unwrap();
    let img = image::RgbImage::from_pixel(64, 48, image::Rgb([90, 100, 110]));
    let d = det.detect(&img, None).unwrap();
    assert_eq!(d.uv.len(), 17);
    assert!(d.uv.iter().all(|p| p.is_finite()));
    assert_eq!(det.detect(&img, Some(&d.uv)).unwrap().passes, 1);
}

/// The second stage (`train-detector --patch`): a tiny one trained on patches is written as
/// refiner.*, loads beside the shipped first stage, moves keypoints only inside their patches,
/// adds one pass, and answers alike on the CPU and the GPU; a first stage's config is no
/// second stage.
#[test]
fn a_second_stage_trains_on_patches_and_refines_inside_them() {
    use robokeygen::detect::refine::{Refiner, REFINER};
    let dir = common::scratch("detector", "refiner");
    let data = dir.join("crops");
    if !render_set(&data, 4, Some(64), 8) {
        return;
    }
    let robot = panda();
    let patch = robokeygen::train::detector_data::PatchSampling { side: (0.16, 0.24), near: 0.012, far_share: 0.25, far: 0.05 };
    let augment = robokeygen::train::detector_data::DetectorAugment { patch: Some(patch), ..Default::default() };
    let (weights, cfg) = train_tiny(&robot, &dir, &data, augment, Default::default());
    assert_eq!(cfg.patch, Some(0.2));
    assert!(weights.join("refiner.json").is_file() && !weights.join("detector.json").exists());
    // beside a copy of the shipped first stage
    let both = dir.join("both");
    std::fs::create_dir_all(&both).unwrap();
    for f in ["detector.json", "detector.safetensors"] {
        std::fs::copy(builtin_weights_dir().join(f), both.join(f)).unwrap();
    }
    for f in ["refiner.json", "refiner.safetensors"] {
        std::fs::copy(weights.join(f), both.join(f)).unwrap();
    }
    let first = Detector::load(&builtin_weights_dir(), &robot, Backend::Cpu).unwrap();
    let two = Detector::load(&both, &robot, Backend::Cpu).unwrap();
    let r = two.refiner.as_ref().expect("refiner.json beside detector.json loads as the second stage");
    let ds = scan_dataset(&data).unwrap();
    let (_, fr) = ds.frames().next().unwrap();
    let img = image::open(robokeygen::data::dream::image_path(fr).unwrap()).unwrap().to_rgb8();
    let (a, b) = (first.detect(&img, None).unwrap(), two.detect(&img, None).unwrap());
    assert_eq!(b.passes, a.passes + 1);
    for ((p, q), bx) in a.uv.iter().zip(&b.uv).zip(r.boxes(&a.uv)) {
        let bx = bx.unwrap();
        let inside = |v: f64, lo: f64| v >= lo - 0.5 && v <= lo + bx.side - 0.5;
        assert!(inside(q.x, bx.left) && inside(q.y, bx.top), "refined {q:?} outside the patch {bx:?} of {p:?}");
    }
    // the patch side is the share of the arm's extent, centred on each answer
    let ext = robokeygen::train::detector_data::extent(&a.uv);
    let bx0 = r.boxes(&a.uv)[0].unwrap();
    assert!((bx0.side - (0.2 * ext).max(robokeygen::detect::crop::MIN_SIDE)).abs() < 1e-9);
    if let Ok(gpu) = Detector::load(&both, &robot, Backend::Gpu) {
        let g = gpu.detect(&img, None).unwrap();
        for (p, q) in b.uv.iter().zip(&g.uv) {
            assert!((*p - *q).length() < 1e-2, "cpu {p:?} vs gpu {q:?}");
        }
    }
    let err = Refiner::new(Detector::load(&builtin_weights_dir(), &robot, Backend::Cpu).unwrap()).err().unwrap().to_string();
    assert!(err.contains("patch"), "{err}");
    assert_eq!(REFINER, "refiner");
}

/// The two training engines learn alike: from the same weights and seed they draw the same
/// batches and reach the same loss, weights and running statistics, to float rounding.
#[test]
fn backprop_and_candle_engines_train_alike() {
    let dir = common::scratch("detector", "engines");
    let data = dir.join("crops");
    if !render_set(&data, 4, Some(40), 6) {
        return;
    }
    let robot = panda();
    let varmap = candle_nn::VarMap::new();
    // A seeded start, so the test is the same run on every machine. Some starts are chaotic:
    // from one step on (step 5 in the runs looked at) the two engines' losses part at 1e-4
    // and their weights end 5-15 % of their movement apart, though both are right to float
    // rounding step by step; an unseeded start was such a one in about half the runs, which
    // failed CI. Of seeds 1-12 only seed 5 is; seed 1 ends 1e-4 of the movement apart,
    // 1/1000 of the bound below.
    robokeygen::nn::detector::DetectorNet::new(&tiny_arch(), robokeygen::train::init::seeded(&varmap, 1, &candle_core::Device::Cpu)).unwrap();
    let init = dir.join("init.safetensors");
    robokeygen::weights::save_tensors(&robokeygen::weights::varmap_tensors(&varmap), &init).unwrap();
    let run = |engine: robokeygen::train::Engine, name: &str| {
        let opts = robokeygen::train::TrainOptions { command: "test".into(), ..robokeygen::train::TrainOptions::with_defaults(12, 4, 2e-3, 2, dir.join(name).join("work"), 100) };
        let loss = robokeygen::train::detector::DetectorLoss { heat_sigma: 2.0, peak_weight: 10.0, mask_weight: 0.5, coord_weight: 0.5, dist_weight: 0.0 };
        let t = robokeygen::train::detector::DetectorTraining { arch: tiny_arch(), data: vec![data.clone()], augment: Default::default(), loss, init: Some(init.clone()), opts, engine, validation: None, pretrained: None, freeze_layers: 0 };
        robokeygen::train::detector::train_detector(&robot, &t, &dir.join(name)).unwrap().cfg
    };
    let ours = run(robokeygen::train::Engine::Backprop, "backprop");
    let reference = run(robokeygen::train::Engine::Candle, "candle");
    let (a, b) = (ours.training.final_loss, reference.training.final_loss);
    assert!((a - b).abs() < 2e-3 * b.abs(), "final loss {a} (backprop) against {b} (candle)");
    let wa = candle_core::safetensors::load(dir.join("backprop/detector.safetensors"), &candle_core::Device::Cpu).unwrap();
    let wb = candle_core::safetensors::load(dir.join("candle/detector.safetensors"), &candle_core::Device::Cpu).unwrap();
    assert_eq!(wa.len(), wb.len());
    for (k, x) in &wa {
        let y = &wb[k];
        // Compared as RMS over the tensor, not element by element: Adam moves a weight by
        // about lr (2e-3) a step whatever its gradient's size, so a weight whose gradient is
        // at rounding level (a dead ReLU's inputs) can step either way in the two engines,
        // and over 12 steps one such element exceeded any per-element bound in about one
        // run in four. A wrong gradient moves every element of its tensor and shows here as
        // 1e-3 of the tensor's RMS or more; the floor covers tensors of tiny values (biases).
        // The per-element agreement of one step is train::backprop::detector's gradient test.
        // The largest eighth of the differences (at least one) is left out of the RMS: in a
        // tensor of 8 values (a batch norm's bias) one such element alone is 1/sqrt(8) of
        // its step in the RMS, which failed a fresh-clone CI run (1.27e-4 against 1.07e-4).
        let vals = |t: &candle_core::Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let mut sq: Vec<f32> = vals(&(x - y).unwrap()).iter().map(|d| d * d).collect();
        sq.sort_by(f32::total_cmp);
        let keep = sq.len() - sq.len().div_ceil(8);
        let d = (sq[..keep].iter().sum::<f32>() / keep.max(1) as f32).sqrt();
        let scale = (vals(y).iter().map(|v| v * v).sum::<f32>() / vals(y).len() as f32).sqrt();
        assert!(d < 1e-3 * scale + 1e-4, "{k}: EMA weights differ by {d} RMS without the largest eighth (tensor RMS {scale})");
    }
}

#[test]
fn detector_load_names_the_bad_field() {
    let dir = common::scratch("detector", "bad");
    let robot = panda();
    std::fs::write(dir.join("detector.json"), "{\"kind\": \"detector\"}").unwrap();
    let e = format!("{:#}", Detector::load(&dir, &robot, Backend::Cpu).err().unwrap());
    assert!(e.contains("detector.json"), "{e}");
}

#[test]
fn gpu_and_cpu_detectors_agree_on_a_rendered_frame() {
    let dir = common::scratch("detector", "backends");
    let data = dir.join("set");
    if !render_set(&data, 1, None, 3) {
        return;
    }
    let robot = panda();
    let cpu = Detector::load(&builtin_weights_dir(), &robot, Backend::Cpu).unwrap();
    let gpu = Detector::load(&builtin_weights_dir(), &robot, Backend::Gpu).unwrap();
    let ds = scan_dataset(&data).unwrap();
    let (_, fr) = ds.frames().next().unwrap();
    let img = image::open(robokeygen::data::dream::image_path(fr).unwrap()).unwrap().to_rgb8();
    let (a, b) = (cpu.detect(&img, None).unwrap(), gpu.detect(&img, None).unwrap());
    for ((p, q), (c, d)) in a.uv.iter().zip(&b.uv).zip(a.confidence.iter().zip(&b.confidence)) {
        assert!((*p - *q).length() < 1e-2, "cpu {p:?} vs gpu {q:?}");
        assert!((c - d).abs() < 1e-3);
    }
}

/// `train-detector --backbone` (MoveNet's converted features with a new head) at a 64 px
/// input: the run writes a detector on pretrained features (maps at stride 4) that loads,
/// detects a frame on the CPU, and that `--init` continues.
#[test]
fn pretrained_backbone_trains_loads_and_resumes() {
    let dir = common::scratch("detector", "backbone");
    let data = dir.join("crops");
    if !render_set(&data, 4, Some(80), 9) {
        return;
    }
    let bin = env!("CARGO_BIN_EXE_robokeygen");
    let backbone = Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/movenet/movenet-lightning-features");
    let run = |out: &Path, extra: &[&str]| {
        let mut args: Vec<String> = ["train-detector", "--data", data.to_str().unwrap(), "--input", "64", "--heat-sigma", "1.0", "--steps", "3", "--batch", "2", "--lr", "1e-4", "--seed", "3", "--ckpt-every", "100"].iter().map(|s| s.to_string()).collect();
        args.extend(["--out".into(), out.join("out").display().to_string(), "--work-dir".into(), out.join("work").display().to_string()]);
        args.extend(extra.iter().map(|s| s.to_string()));
        let o = std::process::Command::new(bin).args(&args).output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    let first = dir.join("first");
    run(&first, &["--backbone", backbone.to_str().unwrap()]);
    let robot = panda();
    let det = Detector::load(&first.join("out"), &robot, Backend::Cpu).unwrap();
    assert!(det.cfg.convnet.is_some());
    assert_eq!((det.arch().input, det.arch().heat_stride, det.arch().heat_size()), (64, 4, 16));
    let img = image::RgbImage::from_pixel(96, 72, image::Rgb([90, 100, 110]));
    let d = det.detect(&img, None).unwrap();
    assert_eq!(d.uv.len(), 17);
    assert!(d.uv.iter().all(|p| p.is_finite()) && d.confidence.iter().all(|c| c.is_finite()));
    // continued from the written weights: same network, another run
    let second = dir.join("second");
    run(&second, &["--init", first.join("out/detector.safetensors").to_str().unwrap()]);
    let again = Detector::load(&second.join("out"), &robot, Backend::Cpu).unwrap();
    assert_eq!(again.cfg.convnet.as_ref().map(|c| c.layers.len()), det.cfg.convnet.as_ref().map(|c| c.layers.len()));
    // its record names the run it continued, then its own command
    let chain = &again.cfg.training.started_from;
    assert_eq!(chain.len(), 1, "{chain:?}");
    assert!(chain[0].command == det.cfg.training.command && chain[0].command.contains("--backbone"), "{chain:?}");
    assert!(again.cfg.training.command.contains("--init") && again.cfg.training.started_from[0].started_from.is_empty());
    // a compact detector's file cannot start a --backbone run
    let o = std::process::Command::new(bin)
        .args(["train-detector", "--data", data.to_str().unwrap(), "--steps", "1", "--backbone", backbone.to_str().unwrap(), "--init"])
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/panda-compact/detector.safetensors"))
        .args(["--out", dir.join("bad").to_str().unwrap(), "--work-dir", dir.join("badwork").to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("compact detector"), "{err}");
}

/// `eval-2d` counts the far-off answers that sit on a keypoint's look-alike (robot.json's
/// `twin`): lines that put kp07 at the other end of joint 4's axis are all counted there,
/// and the keypoints without a twin get no count.
#[test]
fn eval_2d_counts_answers_at_the_twin() {
    use robokeygen::data::synth_dream::{write_keypoint_dataset, KeypointSetSpec};
    let robot = panda();
    let dir = common::scratch("detector", "eval2d-twin");
    let rig = CameraRig::from_camera_arg("rs70").unwrap();
    let spec = KeypointSetSpec { rig: &rig, camera_name: "rs70", frames: 6, seq_len: 3, seed: 3, noise_px: 0.0 };
    write_keypoint_dataset(&robot, &spec, &dir.join("ds"), || {}).unwrap();
    let ds = scan_dataset(&dir.join("ds")).unwrap();
    let kp07 = robot.keypoints.find("kp07").unwrap();
    let twin = robot.keypoints.points[kp07].twin.expect("kp07 has a twin in the built-in robot.json");
    let path = dir.join("kps.jsonl");
    let mut w = PredictionWriter::create(&path).unwrap();
    for (seq, fr) in ds.frames() {
        let f = read_frame(&fr.path, LengthUnit::M).unwrap();
        let q = robokeygen::lift::frame_joints(&robot, &f, &fr.path).unwrap();
        let links = robot.chain.fk(&q);
        let at = seq.intrinsics.project(f.pose().unwrap().transform_point3(links[robot.keypoints.points[kp07].link].transform_point3(twin)));
        let kps = f
            .keypoints
            .iter()
            .filter_map(|k| Some((k.name.clone(), Keypoint2d { uv: if k.name == "kp07" { at.to_array() } else { k.projected_location?.to_array() }, confidence: 1.0, second: None })))
            .collect();
        w.write_line(&KeypointLine { frame: fr.name.clone(), ok: true, keypoints: Some(kps), ms: None, error: None }).unwrap();
    }
    drop(w);
    let e = evaluate_2d(&robot, &dir.join("ds"), &path, LengthUnit::M).unwrap();
    let t = e.at_twin.iter().find(|t| t.name == "kp07").unwrap();
    // the twin is 22 cm from kp07: beyond 10 px at rs70 on these views
    assert!(t.far > 0 && t.at_twin == t.far, "{t:?}");
    assert!(e.at_twin.iter().filter(|t| t.name != "kp07").all(|t| t.far == 0 && t.at_twin == 0), "{:?}", e.at_twin);
    assert!(e.at_twin.iter().all(|t| robot.keypoints.points[robot.keypoints.find(&t.name).unwrap()].twin.is_some()));
}
