//! Joint sweeps get the refinement out of basins it cannot leave by itself.

use glam::DVec3;
use rand::{Rng, SeedableRng};
use robokeygen::data::synth::{sample_view, CameraRig};
use robokeygen::fit::{refine, refine_with_sweeps, Observation, RefineConfig};
use robokeygen::robot::{PackageMap, RobotModel};

#[test]
fn sweeps_recover_from_far_off_joints() {
    let robot = RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default()).unwrap();
    let rig = CameraRig::from_camera_arg("xbox62").unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(21);
    let cfg = RefineConfig::default();
    let lim = robot.chain.limits();
    let ik = robokeygen::fit::SequentialIk::new(&robot);
    let (mut plain_ok, mut swept_ok, trials) = (0, 0, 60);
    for _ in 0..trials {
        let v = sample_view(&robot, &rig, &mut rng).unwrap();
        // Start from the truth with two joints thrown anywhere in their range.
        let mut q0 = v.q.clone();
        for _ in 0..2 {
            let d = rng.random_range(0..q0.len());
            q0[d] = rng.random_range(lim[d].0..lim[d].1);
        }
        let uv: Vec<_> = v.uv.iter().map(|p| Some(*p)).collect();
        let obs = Observation { alt: &[], weight: &[], intrinsics: &v.intrinsics, uv: &uv, anchor: None };
        let plain = refine(&robot, &obs, v.t_cam_base, &q0, None, &cfg).unwrap();
        let swept = refine_with_sweeps(&robot, &obs, plain.clone(), None, &cfg, 2, &|r| r.rms_px, &ik).unwrap();
        let err = |r: &robokeygen::fit::Refined| {
            let a = robot.model_points_cam(&r.pose, &r.q);
            a.iter().zip(&v.points_cam).map(|(x, y): (&DVec3, &DVec3)| (*x - *y).length()).fold(0.0, f64::max)
        };
        assert!(swept.rms_px <= plain.rms_px + 1e-12, "sweeps never make the fit worse");
        plain_ok += (err(&plain) < 1e-4) as usize;
        swept_ok += (err(&swept) < 1e-4) as usize;
    }
    eprintln!("exact recoveries: plain {plain_ok}/{trials}, with sweeps {swept_ok}/{trials}");
    assert!(swept_ok > plain_ok && swept_ok * 10 >= trials * 9, "plain {plain_ok}, swept {swept_ok} of {trials}");
}
