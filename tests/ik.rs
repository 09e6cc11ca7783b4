//! Closed-form sequential IK: exact 3D keypoints give back the exact joints and pose.

use rand::SeedableRng;
use robokeygen::data::synth::{sample_view, CameraRig};
use robokeygen::fit::SequentialIk;
use robokeygen::robot::{PackageMap, RobotModel};

#[test]
fn sequential_ik_inverts_fk_exactly() {
    let robot = RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default()).unwrap();
    let ik = SequentialIk::new(&robot);
    let rig = CameraRig::default();
    let mut rng = rand::rngs::StdRng::seed_from_u64(8);
    for trial in 0..200 {
        let v = sample_view(&robot, &rig, &mut rng).unwrap();
        // Start from the middle of the limits: the IK must not need a good guess.
        let mid: Vec<f64> = robot.chain.limits().iter().map(|(lo, hi)| (lo + hi) / 2.0).collect();
        let (pose, q) = ik.solve(&robot, &v.points_cam, &mid).unwrap();
        let err = robot.model_points_cam(&pose, &q).iter().zip(&v.points_cam).map(|(a, b)| (*a - *b).length()).fold(0.0, f64::max);
        assert!(err < 1e-9, "trial {trial}: {err} m");
        for (a, b) in q.iter().zip(&v.q) {
            assert!((a - b).abs() < 1e-7, "trial {trial}: {q:?} vs {:?}", v.q);
        }
    }
}
