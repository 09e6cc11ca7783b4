//! Pose fitting (Kabsch, triplets, IRLS) and LM refinement on the built-in Panda.

use glam::{DAffine3, DMat3, DQuat, DVec2, DVec3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal, UnitSphere};
use robokeygen::camera::Intrinsics;
use robokeygen::fit::refine::{apply_update_for_test, jacobian_for_test};
use robokeygen::fit::*;
use robokeygen::robot::{PackageMap, RobotModel};

fn panda() -> RobotModel {
    RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default()).unwrap()
}

fn unit(rng: &mut StdRng) -> DVec3 {
    DVec3::from_array(UnitSphere.sample(rng))
}

fn random_q(robot: &RobotModel, rng: &mut StdRng) -> Vec<f64> {
    robot.chain.limits().iter().map(|&(lo, hi)| rng.random_range(lo..hi)).collect()
}

/// Base pose in the camera frame for a camera 1-3 m away looking at the arm.
fn camera_pose(rng: &mut StdRng) -> DAffine3 {
    let target = DVec3::new(0.0, 0.0, 0.4) + 0.1 * unit(rng);
    let mut dir = unit(rng);
    dir.z = dir.z.abs() * 0.8 + 0.1;
    let eye = target + rng.random_range(1.0..3.0) * dir.normalize();
    let fwd = (target - eye).normalize();
    let right = fwd.cross(DVec3::Z).normalize();
    let down = fwd.cross(right);
    DAffine3::from_mat3_translation(DMat3::from_cols(right, down, fwd), eye).inverse()
}

fn pose_err(a: &DAffine3, b: &DAffine3) -> f64 {
    let r = (a.matrix3 - b.matrix3).to_cols_array().iter().fold(0.0f64, |m, v| m.max(v.abs()));
    r.max((a.translation - b.translation).length())
}

/// ADD (m) over the metric points between (pose_a, q_a) and (pose_b, q_b).
fn add(robot: &RobotModel, pa: &DAffine3, qa: &[f64], pb: &DAffine3, qb: &[f64]) -> f64 {
    let (a, b) = (robot.model_points_cam(pa, qa), robot.model_points_cam(pb, qb));
    let m = &robot.keypoints.metric;
    m.iter().map(|&i| (a[i] - b[i]).length()).sum::<f64>() / m.len() as f64
}

fn project_all(robot: &RobotModel, k: &Intrinsics, pose: &DAffine3, q: &[f64]) -> Vec<Option<DVec2>> {
    robot.model_points_cam(pose, q).iter().map(|&p| Some(k.project(p))).collect()
}

#[test]
fn exact_points_give_the_exact_pose() {
    let robot = panda();
    let mut rng = StdRng::seed_from_u64(1);
    for _ in 0..50 {
        let q = random_q(&robot, &mut rng);
        let t = camera_pose(&mut rng);
        let src = robot.model_points_base(&q);
        let dst: Vec<DVec3> = src.iter().map(|&p| t.transform_point3(p)).collect();
        let w: Vec<f64> = src.iter().map(|_| rng.random_range(0.1..2.0)).collect();
        let valid = vec![true; src.len()];
        for (name, fit) in [
            ("kabsch", kabsch(&src, &dst, &w)),
            ("triplets", fit_triplets(&src, &dst, &valid)),
            ("irls", fit_irls(&src, &dst, &valid, 10)),
        ] {
            let fit = fit.unwrap_or_else(|| panic!("{name}: no fit"));
            assert!(pose_err(&fit, &t) < 1e-9, "{name}: {}", pose_err(&fit, &t));
            assert!((fit.matrix3.determinant() - 1.0).abs() < 1e-12, "{name}");
        }
    }
}

