//! The segmentation stage: its mask network on the CPU and in WGSL agree, its regions and
//! crop, a tiny training run on renders that loads and places the detector's crop, the
//! masks `label --masks` draws for real frames, and clear errors on bad input.

mod common;

use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use glam::DVec2;
use robokeygen::data::dream::{read_frame, write_frame, LengthUnit};
use robokeygen::data::synth::{CameraRig, IntrinsicsSource, Motion};
use robokeygen::detect::crop::CropBox;
use robokeygen::detect::Detector;
use robokeygen::lift::{builtin_weights_dir, Backend};
use robokeygen::nn::detector::{DetectorNet, DetectorNetConfig};
use robokeygen::nn::segmenter::SegmenterConfig;
use robokeygen::render::dataset::{write_rgb_dataset, RgbSetSpec};
use robokeygen::render::randomise::{RandomConfig, Randomiser, SceneMode};
use robokeygen::render::Renderer;
use robokeygen::robot::{PackageMap, RobotModel};
use robokeygen::segment::{ArmMask, Segmenter};
use std::path::Path;
use std::sync::{Arc, OnceLock};

fn panda() -> RobotModel {
    RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default()).unwrap()
}

fn context() -> Option<Arc<robokeygen::gpu::GpuContext>> {
    static C: OnceLock<Option<Arc<robokeygen::gpu::GpuContext>>> = OnceLock::new();
    C.get_or_init(|| robokeygen::gpu::context_or_skip("segment").unwrap().map(Arc::new)).clone()
}

/// Rendered whole frames at 320 x 240 with masks, in 2-frame clips.
fn render_set(out: &Path, frames: usize, seed: u64) -> bool {
    let Some(ctx) = context() else { return false };
    let robot = panda();
    let r = Renderer::with_context(ctx, &robot).unwrap();
    let k = robokeygen::camera::Intrinsics { fx: 262.5, fy: 262.5, cx: 160.0, cy: 120.0, width: 320, height: 240 };
    let rig = CameraRig { intrinsics: IntrinsicsSource::Fixed(k), ..CameraRig::default() };
    let rz = Randomiser::new(RandomConfig::default(), None).unwrap();
    let spec = RgbSetSpec { rig: &rig, motion: Motion::default(), camera_name: "small", frames, seq_len: 2, seed, randomiser: Some(&rz), scene: SceneMode::Frame, crop: None };
    write_rgb_dataset(std::slice::from_ref(&r), &robot, &spec, out, || {}).unwrap();
    true
}

fn tiny_config() -> SegmenterConfig {
    SegmenterConfig { kind: "segmenter".into(), arch: DetectorNetConfig { input: 32, stem: 4, widths: [8, 8, 16], keypoints: 0, head: 6, heat_stride: 2 }, threshold: 0.5, training: Default::default(), convnet: None }
}

/// The folded network of a segmenter of random weights whose batch norms have moved off 0 / 1.
fn random_program() -> robokeygen::nn::detector::Program {
    let cfg = tiny_config();
    let varmap = VarMap::new();
    let net = DetectorNet::new(&cfg.arch, robokeygen::train::init::seeded(&varmap, 3, &Device::Cpu)).unwrap();
    for i in 0..3 {
        let x = Tensor::randn(0.2f32 * i as f32, 1.0, (2, 4, 32, 32), &Device::Cpu).unwrap();
        candle_core::ModuleT::forward_t(&net, &x, true).unwrap();
    }
    // the seeded head starts near zero; give it weights of unit scale so that the map
    // carries the whole network's signal
    let head = varmap.data().lock().unwrap().get("head.conv.weight").unwrap().clone();
    head.set(&Tensor::randn(0f32, 1.0, head.shape(), &Device::Cpu).unwrap()).unwrap();
    net.fold().unwrap()
}

