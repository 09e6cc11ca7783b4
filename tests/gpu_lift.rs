//! The lifter on the GPU backend (lavapipe in CI) gives the CPU backend's answers: same
//! weights, same seeds, a few frames with small K and few steps so lavapipe stays quick.

use rand::SeedableRng;
use robokeygen::data::synth::{sample_view, CameraRig};
use robokeygen::lift::{builtin_weights_dir, Backend, FrameInput, LiftModels, LiftOptions, Lifter, Mode, TrackState};
use robokeygen::robot::{PackageMap, RobotModel};

#[test]
fn gpu_backend_lifts_like_the_cpu_backend() {
    let Some(_ctx) = robokeygen::gpu::context_or_skip("gpu_backend_lifts_like_the_cpu_backend").unwrap() else { return };
    let robot = RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default()).unwrap();
    let cpu = LiftModels::load_on(&builtin_weights_dir(), &robot, Backend::Cpu).unwrap();
    let gpu = LiftModels::load_on(&builtin_weights_dir(), &robot, Backend::Gpu).unwrap();
    assert!(gpu.gpu.is_some() && gpu.gpu_angles.is_some() && cpu.gpu.is_none() && cpu.gpu_angles.is_none());
    let rig = CameraRig::from_camera_arg("azure93").unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(31);
    let frames: Vec<FrameInput> = (0..3)
        .map(|i| {
            let v = sample_view(&robot, &rig, &mut rng).unwrap();
            FrameInput { intrinsics: v.intrinsics, uv: v.uv.iter().map(|p| Some(*p)).collect(), id: i, joints: None }
        })
        .collect();
    for mode in [Mode::Single, Mode::Online] {
        let opts = LiftOptions { mode, k: 4, steps: 6, ..Default::default() };
        let (lc, lg) = (Lifter::new(&robot, &cpu, opts.clone()).unwrap(), Lifter::new(&robot, &gpu, opts).unwrap());
        let none: Vec<Option<TrackState>> = vec![None; frames.len()];
        let first = lc.lift(&frames, &none);
        let prev: Vec<Option<TrackState>> = match mode {
            Mode::Single => none,
            Mode::Online => first.iter().map(|r| r.as_ref().ok().map(|l| l.state())).collect(),
        };
        for (c, g) in lc.lift(&frames, &prev).iter().zip(lg.lift(&frames, &prev)) {
            let (c, g) = (c.as_ref().unwrap(), g.unwrap());
            assert!((c.spread_m - g.spread_m).abs() < 1e-4, "{mode:?}: spread {} vs {}", c.spread_m, g.spread_m);
            let d = c.metric_cam.iter().zip(&g.metric_cam).map(|(a, b)| (*a - *b).length()).fold(0.0, f64::max);
            assert!(d < 1e-4, "{mode:?}: metric keypoints differ by {d} m");
        }
    }
}