#[test]
fn kabsch_rotation_is_proper_and_degenerate_input_is_none() {
    let mut rng = StdRng::seed_from_u64(2);
    // Mirrored points: the best proper rotation still has det +1.
    let src: Vec<DVec3> = (0..10).map(|_| unit(&mut rng)).collect();
    let dst: Vec<DVec3> = src.iter().map(|p| DVec3::new(-p.x, p.y, p.z)).collect();
    let fit = kabsch(&src, &dst, &[1.0; 10]).unwrap();
    assert!((fit.matrix3.determinant() - 1.0).abs() < 1e-12);
    // Collinear, too few, mismatched, negative or NaN weights, NaN points.
    let line: Vec<DVec3> = (0..5).map(|i| DVec3::new(i as f64, 2.0 * i as f64, 0.5)).collect();
    assert!(kabsch(&line, &line, &[1.0; 5]).is_none());
    assert!(kabsch(&src[..2], &dst[..2], &[1.0; 2]).is_none());
    assert!(kabsch(&src, &dst[..9], &[1.0; 10]).is_none());
    let mut w = vec![1.0; 10];
    w[3] = -1.0;
    assert!(kabsch(&src, &dst, &w).is_none());
    w[3] = f64::NAN;
    assert!(kabsch(&src, &dst, &w).is_none());
    let mut bad = dst.clone();
    bad[4] = DVec3::NAN;
    assert!(kabsch(&src, &bad, &[1.0; 10]).is_none());
    // A zero weight ignores the NaN point.
    w = vec![1.0; 10];
    w[4] = 0.0;
    assert!(kabsch(&src, &bad, &w).is_some());
    // The robust fits skip invalid / NaN points, and need 3 usable ones.
    let mut valid = vec![true; 10];
    assert!(fit_triplets(&src, &bad, &valid).is_some());
    assert!(fit_irls(&src, &bad, &valid, 5).is_some());
    valid.iter_mut().skip(2).for_each(|v| *v = false);
    assert!(fit_triplets(&src, &dst, &valid).is_none());
    assert!(fit_irls(&src, &dst, &valid, 5).is_none());
    assert!(fit_pose(PoseFitMethod::Triplets, &line, &line, &[true; 5]).is_none());
}

#[test]
fn robust_fits_tolerate_two_outliers_of_17() {
    let robot = panda();
    let mut rng = StdRng::seed_from_u64(3);
    let noise = Normal::new(0.0, 0.01).unwrap();
    let (mut sum_k, mut sum_t, mut sum_i) = (0.0, 0.0, 0.0);
    let trials = 200;
    for _ in 0..trials {
        let q = random_q(&robot, &mut rng);
        let t = camera_pose(&mut rng);
        let src = robot.model_points_base(&q);
        let mut dst: Vec<DVec3> = src
            .iter()
            .map(|&p| t.transform_point3(p) + DVec3::new(noise.sample(&mut rng), noise.sample(&mut rng), noise.sample(&mut rng)))
            .collect();
        let a = rng.random_range(0..17);
        let b = (a + rng.random_range(1..17)) % 17;
        dst[a] += 0.2 * unit(&mut rng);
        dst[b] += 0.2 * unit(&mut rng);
        let valid = vec![true; 17];
        let k = kabsch(&src, &dst, &[1.0; 17]).unwrap();
        let tr = fit_triplets(&src, &dst, &valid).unwrap();
        let ir = fit_irls(&src, &dst, &valid, 10).unwrap();
        sum_k += add(&robot, &k, &q, &t, &q);
        sum_t += add(&robot, &tr, &q, &t, &q);
        sum_i += add(&robot, &ir, &q, &t, &q);
    }
    let (mk, mt, mi) = (sum_k / trials as f64, sum_t / trials as f64, sum_i / trials as f64);
    eprintln!("mean ADD: kabsch {mk:.4}, triplets {mt:.4}, irls {mi:.4}");
    assert!(mt < mk && mi < mk, "kabsch {mk}, triplets {mt}, irls {mi}");
}

