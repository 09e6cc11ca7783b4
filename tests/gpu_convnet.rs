//! The pretrained-feature network on the device (gpu::convnet, shaders/convnet.wgsl)
//! against the CPU forward (robokeygen::gpu::selftest::convnet, which `robokeygen selftest
//! gpu` runs too), and a detector on MoveNet's features detecting alike on both. Runs on
//! lavapipe in CI; skips when no adapter exists unless ROBOKEYGEN_REQUIRE_GPU=1.

use robokeygen::gpu::selftest::{convnet, Size};
use robokeygen::gpu::GpuContext;
use std::sync::{Arc, OnceLock};

fn ctx() -> Option<Arc<GpuContext>> {
    static CTX: OnceLock<Option<Arc<GpuContext>>> = OnceLock::new();
    CTX.get_or_init(|| robokeygen::gpu::context_or_skip("gpu_convnet").unwrap().map(Arc::new)).clone()
}

#[test]
fn convnet_kernels_and_movenet_match_the_cpu() {
    let Some(ctx) = ctx() else { return };
    for c in convnet::all(&ctx, Size::Full).unwrap() {
        eprintln!("{}", c.line());
        c.assert_passed();
    }
}

/// A detector on MoveNet's features with a new head, and with the fine head on top (maps
/// at stride 2; its last layer's weights set non-zero, as training leaves them): the GPU
/// engine's keypoints are the CPU engine's (same crops, same decoding).
#[test]
fn pretrained_detector_detects_alike_on_gpu_and_cpu() {
    let Some(ctx) = ctx() else { return };
    use robokeygen::detect::Detector;
    use robokeygen::nn::convnet::ConvNet;
    use robokeygen::nn::detector::DetectorConfig;
    let movenet = ConvNet::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/movenet"), "movenet-lightning-features").unwrap();
    let coarse = movenet.with_head(18, 64, 1).unwrap();
    let mut fine = coarse.with_fine_head(8, 2).unwrap();
    for (i, w) in fine.weights.get_mut("fine_out.w").unwrap().iter_mut().enumerate() {
        *w = ((i * 7) % 11) as f32 / 50.0 - 0.1;
    }
    let shipped: DetectorConfig = robokeygen::weights::read_config(&robokeygen::lift::builtin_weights_dir().join("detector.json")).unwrap();
    for (net, stride) in [(coarse, 4), (fine, 2)] {
        let cfg = DetectorConfig { arch: robokeygen::nn::detector::DetectorNetConfig { input: 64, heat_stride: stride, ..shipped.arch.clone() }, convnet: Some(net.cfg.clone()), ..shipped.clone() };
        let cpu = Detector::from_convnet(cfg.clone(), net.clone(), None).unwrap();
        let gpu = Detector::from_convnet(cfg, net, Some(ctx.clone())).unwrap();
        assert!(gpu.backend_name().starts_with("gpu"), "{}", gpu.backend_name());
        let img = image::RgbImage::from_fn(120, 90, |x, y| image::Rgb([(x * 2) as u8, (y * 3) as u8, ((x + y) % 256) as u8]));
        let (a, b) = (cpu.detect(&img, None).unwrap(), gpu.detect(&img, None).unwrap());
        for (p, q) in a.uv.iter().zip(&b.uv) {
            assert!((*p - *q).length() < 1e-2, "stride {stride}: {p} against {q}");
        }
    }
}
