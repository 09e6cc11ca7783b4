//! How strongly online mode pulls toward the previous frame: tracks sequences from the
//! ground truth of their first frame with the refinement alone (no networks), noisy 2D,
//! and prints AUC for a few prior weights (per pixel of estimated noise, as
//! `LiftOptions::prior_*`). Seeds differ from every test set.
//!
//! `cargo run --release --example tune_online_prior -- [CAMERA] [NOISE_PX_PER_640]`

use glam::{DVec2, DVec3};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use robokeygen::data::synth::{sample_sequence, CameraRig, Motion, View};
use robokeygen::fit::{refine, Observation, Prior, RefineConfig};
use robokeygen::robot::{PackageMap, RobotModel};

fn main() {
    let robot = RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default()).unwrap();
    let cam = std::env::args().nth(1).unwrap_or("rs70".into());
    let noise: f64 = std::env::args().nth(2).map(|s| s.parse().unwrap()).unwrap_or(1.5);
    let rig = CameraRig::from_camera_arg(&cam).unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(11);
    let seqs: Vec<Vec<View>> = (0..15).map(|_| sample_sequence(&robot, &rig, &Motion::default(), 20, &mut rng).unwrap()).collect();
    let n = Normal::new(0.0, seqs[0][0].intrinsics.noise_px(noise) + 1e-12).unwrap();
    let noisy: Vec<Vec<Vec<Option<DVec2>>>> =
        seqs.iter().map(|s| s.iter().map(|v| v.uv.iter().map(|p| Some(*p + DVec2::new(n.sample(&mut rng), n.sample(&mut rng)))).collect()).collect()).collect();
    let cfg = RefineConfig { huber_px: 3.0, ..Default::default() };
    let np = 6 + robot.dof();
    for (wr, wt, wq) in [(0.0, 0.0, 0.0), (67.0, 33.0, 6.7), (100.0, 50.0, 10.0), (150.0, 75.0, 15.0)] {
        let mut adds = vec![];
        for (s, seq) in seqs.iter().enumerate() {
            let mut state = (seq[0].t_cam_base, seq[0].q.clone());
            for (f, v) in seq.iter().enumerate() {
                let obs = Observation { alt: &[], weight: &[], intrinsics: &v.intrinsics, uv: &noisy[s][f], anchor: None };
                let r0 = refine(&robot, &obs, state.0, &state.1, None, &cfg).unwrap();
                let m = 2 * v.uv.len();
                let sigma = r0.rms_px * (m as f64 / (m - np) as f64).sqrt() / std::f64::consts::SQRT_2;
                let prior = Prior { pose: state.0, q: state.1.clone(), w_rot: wr * sigma, w_trans: wt * sigma, w_q: wq * sigma };
                let r = if f > 0 && wr > 0.0 && sigma > 0.0 { refine(&robot, &obs, r0.pose, &r0.q, Some(&prior), &cfg).unwrap() } else { r0 };
                state = (r.pose, r.q.clone());
                let gt: Vec<DVec3> = robot.keypoints.metric.iter().map(|&m| v.points_cam[m]).collect();
                let all = robot.model_points_cam(&r.pose, &r.q);
                let p: Vec<DVec3> = robot.keypoints.metric.iter().map(|&m| all[m]).collect();
                if f > 0 {
                    adds.push(robokeygen::eval::add(&p, &gt));
                }
            }
        }
        let s = robokeygen::eval::Summary::from_adds(&adds);
        println!("{cam} noise {noise}: prior per px (rot {wr}, trans {wt}, q {wq}): AUC {:.2}, median {:.4} m", s.auc, s.median);
    }
}