#[test]
fn analytic_jacobian_matches_central_differences() {
    let robot = panda();
    let k = Intrinsics::preset("xbox62").unwrap();
    let mut rng = StdRng::seed_from_u64(4);
    for trial in 0..10 {
        let q_true = random_q(&robot, &mut rng);
        let pose_true = camera_pose(&mut rng);
        let uv = project_all(&robot, &k, &pose_true, &q_true);
        // Every third trial also carries 3D anchors (off the truth by a shift).
        let anchors: Vec<DVec3> = robot.model_points_cam(&pose_true, &q_true).iter().map(|p| *p + DVec3::new(0.01, -0.02, 0.03)).collect();
        let anchor = (trial % 3 == 2).then_some(Anchor3d { points: &anchors, w_px_per_m: 400.0 });
        let obs = Observation { alt: &[], weight: &[], intrinsics: &k, uv: &uv, anchor };
        // Evaluate away from the truth so residuals are not zero.
        let q: Vec<f64> = q_true.iter().map(|v| v + 0.05).collect();
        let pose = DAffine3::from_quat(DQuat::from_scaled_axis(0.03 * unit(&mut rng))) * pose_true;
        let prior = Prior {
            pose: DAffine3::from_translation(DVec3::new(0.02, -0.01, 0.03)) * DAffine3::from_quat(DQuat::from_rotation_y(0.3)) * pose_true,
            q: q_true.clone(),
            w_rot: 200.0,
            w_trans: 300.0,
            w_q: 50.0,
        };
        let prior = (trial % 2 == 1).then_some(&prior);
        let (r0, j) = jacobian_for_test(&robot, &obs, pose, &q, prior).unwrap();
        let np = 6 + q.len();
        let rows = r0.len();
        assert_eq!(j.len(), rows * np);
        assert_eq!(rows, 34 + if prior.is_some() { np } else { 0 } + if anchor.is_some() { 51 } else { 0 });
        let h = 1e-6;
        for c in 0..np {
            let mut d = vec![0.0; np];
            d[c] = h;
            let (pp, qp) = apply_update_for_test(pose, &q, &d);
            d[c] = -h;
            let (pm, qm) = apply_update_for_test(pose, &q, &d);
            let (rp, _) = jacobian_for_test(&robot, &obs, pp, &qp, prior).unwrap();
            let (rm, _) = jacobian_for_test(&robot, &obs, pm, &qm, prior).unwrap();
            for r in 0..rows {
                let fd = (rp[r] - rm[r]) / (2.0 * h);
                let an = j[r * np + c];
                assert!((fd - an).abs() <= 1e-5 * (1.0 + an.abs()), "trial {trial} row {r} col {c}: fd {fd}, analytic {an}");
            }
        }
    }
}

/// Truth, and an initial guess 5 deg and 5 cm off in pose and 0.1 rad off in every joint.
fn perturbed(robot: &RobotModel, rng: &mut StdRng) -> (DAffine3, Vec<f64>, DAffine3, Vec<f64>) {
    let q_true = random_q(robot, rng);
    let pose_true = camera_pose(rng);
    let rot = DQuat::from_axis_angle(unit(rng), 5f64.to_radians());
    let pose0 = DAffine3::from_translation(0.05 * unit(rng)) * DAffine3::from_quat(rot) * pose_true;
    let lim = robot.chain.limits();
    let q0 = q_true
        .iter()
        .zip(&lim)
        .map(|(&v, &(lo, hi))| {
            let s = if rng.random_bool(0.5) { 0.1 } else { -0.1 };
            (v + s).clamp(lo, hi)
        })
        .collect();
    (pose_true, q_true, pose0, q0)
}

fn within_limits(robot: &RobotModel, q: &[f64]) -> bool {
    q.iter().zip(robot.chain.limits()).all(|(&v, (lo, hi))| v >= lo && v <= hi)
}