/// The mask logits of the WGSL kernels (lavapipe in CI) equal the candle reference's.
#[test]
fn gpu_and_cpu_segmenters_agree() {
    let Some(ctx) = context() else { return };
    let program = random_program();
    let cpu = Segmenter::from_program(tiny_config(), program.clone(), None).unwrap();
    let gpu = Segmenter::from_program(tiny_config(), program, Some(ctx)).unwrap();
    let img = image::RgbImage::from_fn(60, 44, |x, y| image::Rgb([(x * 4) as u8, (y * 5) as u8, ((x * y) % 251) as u8]));
    assert_eq!(cpu.mask(&img).unwrap().prob.len(), 16 * 16);
    let (_, x) = cpu.input(&img);
    let (a, b) = (cpu.logits(&x, 1).unwrap(), gpu.logits(&x, 1).unwrap());
    let scale = a.iter().fold(0f32, |m, v| m.max(v.abs()));
    let worst = a.iter().zip(&b).map(|(p, q)| (p - q).abs()).fold(0f32, f32::max);
    assert!(worst <= 1e-4 * scale.max(1e-3), "cpu and gpu mask logits differ by {worst} (largest {scale})");
    let spread = a.iter().fold((f32::MAX, f32::MIN), |(lo, hi), &p| (lo.min(p), hi.max(p)));
    assert!(spread.1 - spread.0 > 0.1 * scale, "a constant map tests nothing: {spread:?}");
}

/// A blob in the map becomes a crop holding it in image pixels, a speck beside it is
/// dropped, and the image mask is the blob's.
#[test]
fn the_mask_places_a_crop_around_its_main_region() {
    // a 100 x 100 image seen at input 20 (map 10 x 10, 10 image px per map pixel)
    let mut prob = vec![0f32; 100];
    for j in 3..6 {
        for i in 2..5 {
            prob[j * 10 + i] = 0.9;
        }
    }
    prob[9 * 10 + 9] = 0.9;
    let m = ArmMask { bx: CropBox::full_image(100, 100), input: 20, stride: 2, side: 10, prob, threshold: 0.5, width: 100, height: 100 };
    let (lo, hi) = m.arm_bounds().unwrap();
    assert!((lo - DVec2::new(19.5, 29.5)).length() < 1e-9 && (hi - DVec2::new(49.5, 59.5)).length() < 1e-9, "{lo:?} {hi:?}");
    let bx = m.crop(1.0).unwrap();
    assert!((bx.side - 30.0).abs() < 1e-9 && (bx.left - 20.0).abs() < 1e-9 && (bx.top - 30.0).abs() < 1e-9, "{bx:?}");
    let img = m.image_mask();
    assert!(img[35 * 100 + 25] && !img[5 * 100 + 5]);
    assert_eq!(img.iter().filter(|&&v| v).count(), 30 * 30 + 100, "blob and speck at image size");
    let empty = ArmMask { prob: vec![0.1; 100], ..m };
    assert!(empty.crop(1.15).is_none());
}

/// `train-segmenter` for a few steps on renders writes weights that `segment` scores
/// against the frames' masks, and that the detector picks up from its folder to place the
/// crop of a frame without a prior.
#[test]
fn a_tiny_segmenter_trains_scores_and_places_the_detectors_crop() {
    let dir = common::scratch("segment", "train");
    let data = dir.join("frames");
    if !render_set(&data, 4, 11) {
        return;
    }
    let weights = dir.join("weights");
    for name in ["detector.json", "detector.safetensors"] {
        std::fs::create_dir_all(&weights).unwrap();
        std::fs::copy(builtin_weights_dir().join(name), weights.join(name)).unwrap();
    }
    let work = dir.join("work");
    let out = common::run_bin(&["train-segmenter", "--data", data.to_str().unwrap(), "--input", "32", "--stem", "4", "--widths", "8,8,16", "--head", "6", "--steps", "3", "--batch", "2", "--ckpt-every", "1", "--out", weights.to_str().unwrap(), "--work-dir", work.to_str().unwrap(), "--val-data", data.to_str().unwrap(), "--val-every", "3"]);
    assert!(out.contains("segmenter: 3 steps"), "{out}");
    let val = std::fs::read_to_string(work.join("segmenter.val.jsonl")).unwrap();
    assert_eq!(val.lines().count(), 2, "the start and step 3: {val}");
    assert!(val.contains("mean_iou"), "{val}");
    let lines = dir.join("masks.jsonl");
    let out = common::run_bin(&["segment", data.to_str().unwrap(), "--weights", weights.to_str().unwrap(), "--backend", "cpu", "--out", lines.to_str().unwrap()]);
    assert!(out.contains("segment: 4 frames (0 failed"), "{out}");
    let text = std::fs::read_to_string(&lines).unwrap();
    assert_eq!(text.lines().count(), 4);
    assert!(text.lines().all(|l| l.contains("\"iou\":")), "{text}");

    let robot = panda();
    let det = Detector::load(&weights, &robot, Backend::Cpu).unwrap();
    let seg = det.segmenter.as_ref().expect("the detector loads the segmenter beside it");
    let img = image::RgbImage::from_fn(64, 48, |x, y| image::Rgb([(x * 3) as u8, (y * 4) as u8, 90]));
    let d = det.detect(&img, None).unwrap();
    assert_eq!(d.passes, 2);
    match seg.mask(&img).unwrap().crop(seg.margin) {
        Some(bx) => assert_eq!(d.crop, bx, "the crop is the mask's"),
        // no arm in the mask: the whole-image pass places the crop
        None => assert!(d.crop.side >= robokeygen::detect::crop::MIN_SIDE),
    }
}

