//! CPU stages of the lifting with the shipped weights: one DDIM run (K = 10, 20 steps, one
//! frame) in candle and on flat buffers, the flat one at online's first-frame size (K = 3,
//! 10 steps), one score network step at 3 and 192 rows, the angle network over 11 hypotheses
//! in candle and flat, one IRLS pose fit, one refinement and one
//! refinement with joint sweeps, on a fixed xbox62 view (2D off by a fixed sub-pixel
//! pattern for the last two, so that sweeps have work to do).
//!
//! cargo bench --bench lift

use candle_core::Tensor;
use criterion::{criterion_group, criterion_main, Criterion};
use rand::SeedableRng;
use robokeygen::data::synth::{sample_view, CameraRig};
use robokeygen::diffusion::{ddim_sample, ddim_sample_flat, DdimConfig, SampleInit};
use robokeygen::infer::matmul::Kernel;
use robokeygen::fit::{fit_pose, refine, refine_with_sweeps, Observation, RefineConfig, SequentialIk, DEFAULT_POSE_FIT};
use robokeygen::lift::{builtin_weights_dir, LiftModels};
use robokeygen::nn::cond::condition_row;
use robokeygen::robot::{PackageMap, RobotModel};

fn stages(c: &mut Criterion) {
    let robot = RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default()).expect("built-in Panda");
    let models = LiftModels::load(&builtin_weights_dir(), &robot).expect("shipped weights");
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    let v = sample_view(&robot, &CameraRig::from_camera_arg("xbox62").unwrap(), &mut rng).unwrap();
    let uv: Vec<_> = v.uv.iter().map(|p| Some(*p)).collect();
    let n3 = 3 * robot.keypoints.len();
    let mut cond = Vec::new();
    condition_row(&v.intrinsics, &uv, &mut cond);
    let cond_t = Tensor::from_vec(cond.clone(), (1, n3), &models.device).unwrap();
    let cfg = DdimConfig { steps: 20, eta: 1.0, k: 10, t_start: 1.0, seed: 0 };
    let sched = &models.lift_cfg.schedule;
    c.bench_function("ddim K=10 20 steps 1 frame", |b| b.iter(|| ddim_sample(&models.score, sched, &cond_t, SampleInit::Noise, &cfg, &[0]).unwrap()));
    c.bench_function("ddim flat K=10 20 steps 1 frame", |b| b.iter(|| ddim_sample_flat(&models.score_flat, sched, &cond, None, &cfg, &[0], Kernel::BySize)));
    let first = DdimConfig { steps: 10, k: 3, ..cfg };
    c.bench_function("ddim flat K=3 10 steps 1 frame", |b| b.iter(|| ddim_sample_flat(&models.score_flat, sched, &cond, None, &first, &[0], Kernel::BySize)));
    let net = &models.score_flat;
    let tproj = net.time_proj(0.5);
    let tproj = tproj.as_slice();
    for frames in [1, 64] {
        let conds: Vec<f32> = cond.iter().cycle().take(frames * n3).copied().collect();
        let cproj = net.cond_proj(&conds, frames, Kernel::BySize);
        let x = vec![0.1f32; frames * 3 * n3];
        c.bench_function(&format!("score step flat {} rows", 3 * frames), |b| b.iter(|| net.eps(&x, 3, tproj, &cproj, Kernel::BySize)));
    }
    let mut x = Vec::new();
    for _ in 0..11 {
        models.angle_frame.input(&v.points_cam, &mut x);
    }
    let xt = Tensor::from_vec(x.clone(), (11, n3), &models.device).unwrap();
    c.bench_function("angle net 11 hypotheses", |b| b.iter(|| models.angles.forward(&xt).unwrap()));
    c.bench_function("angle net flat 11 hypotheses", |b| b.iter(|| models.angles_flat.forward(&x, 11, Kernel::BySize)));
    let src = robot.model_points_base(&v.q);
    let valid = vec![true; src.len()];
    c.bench_function("IRLS pose fit 17 points", |b| b.iter(|| fit_pose(DEFAULT_POSE_FIT, &src, &v.points_cam, &valid).unwrap()));
    // 2D off by a fixed sub-pixel pattern, so the answer is not exact and sweeps run.
    let noisy: Vec<_> = v.uv.iter().enumerate().map(|(i, p)| Some(*p + glam::DVec2::new(if i % 2 == 0 { 0.6 } else { -0.6 }, 0.4))).collect();
    let obs = Observation { alt: &[], weight: &[], intrinsics: &v.intrinsics, uv: &noisy, anchor: None };
    let q0: Vec<f64> = v.q.iter().map(|q| q + 0.05).collect();
    let rc = RefineConfig::default();
    c.bench_function("refine from 0.05 rad off", |b| b.iter(|| refine(&robot, &obs, v.t_cam_base, &q0, None, &rc).unwrap()));
    let ik = SequentialIk::new(&robot);
    let start = refine(&robot, &obs, v.t_cam_base, &q0, None, &rc).unwrap();
    c.bench_function("joint sweeps 1 round", |b| {
        b.iter(|| refine_with_sweeps(&robot, &obs, start.clone(), None, &rc, 1, &|r| r.rms_px, &ik).unwrap())
    });
}

criterion_group!(benches, stages);
criterion_main!(benches);