#[test]
fn refine_converges_to_the_truth_from_all_17_points() {
    let robot = panda();
    let k = Intrinsics::preset("xbox62").unwrap();
    let mut rng = StdRng::seed_from_u64(5);
    let cfg = RefineConfig::default();
    for trial in 0..30 {
        let (pose_true, q_true, pose0, q0) = perturbed(&robot, &mut rng);
        let uv = project_all(&robot, &k, &pose_true, &q_true);
        let obs = Observation { alt: &[], weight: &[], intrinsics: &k, uv: &uv, anchor: None };
        let out = refine(&robot, &obs, pose0, &q0, None, &cfg).unwrap();
        let e = add(&robot, &out.pose, &out.q, &pose_true, &q_true);
        assert!(e < 1e-6, "trial {trial}: ADD {e}, rms {} px, {} iters", out.rms_px, out.iters);
        assert!(out.rms_px < 1e-6 && out.max_px < 1e-5, "trial {trial}: rms {} px", out.rms_px);
        assert!(out.converged, "trial {trial}");
        assert!(within_limits(&robot, &out.q));
        assert!(reprojection_rms(&robot, &obs, out.pose, &out.q) < 1e-6);
    }
}

#[test]
fn refine_from_the_7_metric_points_reaches_zero_reprojection() {
    let robot = panda();
    let k = Intrinsics::preset("xbox62").unwrap();
    let mut rng = StdRng::seed_from_u64(6);
    let cfg = RefineConfig::default();
    for trial in 0..30 {
        let (pose_true, q_true, pose0, q0) = perturbed(&robot, &mut rng);
        let mut uv = vec![None; robot.keypoints.len()];
        let full = project_all(&robot, &k, &pose_true, &q_true);
        for &i in &robot.keypoints.metric {
            uv[i] = full[i];
        }
        let obs = Observation { alt: &[], weight: &[], intrinsics: &k, uv: &uv, anchor: None };
        let out = refine(&robot, &obs, pose0, &q0, None, &cfg).unwrap();
        assert!(out.rms_px < 1e-6, "trial {trial}: rms {} px, {} iters", out.rms_px, out.iters);
        assert!(within_limits(&robot, &out.q));
    }
}

#[test]
fn refine_keeps_joints_within_limits() {
    let robot = panda();
    let k = Intrinsics::preset("xbox62").unwrap();
    let lim = robot.chain.limits();
    let mut rng = StdRng::seed_from_u64(7);
    for _ in 0..20 {
        // The observed arm bends past the limits; the estimate must stop at them.
        let q_out: Vec<f64> = lim
            .iter()
            .map(|&(lo, hi)| if rng.random_bool(0.5) { hi + 0.3 } else { lo - 0.3 })
            .collect();
        let pose = camera_pose(&mut rng);
        let uv = project_all(&robot, &k, &pose, &q_out);
        let obs = Observation { alt: &[], weight: &[], intrinsics: &k, uv: &uv, anchor: None };
        // Start outside the limits too: it is clamped first.
        let out = refine(&robot, &obs, pose, &q_out, None, &RefineConfig::default()).unwrap();
        assert!(within_limits(&robot, &out.q), "{:?}", out.q);
        assert!(out.rms_px.is_finite());
    }
}