/// `label --masks` draws each labelled frame's arm: the mask covers the pixel the base
/// projects to, as a render of the same pose does.
#[test]
fn label_draws_the_arm_mask_of_each_frame() {
    let Some(ctx) = context() else { return };
    let robot = panda();
    let dir = common::scratch("segment", "label");
    let seq = dir.join("seq00");
    std::fs::create_dir_all(&seq).unwrap();
    let src = common::dream_fixture().join("seq00");
    std::fs::copy(src.join("_camera_settings.json"), seq.join("_camera_settings.json")).unwrap();
    let mut f = read_frame(&src.join("000000.json"), LengthUnit::M).unwrap();
    f.keypoints.clear();
    write_frame(&seq.join("000000.json"), &f).unwrap();
    let r = Renderer::with_context(ctx, &robot).unwrap();
    let st = robokeygen::data::label::label_dataset(&robot, &dir, LengthUnit::M, Some(&r)).unwrap();
    assert!(st.failed.is_empty(), "{:?}", st.failed);
    let mask = image::open(seq.join("000000.mask.png")).unwrap().to_luma8();
    let labelled = read_frame(&seq.join("000000.json"), LengthUnit::M).unwrap();
    let uv = robokeygen::lift::input::frame_uv(&robot, &labelled);
    let on = mask.pixels().filter(|p| p.0[0] > 0).count();
    assert!(on > 500, "{on} arm pixels");
    // the link-3 origin (inside the arm's body) lies on the mask
    let p = uv[robot.keypoints.points.iter().position(|p| p.names.iter().any(|n| n == "panda_link3")).unwrap()].unwrap();
    assert!(mask.get_pixel(p.x.round() as u32, p.y.round() as u32).0[0] > 0, "link 3 at {p:?} is off the mask");
}

/// Bad input: a weights folder without a segmenter, frames without masks to train on, a
/// config of the wrong shape.
#[test]
fn segmenter_bad_input_is_a_clear_error() {
    let dir = common::scratch("segment", "bad");
    let err = common::run_err(&["segment", dir.to_str().unwrap(), "--weights", dir.to_str().unwrap()]);
    assert!(err.contains("segmenter.json"), "{err}");
    let seq = dir.join("set/seq00");
    std::fs::create_dir_all(&seq).unwrap();
    let src = common::dream_fixture().join("seq00");
    for name in ["_camera_settings.json", "000000.json"] {
        std::fs::copy(src.join(name), seq.join(name)).unwrap();
    }
    image::RgbImage::from_pixel(64, 48, image::Rgb([9, 9, 9])).save(seq.join("000000.rgb.jpg")).unwrap();
    let err = common::run_err(&["train-segmenter", "--data", dir.join("set").to_str().unwrap(), "--steps", "1", "--out", dir.join("w").to_str().unwrap(), "--work-dir", dir.join("work").to_str().unwrap()]);
    assert!(err.contains("000000.mask.png"), "{err}");
    let mut cfg = tiny_config();
    cfg.arch.keypoints = 3;
    let e = cfg.check("segmenter.json").unwrap_err().to_string();
    assert!(e.contains("segmenter.json") && e.contains("arch.keypoints 3"), "{e}");
    cfg.arch.keypoints = 0;
    cfg.threshold = 1.5;
    assert!(cfg.check("segmenter.json").unwrap_err().to_string().contains("threshold 1.5"));
}

