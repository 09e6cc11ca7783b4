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

/// `robokeygen experiments backends` on a tiny configuration: the report is written and
/// every row agrees (so the command behind the GPU parity figures cannot rot).
#[test]
fn experiments_backends_tiny_agrees() {
    let Some(_ctx) = robokeygen::gpu::context_or_skip("experiments_backends_tiny_agrees").unwrap() else { return };
    let dir = std::env::temp_dir().join(format!("robokeygen-test-backends-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = dir.join("gpu.md");
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_robokeygen"))
        .args(["experiments", "backends", "--frames", "2", "--seq-len", "2", "--cameras", "azure93", "--k", "3", "--steps", "3"])
        .arg("--out")
        .arg(&out)
        .arg("--work-dir")
        .arg(dir.join("work"))
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let md = std::fs::read_to_string(&out).unwrap();
    assert_eq!(md.lines().filter(|l| l.starts_with("| azure93 |")).count(), 4, "{md}");
    assert!(md.contains("All rows within 0.5 AUC: yes."), "{md}");
}