#[test]
fn refine_with_a_prior_needs_few_points_and_stays_put() {
    let robot = panda();
    let k = Intrinsics::preset("xbox62").unwrap();
    let mut rng = StdRng::seed_from_u64(8);
    let (pose_true, q_true, pose0, q0) = perturbed(&robot, &mut rng);
    let full = project_all(&robot, &k, &pose_true, &q_true);
    let mut uv = vec![None; robot.keypoints.len()];
    uv[3] = full[3];
    uv[12] = full[12];
    let obs = Observation { alt: &[], weight: &[], intrinsics: &k, uv: &uv, anchor: None };
    let prior = Prior { pose: pose_true, q: q_true.clone(), w_rot: 500.0, w_trans: 500.0, w_q: 100.0 };
    assert!(refine(&robot, &obs, pose0, &q0, None, &RefineConfig::default()).is_err());
    let out = refine(&robot, &obs, pose0, &q0, Some(&prior), &RefineConfig::default()).unwrap();
    // Prior and points agree on the truth, so that is the minimum.
    let e = add(&robot, &out.pose, &out.q, &pose_true, &q_true);
    assert!(e < 1e-6, "ADD {e}");
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let robot = panda();
    let k = Intrinsics::preset("xbox62").unwrap();
    let mut rng = StdRng::seed_from_u64(9);
    let (pose_true, q_true, pose0, q0) = perturbed(&robot, &mut rng);
    let cfg = RefineConfig::default();
    let none = vec![None; robot.keypoints.len()];
    let obs = Observation { alt: &[], weight: &[], intrinsics: &k, uv: &none, anchor: None };
    let err = refine(&robot, &obs, pose0, &q0, None, &cfg).unwrap_err();
    assert!(format!("{err:#}").contains("0 points observed"), "{err:#}");
    assert!(reprojection_rms(&robot, &obs, pose0, &q0).is_infinite());
    let mut uv = project_all(&robot, &k, &pose_true, &q_true);
    uv[5] = Some(DVec2::new(f64::NAN, 3.0));
    let obs = Observation { alt: &[], weight: &[], intrinsics: &k, uv: &uv, anchor: None };
    let err = refine(&robot, &obs, pose0, &q0, None, &cfg).unwrap_err();
    assert!(format!("{err:#}").contains("uv[5]"), "{err:#}");
    let uv = project_all(&robot, &k, &pose_true, &q_true);
    let obs = Observation { alt: &[], weight: &[], intrinsics: &k, uv: &uv, anchor: None };
    assert!(refine(&robot, &Observation { alt: &[], weight: &[], intrinsics: &k, uv: &uv[..10], anchor: None }, pose0, &q0, None, &cfg).is_err());
    let mut q_nan = q0.clone();
    q_nan[2] = f64::NAN;
    assert!(refine(&robot, &obs, pose0, &q_nan, None, &cfg).is_err());
    assert!(refine(&robot, &obs, pose0, &q0[..6], None, &cfg).is_err());
    assert!(reprojection_rms(&robot, &obs, pose0, &q0[..6]).is_infinite());
    let mut bad_pose = pose0;
    bad_pose.translation.x = f64::INFINITY;
    assert!(refine(&robot, &obs, bad_pose, &q0, None, &cfg).is_err());
    let bad_k = Intrinsics { fx: 0.0, ..k };
    assert!(refine(&robot, &Observation { alt: &[], weight: &[], intrinsics: &bad_k, uv: &uv, anchor: None }, pose0, &q0, None, &cfg).is_err());
    assert!(refine(&robot, &obs, pose0, &q0, None, &RefineConfig { huber_px: 0.0, ..cfg }).is_err());
}

#[test]
fn points_behind_the_camera_give_no_nan() {
    let robot = panda();
    let k = Intrinsics::preset("xbox62").unwrap();
    let mut rng = StdRng::seed_from_u64(10);
    let (pose_true, q_true, _, q0) = perturbed(&robot, &mut rng);
    let uv = project_all(&robot, &k, &pose_true, &q_true);
    let obs = Observation { alt: &[], weight: &[], intrinsics: &k, uv: &uv, anchor: None };
    // The arm straddling the camera plane, and wholly behind it.
    for z in [0.0, -2.0] {
        let mut start = pose_true;
        start.translation.z = z;
        let out = refine(&robot, &obs, start, &q0, None, &RefineConfig::default()).unwrap();
        assert!(out.pose.matrix3.is_finite() && out.pose.translation.is_finite());
        assert!(out.q.iter().all(|v| v.is_finite()));
        assert!(!out.rms_px.is_nan() && !out.max_px.is_nan());
        // Straddling: the points in front pull the arm out; wholly behind: nothing to fit.
        if z == 0.0 {
            assert!(out.rms_px < 1e-6 && out.converged, "rms {}", out.rms_px);
        } else {
            assert!(out.rms_px.is_infinite() && !out.converged);
        }
    }
}

