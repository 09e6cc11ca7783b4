//! Answers only where the input allows one: keypoints no pose of the robot can explain (all
//! at one pixel, coordinates of 1e30, a set that reprojects far beyond any noise level) fail
//! with the reason, while a view of the robot is answered with its quality figures. And the
//! same seed and input give byte-identical lines, on the CPU and on the GPU.

mod common;

use rand::SeedableRng;
use robokeygen::data::synth::{sample_view, CameraRig};
use robokeygen::lift::{builtin_weights_dir, Backend, FrameInput, LiftModels, LiftOptions, Lifter};
use robokeygen::robot::{PackageMap, RobotModel};

fn view(robot: &RobotModel, seed: u64) -> FrameInput {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let v = sample_view(robot, &CameraRig::default(), &mut rng).unwrap();
    FrameInput { alt: Vec::new(), confidence: Vec::new(), intrinsics: v.intrinsics, uv: v.uv.iter().map(|p| Some(*p)).collect(), id: seed, joints: None }
}

#[test]
fn unexplainable_keypoints_are_refused_with_the_reason() {
    let robot = RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default()).unwrap();
    let models = LiftModels::load_on(&builtin_weights_dir(), &robot, Backend::Cpu).unwrap();
    let lifter = Lifter::new(&robot, &models, LiftOptions { k: 10, steps: 10, ..Default::default() }).unwrap();
    let good = view(&robot, 3);
    let mut one_pixel = good.clone();
    one_pixel.uv.iter_mut().for_each(|p| *p = Some(glam::DVec2::new(320.0, 240.0)));
    let mut far = good.clone();
    far.uv[5] = Some(glam::DVec2::new(1e30, 1e30));
    // the arm's own points, each moved to a different point's place: no pose fits them
    let mut scrambled = good.clone();
    let n = scrambled.uv.len();
    scrambled.uv = (0..n).map(|i| good.uv[(i * 7 + 3) % n].map(|p| glam::DVec2::new(p.x, 2.0 * 240.0 - p.y))).collect();
    for (i, p) in scrambled.uv.iter_mut().enumerate() {
        if i % 2 == 0 {
            *p = p.map(|p| glam::DVec2::new(640.0 - p.x, p.y));
        }
    }
    let inputs = vec![good, one_pixel, far, scrambled];
    let out = lifter.lift(&inputs, &vec![None; inputs.len()]);
    let answered = out[0].as_ref().expect("a view of the robot is answered");
    assert!(answered.residual_px < 5.0 && answered.spread_m.is_finite(), "{} px", answered.residual_px);
    let reason = |i: usize| format!("{:#}", out[i].as_ref().err().unwrap_or_else(|| panic!("input {i} was answered")));
    assert!(reason(1).contains("span") && reason(1).contains("one point"), "{}", reason(1));
    assert!(reason(2).contains("image sizes outside") && reason(2).contains("kp05") && reason(2).contains("1e30"), "{}", reason(2));
    assert!(reason(3).contains("reprojection residual") && reason(3).contains("no pose of the robot explains"), "{}", reason(3));
    // with the gate off the scrambled frame gets an answer, and its residual shows why not
    let open = Lifter::new(&robot, &models, LiftOptions { k: 10, steps: 10, max_residual_px: 0.0, ..Default::default() }).unwrap();
    let r = open.lift(&inputs[3..], &[None]).pop().unwrap().unwrap();
    assert!(r.residual_px > 50.0, "{}", r.residual_px);
}

fn run(args: &[&str]) {
    common::run_bin(args);
}

/// Runs the command twice into two files and returns both files' bytes.
fn twice(args: &[&str], dir: &std::path::Path, name: &str) -> (Vec<u8>, Vec<u8>) {
    let files = [dir.join(format!("{name}-a.jsonl")), dir.join(format!("{name}-b.jsonl"))];
    for f in &files {
        let mut a: Vec<&str> = args.to_vec();
        a.extend(["--out", f.to_str().unwrap()]);
        run(&a);
    }
    (std::fs::read(&files[0]).unwrap(), std::fs::read(&files[1]).unwrap())
}

#[test]
fn the_same_seed_and_input_give_byte_identical_lines_on_both_backends() {
    let dir = common::scratch("answers", "determinism");
    let ds = dir.join("kp");
    run(&["synth-keypoints", "--frames", "8", "--seq-len", "4", "--noise-px", "1.5", "--seed", "2", "--out", ds.to_str().unwrap()]);
    let gpu = robokeygen::gpu::context_or_skip("determinism").unwrap().is_some();
    let backends: &[&str] = if gpu { &["cpu", "gpu"] } else { &["cpu"] };
    let set = dir.join("set");
    if gpu {
        run(&["synth", "--camera", "xbox62", "--frames", "4", "--seq-len", "4", "--seed", "3", "--out", set.to_str().unwrap()]);
    }
    for backend in backends {
        for mode in ["single", "online"] {
            let (a, b) = twice(&["lift", ds.to_str().unwrap(), "--mode", mode, "--k", "10", "--steps", "8", "--seed", "7", "--backend", backend], &dir, &format!("lift-{backend}-{mode}"));
            assert_eq!(a.split(|&c| c == b'\n').filter(|l| !l.is_empty()).count(), 8);
            assert!(a == b, "lift --backend {backend} --mode {mode}: two runs differ");
            if gpu {
                let (a, b) = twice(&["estimate", set.to_str().unwrap(), "--mode", mode, "--backend", backend], &dir, &format!("estimate-{backend}-{mode}"));
                assert_eq!(a.split(|&c| c == b'\n').filter(|l| !l.is_empty()).count(), 4);
                assert!(a == b, "estimate --backend {backend} --mode {mode}: two runs differ");
            }
        }
    }
}
