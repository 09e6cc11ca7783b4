//! Compares the pose fits (plain Kabsch, REDE-like triplets, IRLS) on simulated lifted
//! keypoints of the built-in Panda, then times LM refinement from the default fit.
//!
//! `cargo run --release --example compare_pose_fit [TRIALS]` (default 2000, fixed seed).
//! ADD: mean distance over the 7 metric points between the true pose and the fitted pose,
//! both applied to the TRUE joints (so it measures the pose fit alone).

use glam::{DAffine3, DMat3, DVec2, DVec3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal, UnitSphere};
use robokeygen::camera::Intrinsics;
use robokeygen::fit::{fit_pose, kabsch, refine, Observation, PoseFitMethod, RefineConfig, DEFAULT_POSE_FIT};
use robokeygen::robot::{PackageMap, RobotModel};
use std::time::Instant;

fn unit(rng: &mut StdRng) -> DVec3 {
    DVec3::from_array(UnitSphere.sample(rng))
}

fn gauss3(rng: &mut StdRng, n: &Normal<f64>) -> DVec3 {
    DVec3::new(n.sample(rng), n.sample(rng), n.sample(rng))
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

/// ADD (m) over the metric points between (pa, qa) and (pb, qb).
fn add(robot: &RobotModel, pa: &DAffine3, qa: &[f64], pb: &DAffine3, qb: &[f64]) -> f64 {
    let (a, b) = (robot.model_points_cam(pa, qa), robot.model_points_cam(pb, qb));
    let m = &robot.keypoints.metric;
    m.iter().map(|&i| (a[i] - b[i]).length()).sum::<f64>() / m.len() as f64
}

struct Trial {
    q_true: Vec<f64>,
    q_pred: Vec<f64>,
    pose: DAffine3,
    src: Vec<DVec3>,
    dst: Vec<DVec3>,
}

fn make_trial(robot: &RobotModel, rng: &mut StdRng, sigma: f64, outliers: usize) -> Trial {
    let lim = robot.chain.limits();
    let q_true: Vec<f64> = lim.iter().map(|&(lo, hi)| rng.random_range(lo..hi)).collect();
    let jn = Normal::new(0.0, 0.05).unwrap();
    let q_pred: Vec<f64> = q_true.iter().map(|v| v + jn.sample(rng)).collect();
    let pose = camera_pose(rng);
    let pn = Normal::new(0.0, sigma).unwrap();
    let src = robot.model_points_base(&q_pred);
    let mut dst: Vec<DVec3> = robot.model_points_cam(&pose, &q_true).iter().map(|&p| p + gauss3(rng, &pn)).collect();
    let n = dst.len();
    let mut moved = Vec::new();
    while moved.len() < outliers {
        let i = rng.random_range(0..n);
        if !moved.contains(&i) {
            moved.push(i);
            dst[i] += 0.2 * unit(rng);
        }
    }
    Trial { q_true, q_pred, pose, src, dst }
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let m = v.len() / 2;
    if v.len() % 2 == 1 { v[m] } else { 0.5 * (v[m - 1] + v[m]) }
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

fn main() -> anyhow::Result<()> {
    let trials: usize = match std::env::args().nth(1) {
        Some(s) => s.parse().map_err(|_| anyhow::anyhow!("argument TRIALS = {s:?}: expected a whole number"))?,
        None => 2000,
    };
    let robot = RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default())?;
    let mut rng = StdRng::seed_from_u64(20240607);
    let n = robot.keypoints.len();
    println!("pose fit, {trials} trials per setting, {n} points, predicted joints = truth + N(0, 0.05 rad)");
    println!("ADD: fitted pose vs true pose, both with the true joints; full ADD: (fitted pose, predicted joints) vs truth");
    println!(
        "{:>9} {:>8} | {:>9} {:>14} {:>12} {:>15} {:>13} {:>8}",
        "noise cm", "outliers", "method", "median ADD mm", "mean ADD mm", "median full mm", "mean full mm", "us/fit"
    );
    let valid = vec![true; n];
    for outliers in [0usize, 2] {
        for sigma in [0.005, 0.01, 0.02, 0.04] {
            let data: Vec<Trial> = (0..trials).map(|_| make_trial(&robot, &mut rng, sigma, outliers)).collect();
            for method in ["kabsch", "triplets", "irls"] {
                let mut adds = Vec::with_capacity(trials);
                let mut full = Vec::with_capacity(trials);
                let mut secs = 0.0;
                for t in &data {
                    let start = Instant::now();
                    let fit = match method {
                        "kabsch" => kabsch(&t.src, &t.dst, &vec![1.0; n]),
                        "triplets" => fit_pose(PoseFitMethod::Triplets, &t.src, &t.dst, &valid),
                        _ => fit_pose(PoseFitMethod::Irls, &t.src, &t.dst, &valid),
                    };
                    secs += start.elapsed().as_secs_f64();
                    adds.push(fit.map_or(f64::INFINITY, |f| add(&robot, &f, &t.q_true, &t.pose, &t.q_true)));
                    full.push(fit.map_or(f64::INFINITY, |f| add(&robot, &f, &t.q_pred, &t.pose, &t.q_true)));
                }
                let (mean_add, mean_full) = (mean(&adds), mean(&full));
                println!(
                    "{:>9.1} {:>8} | {:>9} {:>14.2} {:>12.2} {:>15.2} {:>13.2} {:>8.1}",
                    sigma * 100.0,
                    outliers,
                    method,
                    1e3 * median(&mut adds),
                    1e3 * mean_add,
                    1e3 * median(&mut full),
                    1e3 * mean_full,
                    1e6 * secs / trials as f64
                );
            }
        }
    }
    refine_section(&robot, &mut rng, trials)
}

/// LM refinement from the default fit: exact 2D of all points + N(0, 1 px), xbox62 camera.
fn refine_section(robot: &RobotModel, rng: &mut StdRng, trials: usize) -> anyhow::Result<()> {
    let k = Intrinsics::preset("xbox62")?;
    let n = robot.keypoints.len();
    let valid = vec![true; n];
    let px = Normal::new(0.0, 1.0).unwrap();
    let cfg = RefineConfig::default();
    let (mut before, mut after, mut iters, mut conv, mut secs) = (Vec::new(), Vec::new(), 0usize, 0usize, 0.0);
    let mut from_truth = Vec::new();
    for _ in 0..trials {
        let t = make_trial(robot, rng, 0.01, 0);
        let uv: Vec<Option<DVec2>> = robot
            .model_points_cam(&t.pose, &t.q_true)
            .iter()
            .map(|&p| Some(k.project(p) + DVec2::new(px.sample(rng), px.sample(rng))))
            .collect();
        let Some(init) = fit_pose(DEFAULT_POSE_FIT, &t.src, &t.dst, &valid) else { continue };
        before.push(add(robot, &init, &t.q_pred, &t.pose, &t.q_true));
        let obs = Observation { alt: &[], weight: &[], intrinsics: &k, uv: &uv, anchor: None };
        let start = Instant::now();
        let out = refine(robot, &obs, init, &t.q_pred, None, &cfg)?;
        secs += start.elapsed().as_secs_f64();
        iters += out.iters;
        conv += out.converged as usize;
        after.push(add(robot, &out.pose, &out.q, &t.pose, &t.q_true));
        // The same data refined from the truth: the error of the 2D optimum itself.
        let ref_out = refine(robot, &obs, t.pose, &t.q_true, None, &cfg)?;
        from_truth.push(add(robot, &ref_out.pose, &ref_out.q, &t.pose, &t.q_true));
    }
    let m = after.len();
    println!();
    println!("refine ({m} trials; start = {DEFAULT_POSE_FIT:?} fit of 1 cm lifted points + predicted joints; 2D = truth + N(0, 1 px), xbox62, {n} points)");
    println!("full ADD (pose and joints) before: median {:.2} mm, mean {:.2} mm", 1e3 * median(&mut before), 1e3 * mean(&before));
    println!("full ADD (pose and joints) after:  median {:.2} mm, mean {:.2} mm", 1e3 * median(&mut after), 1e3 * mean(&after));
    println!(
        "full ADD refined from the truth:   median {:.2} mm, mean {:.2} mm",
        1e3 * median(&mut from_truth),
        1e3 * mean(&from_truth)
    );
    println!(
        "{:.1} us per refine, {:.1} iterations on average, {:.1} % converged",
        1e6 * secs / m as f64,
        iters as f64 / m as f64,
        100.0 * conv as f64 / m as f64
    );
    Ok(())
}