/// With no 2D points at all, the 3D anchors alone make a kinematic fit to 3D points.
#[test]
fn anchors_alone_fit_the_kinematic_model_to_3d_points() {
    let robot = panda();
    let k = Intrinsics::preset("xbox62").unwrap();
    let mut rng = StdRng::seed_from_u64(9);
    let cfg = RefineConfig::default();
    let none = vec![None; robot.keypoints.len()];
    for trial in 0..20 {
        let (pose_true, q_true, pose0, q0) = perturbed(&robot, &mut rng);
        let target = robot.model_points_cam(&pose_true, &q_true);
        let obs = Observation { alt: &[], weight: &[], intrinsics: &k, uv: &none, anchor: Some(Anchor3d { points: &target, w_px_per_m: 1000.0 }) };
        let r = refine(&robot, &obs, pose0, &q0, None, &cfg).unwrap();
        let got = robot.model_points_cam(&r.pose, &r.q);
        let err = got.iter().zip(&target).map(|(a, b)| (*a - *b).length()).fold(0.0, f64::max);
        assert!(err < 1e-6, "trial {trial}: {err} m");
    }
}

/// Three of 17 keypoints put 60-100 px off (a detector's gross errors): the Cauchy loss's
/// pull falls off beyond its scale, so from a start near the truth it lands nearer the
/// truth than Huber, whose far points still pull; both report `robust_px` below `rms_px`,
/// and with exact points (every error under the scale) the two are equal.
#[test]
fn cauchy_refinement_lets_far_off_keypoints_go() {
    let robot = panda();
    let k = Intrinsics::preset("xbox62").unwrap();
    let mut rng = StdRng::seed_from_u64(11);
    let (mut huber_sum, mut cauchy_sum) = (0.0, 0.0);
    for trial in 0..20 {
        let (pose_true, q_true, pose0, q0) = perturbed(&robot, &mut rng);
        let mut uv = project_all(&robot, &k, &pose_true, &q_true);
        let exact = Observation { alt: &[], weight: &[], intrinsics: &k, uv: &uv.clone(), anchor: None };
        let r = refine(&robot, &exact, pose0, &q0, None, &RefineConfig { loss: RobustLoss::Cauchy, huber_px: 3.0, ..Default::default() }).unwrap();
        assert!((r.robust_px - r.rms_px).abs() < 1e-6, "trial {trial}: exact points, robust {} rms {}", r.robust_px, r.rms_px);
        for i in [2, 7, 12] {
            let a = rng.random_range(0.0..std::f64::consts::TAU);
            uv[i] = uv[i].map(|p| p + rng.random_range(60.0..100.0) * DVec2::new(a.cos(), a.sin()));
        }
        let obs = Observation { alt: &[], weight: &[], intrinsics: &k, uv: &uv, anchor: None };
        let fit = |loss| refine(&robot, &obs, pose0, &q0, None, &RefineConfig { loss, huber_px: 3.0, ..Default::default() }).unwrap();
        let (h, c) = (fit(RobustLoss::Huber), fit(RobustLoss::Cauchy));
        assert!(h.robust_px < h.rms_px && c.robust_px < c.rms_px, "trial {trial}");
        huber_sum += add(&robot, &h.pose, &h.q, &pose_true, &q_true);
        cauchy_sum += add(&robot, &c.pose, &c.q, &pose_true, &q_true);
    }
    assert!(cauchy_sum < 0.5 * huber_sum, "mean ADD: Cauchy {} m, Huber {} m", cauchy_sum / 20.0, huber_sum / 20.0);
}

