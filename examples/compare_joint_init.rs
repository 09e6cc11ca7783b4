//! Joint angles from 3D keypoints: the angle network, the closed-form sequential IK, and
//! each followed by a 3D LM fit, then the 2D refinement. Inputs are true camera-frame
//! points plus Gaussian noise (standing in for lifted points); prints median joint error
//! and how often the final 2D refinement (exact 2D) ends more than 1 cm off.
//!
//! `cargo run --release --example compare_joint_init`

use glam::DVec3;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use robokeygen::data::synth::{sample_view, CameraRig};
use robokeygen::fit::*;
use robokeygen::lift::{builtin_weights_dir, LiftModels};
use robokeygen::robot::{PackageMap, RobotModel};

fn main() {
    let robot = RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default()).unwrap();
    let models = LiftModels::load(&builtin_weights_dir(), &robot).unwrap();
    let ik = SequentialIk::new(&robot);
    let rig = CameraRig::from_camera_arg("xbox62").unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    let cfg = RefineConfig::default();
    let n3 = 3 * robot.keypoints.len();
    let none = vec![None; robot.keypoints.len()];
    let med = |v: &mut Vec<f64>| {
        v.sort_by(|a, b| a.total_cmp(b));
        v[v.len() / 2]
    };
    for noise in [0.0, 0.005, 0.01, 0.02] {
        let n = Normal::new(0.0, noise + 1e-12).unwrap();
        let (mut e_net, mut e_ik) = (vec![], vec![]);
        let mut fails = [0usize; 3];
        let trials = 300;
        for _ in 0..trials {
            let v = sample_view(&robot, &rig, &mut rng).unwrap();
            let x: Vec<DVec3> = v.points_cam.iter().map(|p| *p + DVec3::new(n.sample(&mut rng), n.sample(&mut rng), n.sample(&mut rng))).collect();
            let mut inp = vec![];
            models.angle_frame.input(&x, &mut inp);
            let raw: Vec<f32> = models.angles.forward(&candle_core::Tensor::from_vec(inp, (1, n3), &models.device).unwrap()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
            let q_net = models.angle_frame.joints(&raw);
            let pose_net = fit_pose(DEFAULT_POSE_FIT, &robot.model_points_base(&q_net), &x, &vec![true; x.len()]).unwrap();
            let (pose_ik, q_ik) = ik.solve(&robot, &x, &q_net).unwrap();
            e_net.push(q_net.iter().zip(&v.q).map(|(a, b)| (a - b).abs()).sum::<f64>() / 7.0);
            e_ik.push(q_ik.iter().zip(&v.q).map(|(a, b)| (a - b).abs()).sum::<f64>() / 7.0);
            let obs3 = Observation { alt: &[], weight: &[], intrinsics: &v.intrinsics, uv: &none, anchor: Some(Anchor3d { points: &x, w_px_per_m: 1000.0 }) };
            let fit3 = |p, q: &[f64]| refine(&robot, &obs3, p, q, None, &cfg).unwrap();
            let (ra, rb) = (fit3(pose_net, &q_net), fit3(pose_ik, &q_ik));
            let c3 = |r: &Refined| robot.model_points_cam(&r.pose, &r.q).iter().zip(&x).map(|(a, b)| (*a - *b).length_squared()).sum::<f64>();
            let both = if c3(&ra) < c3(&rb) { ra.clone() } else { rb.clone() };
            let uv: Vec<_> = v.uv.iter().map(|p| Some(*p)).collect();
            let obs = Observation { alt: &[], weight: &[], intrinsics: &v.intrinsics, uv: &uv, anchor: None };
            let gt: Vec<DVec3> = robot.keypoints.metric.iter().map(|&m| v.points_cam[m]).collect();
            for (i, start) in [ra, rb, both].iter().enumerate() {
                let r = refine(&robot, &obs, start.pose, &start.q, None, &cfg).unwrap();
                let all = robot.model_points_cam(&r.pose, &r.q);
                let p: Vec<DVec3> = robot.keypoints.metric.iter().map(|&m| all[m]).collect();
                fails[i] += (robokeygen::eval::add(&p, &gt) > 0.01) as usize;
            }
        }
        println!(
            "3D noise {:.1} cm: mean |dq| median, net {:.3} rad, IK {:.3} rad; refined > 1 cm off: net {}/{trials}, IK {}/{trials}, better of both {}/{trials}",
            noise * 100.0, med(&mut e_net), med(&mut e_ik), fails[0], fails[1], fails[2]
        );
    }
}