/// A detector trained on masked crops greys every crop's background by the segmentation
/// stage's mask (grown by its `mask_input` pixels); one trained on plain RGB ignores it.
#[test]
fn a_mask_reading_detector_greys_the_background_of_its_crop() {
    let robot = panda();
    let mut det = Detector::load(&builtin_weights_dir(), &robot, Backend::Cpu).unwrap();
    let img = image::RgbImage::from_pixel(100, 100, image::Rgb([250, 10, 130]));
    let mut prob = vec![0f32; 100];
    prob[4 * 10 + 4] = 0.9; // image pixels 40-49 in both axes
    let m = ArmMask { bx: CropBox::full_image(100, 100), input: 20, stride: 2, side: 10, prob, threshold: 0.5, width: 100, height: 100 };
    let bx = CropBox { left: 0.0, top: 0.0, side: 100.0 };
    let s = det.arch().input;
    let plain = det.input(&img, &bx, None, Some(&m));
    assert!(plain[..3 * s * s].iter().all(|&v| v != 0.0), "a plain-RGB detector's crop is not masked");
    det.cfg.mask_input = Some(2);
    let x = det.input(&img, &bx, None, Some(&m));
    let at = |ch: usize, u: f64, v: f64| {
        let p = bx.to_crop(DVec2::new(u, v), s as u32);
        x[ch * s * s + p.y.round() as usize * s + p.x.round() as usize]
    };
    for ch in 0..3 {
        assert_eq!(at(ch, 10.0, 10.0), 0.0, "the background is mid-grey (0 after the -0.5 shift)");
        assert_eq!(at(ch, 80.0, 45.0), 0.0);
        assert_ne!(at(ch, 45.0, 45.0), 0.0, "the arm is left as it is");
    }
}

/// A mask given at image pixels (the truth `label --masks` draws, for `detect --mode
/// truth-mask`) says arm exactly where the file does, on a frame that is not square, and
/// places the crop around just those pixels.
#[test]
fn a_mask_from_an_image_is_the_arm_exactly_where_the_file_is() {
    let mut g = image::GrayImage::new(40, 30);
    for (x, y) in [(3, 2), (4, 2), (30, 25), (39, 29)] {
        g.put_pixel(x, y, image::Luma([255]));
    }
    let m = ArmMask::from_image_mask(&g);
    let on = m.image_mask();
    assert_eq!(on.len(), 40 * 30);
    for (i, &v) in on.iter().enumerate() {
        let (x, y) = ((i % 40) as u32, (i / 40) as u32);
        assert_eq!(v, g.get_pixel(x, y).0[0] > 0, "pixel ({x}, {y})");
    }
    let (lo, hi) = m.arm_bounds().unwrap();
    assert!((lo - DVec2::new(2.5, 1.5)).length() < 1e-9 && (hi - DVec2::new(39.5, 29.5)).length() < 1e-9, "{lo} {hi}");
    assert!(!ArmMask::from_image_mask(&image::GrayImage::new(8, 8)).arm_bounds().is_some());
}