/// A second guess per point (a detector's second peak): where the first guess is the wrong
/// one, the fit takes the second, landing as near the truth as with every first guess
/// right; a wrong second guess beside a right first one changes nothing; the residual it
/// reports is that of the nearer guesses. From a start far enough off, a point can settle
/// on its wrong guess (a local minimum of the min), so most trials, not all, must be exact.
/// A second list of the wrong length is an error.
#[test]
fn second_guesses_count_where_they_are_the_nearer() {
    let robot = panda();
    let k = Intrinsics::preset("xbox62").unwrap();
    let mut rng = StdRng::seed_from_u64(12);
    let cfg = RefineConfig { loss: RobustLoss::Cauchy, huber_px: 3.0, ..Default::default() };
    let (mut with_sum, mut without_sum, mut exact) = (0.0, 0.0, 0);
    for trial in 0..10 {
        let (pose_true, q_true, pose0, q0) = perturbed(&robot, &mut rng);
        let truth = project_all(&robot, &k, &pose_true, &q_true);
        let (mut uv, mut alt) = (truth.clone(), vec![None; truth.len()]);
        for i in [1, 4, 7, 10, 13] {
            let a = rng.random_range(0.0..std::f64::consts::TAU);
            let off = rng.random_range(30.0..60.0) * DVec2::new(a.cos(), a.sin());
            // odd points: the first guess is off and the second right; even: the reverse
            if i % 2 == 1 {
                alt[i] = truth[i];
                uv[i] = truth[i].map(|p| p + off);
            } else {
                alt[i] = truth[i].map(|p| p + off);
            }
        }
        let with = refine(&robot, &Observation { alt: &alt, weight: &[], intrinsics: &k, uv: &uv, anchor: None }, pose0, &q0, None, &cfg).unwrap();
        let without = refine(&robot, &Observation { alt: &[], weight: &[], intrinsics: &k, uv: &uv, anchor: None }, pose0, &q0, None, &cfg).unwrap();
        exact += (with.rms_px < 1e-3) as usize;
        assert!(without.rms_px > 10.0, "trial {trial}: the wrong first guesses count without the second, rms {}", without.rms_px);
        with_sum += add(&robot, &with.pose, &with.q, &pose_true, &q_true);
        without_sum += add(&robot, &without.pose, &without.q, &pose_true, &q_true);
    }
    eprintln!("second guesses: {exact} of 10 trials exact; mean ADD {:.5} m with, {:.5} m without", with_sum / 10.0, without_sum / 10.0);
    assert!(exact >= 8, "{exact} of 10 trials exact with the second guesses");
    assert!(with_sum < 0.3 * without_sum, "mean ADD {} m with second guesses, {} m without", with_sum / 10.0, without_sum / 10.0);
    let (pose_true, q_true, pose0, q0) = perturbed(&robot, &mut rng);
    let uv = project_all(&robot, &k, &pose_true, &q_true);
    let short = vec![None; uv.len() - 1];
    assert!(refine(&robot, &Observation { alt: &short, weight: &[], intrinsics: &k, uv: &uv, anchor: None }, pose0, &q0, None, &cfg).is_err());
}