/// Training batches with `mask_input` 1 grey exactly the pixels off the sample's mask.
#[test]
fn masked_training_crops_keep_only_the_arm() {
    use robokeygen::train::detector_data::{detector_batch, CropSample, DetectorAugment};
    let size = 32u32;
    let mask: Vec<u16> = (0..size * size).map(|p| ((p % size) < 16) as u16).collect();
    let rgb: Vec<u8> = (0..size * size * 3).map(|i| (i % 200) as u8 + 30).collect();
    let data = vec![CropSample { size, rgb, mask, uv: vec![DVec2::new(8.0, 8.0); 17], prev: None }];
    let cfg = DetectorNetConfig { input: 32, stem: 4, widths: [8, 8, 16], keypoints: 17, head: 20, heat_stride: 2 };
    let aug = DetectorAugment { side: (1.0, 1.0), mask_input: 1.0, mask_grow: 0, noise: 0.0, ..DetectorAugment::default() };
    let mut rng = <rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(4);
    let b = detector_batch(&data, &cfg, &aug, 1.5, 1, &mut rng).unwrap();
    let n = 32 * 32;
    let off: Vec<usize> = (0..n).filter(|p| b.x[*p] == 0.0 && b.x[n + p] == 0.0 && b.x[2 * n + p] == 0.0).collect();
    // the crop is centred with a small jitter: about half its columns are off the mask
    assert!(off.len() > n / 3 && off.len() < 2 * n / 3, "{} of {n} pixels greyed", off.len());
    assert!(off.iter().all(|p| p % 32 >= 12), "only the unmasked side is greyed");
}

/// `train-segmenter --backbone` (MoveNet Lightning's features with a one-map head and a
/// fine branch) at a 64 px input for two steps: the weights load, the mask is at stride 2,
/// the CPU and WGSL passes agree, and `--init` continues the run on the same network.
#[test]
fn a_segmenter_on_pretrained_features_trains_loads_and_agrees_on_the_gpu() {
    let Some(ctx) = context() else { return };
    let dir = common::scratch("segment", "backbone");
    let data = dir.join("frames");
    if !render_set(&data, 2, 13) {
        return;
    }
    let backbone = Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/movenet/movenet-lightning-features");
    let weights = dir.join("w");
    let args = |out: &Path, work: &Path, init: Option<&Path>| {
        let mut v: Vec<String> = ["train-segmenter", "--data", data.to_str().unwrap(), "--input", "64", "--fine-head", "8", "--steps", "2", "--batch", "2", "--ckpt-every", "1"].iter().map(|s| s.to_string()).collect();
        v.extend(["--out".into(), out.display().to_string(), "--work-dir".into(), work.display().to_string()]);
        match init {
            Some(i) => v.extend(["--init".into(), i.display().to_string()]),
            None => v.extend(["--backbone".into(), backbone.display().to_string()]),
        }
        v
    };
    let a = args(&weights, &dir.join("work"), None);
    common::run_bin(&a.iter().map(String::as_str).collect::<Vec<_>>());
    let cpu = Segmenter::load(&weights, None).unwrap();
    let gpu = Segmenter::load(&weights, Some(ctx)).unwrap();
    assert_eq!((cpu.cfg.arch.heat_stride, cpu.cfg.arch.heat_size()), (2, 32));
    assert!(cpu.cfg.convnet.is_some());
    let img = image::RgbImage::from_fn(80, 60, |x, y| image::Rgb([(x * 3) as u8, (y * 4) as u8, ((x + y) * 2) as u8]));
    let (_, x) = cpu.input(&img);
    let (p, q) = (cpu.logits(&x, 1).unwrap(), gpu.logits(&x, 1).unwrap());
    assert_eq!(p.len(), 32 * 32);
    let scale = p.iter().fold(0f32, |m, v| m.max(v.abs()));
    let worst = p.iter().zip(&q).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
    assert!(worst <= 1e-3 * scale.max(1e-3), "cpu and gpu differ by {worst} (largest {scale})");
    let b = args(&dir.join("w2"), &dir.join("work2"), Some(&weights.join("segmenter.safetensors")));
    let out = common::run_bin(&b.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(out.contains("segmenter: 2 steps"), "{out}");
    let cfg: SegmenterConfig = robokeygen::weights::read_config(&dir.join("w2/segmenter.json")).unwrap();
    assert!(cfg.convnet.is_some() && cfg.training.started_from.len() == 1, "the chain names the first run");
}