/// Point weights (a detector's confidences): a point the fit is told to doubt pulls less.
/// Noisy keypoints with four points moved 15-25 px: down-weighting those four gives a pose
/// nearer the truth than weighing every point alike. Weights of all 1 are no weights at
/// all, the same weight on every point under a quadratic loss leaves the least-squares
/// answer where it was, and the reported RMS stays unweighted. A weight list of the wrong
/// length or a weight outside (0, 1] is an error.
#[test]
fn point_weights_let_doubted_points_pull_less() {
    let robot = panda();
    let k = Intrinsics::preset("rs70").unwrap();
    let mut rng = StdRng::seed_from_u64(31);
    let noise = Normal::new(0.0, 1.0).unwrap();
    let cfg = RefineConfig { loss: RobustLoss::Huber, huber_px: 3.0, ..Default::default() };
    let n = robot.keypoints.len();
    let (mut weighted_sum, mut plain_sum) = (0.0, 0.0);
    for trial in 0..10 {
        let (pose_true, q_true, _, _) = perturbed(&robot, &mut rng);
        let mut uv = project_all(&robot, &k, &pose_true, &q_true);
        for p in uv.iter_mut().flatten() {
            *p += DVec2::new(noise.sample(&mut rng), noise.sample(&mut rng));
        }
        let mut weight = vec![1.0; n];
        for i in [2, 7, 10, 13] {
            let a = rng.random_range(0.0..std::f64::consts::TAU);
            uv[i] = uv[i].map(|p| p + rng.random_range(15.0..25.0) * DVec2::new(a.cos(), a.sin()));
            weight[i] = 0.05;
        }
        // from the truth, as the oracle floor starts: the weights move the optimum, not the basin
        let weighted = refine(&robot, &Observation { alt: &[], weight: &weight, intrinsics: &k, uv: &uv, anchor: None }, pose_true, &q_true, None, &cfg).unwrap();
        let plain = refine(&robot, &Observation { alt: &[], weight: &[], intrinsics: &k, uv: &uv, anchor: None }, pose_true, &q_true, None, &cfg).unwrap();
        let ones = refine(&robot, &Observation { alt: &[], weight: &vec![1.0; n], intrinsics: &k, uv: &uv, anchor: None }, pose_true, &q_true, None, &cfg).unwrap();
        assert_eq!((ones.pose, ones.q.clone(), ones.rms_px), (plain.pose, plain.q.clone(), plain.rms_px), "trial {trial}: weights of 1 are no weights");
        assert!(weighted.rms_px > plain.rms_px, "trial {trial}: the unweighted RMS of the weighted fit ({}) is the larger", weighted.rms_px);
        weighted_sum += add(&robot, &weighted.pose, &weighted.q, &pose_true, &q_true);
        plain_sum += add(&robot, &plain.pose, &plain.q, &pose_true, &q_true);
    }
    eprintln!("point weights: mean ADD {:.5} m weighted, {:.5} m plain", weighted_sum / 10.0, plain_sum / 10.0);
    assert!(weighted_sum < 0.7 * plain_sum, "mean ADD {} m weighted, {} m plain", weighted_sum / 10.0, plain_sum / 10.0);

    // one weight on every point, every error inside the quadratic zone: the same optimum
    let (pose_true, q_true, pose0, q0) = perturbed(&robot, &mut rng);
    let mut uv = project_all(&robot, &k, &pose_true, &q_true);
    for p in uv.iter_mut().flatten() {
        *p += DVec2::new(noise.sample(&mut rng), noise.sample(&mut rng));
    }
    let wide = RefineConfig { huber_px: 1e3, ..cfg };
    let a = refine(&robot, &Observation { alt: &[], weight: &[], intrinsics: &k, uv: &uv, anchor: None }, pose0, &q0, None, &wide).unwrap();
    let b = refine(&robot, &Observation { alt: &[], weight: &vec![0.5; n], intrinsics: &k, uv: &uv, anchor: None }, pose0, &q0, None, &wide).unwrap();
    assert!(add(&robot, &a.pose, &a.q, &b.pose, &b.q) < 1e-6, "a common weight moved the least-squares answer");
    assert!((a.rms_px - b.rms_px).abs() < 1e-6 && (b.robust_px - 0.5 * b.rms_px).abs() < 1e-6, "RMS unweighted, robust error weighted: {} {} {}", a.rms_px, b.rms_px, b.robust_px);

    for bad in [vec![1.0; n - 1], vec![0.0; n], vec![1.5; n], vec![f64::NAN; n]] {
        let e = refine(&robot, &Observation { alt: &[], weight: &bad, intrinsics: &k, uv: &uv, anchor: None }, pose0, &q0, None, &cfg).unwrap_err();
        assert!(format!("{e:#}").contains("weight"), "{e:#}");
    }
}

/// Confidences to weights: 1 at and above `full`, falling as the power below it, never
/// under the floor; no power or no confidences: no weights.
#[test]
fn confidence_weights_follow_the_power() {
    use robokeygen::fit::refine::{confidence_weights, MIN_WEIGHT};
    let w = confidence_weights(&[0.9, 0.7, 0.35, 0.0], 3.0, 0.7);
    assert_eq!(w.len(), 4);
    assert_eq!(w[0], 1.0);
    assert!((w[1] - 1.0).abs() < 1e-6, "{w:?}");
    assert!((w[2] - 0.125).abs() < 1e-6, "{w:?}");
    assert_eq!(w[3], MIN_WEIGHT);
    assert!(confidence_weights(&[0.5], 0.0, 0.7).is_empty());
    assert!(confidence_weights(&[], 3.0, 0.7).is_empty());
}
