//! Synthetic keypoint sampling: joint angles inside the limits, cameras on a sphere around
//! the arm, intrinsics from a preset or random, frames with any keypoint outside the image
//! rejected. The same sampler feeds training (on the fly) and the test sets.

use crate::camera::Intrinsics;
use crate::robot::RobotModel;
use anyhow::{bail, Context, Result};
use glam::{DAffine3, DMat3, DVec2, DVec3};
use rand::Rng;
use rand_distr::{Distribution, Normal};

/// Where cameras are placed, relative to a look-at target near the arm's centre.
#[derive(Debug, Clone)]
pub struct CameraRig {
    /// Distance from the look-at target, metres.
    pub distance: (f64, f64),
    /// Elevation above the base's horizontal plane, degrees.
    pub elevation_deg: (f64, f64),
    /// Roll about the optical axis, degrees (symmetric bound).
    pub roll_deg: f64,
    /// Look-at target jitter around the arm's keypoint centroid, metres (per axis, std).
    pub lookat_jitter: f64,
    /// Chance that a clip looks past one of the arm's keypoints, so that part of the arm
    /// lies outside the image in at least one of its frames (at least half of the keypoints
    /// stay in every frame), as a camera near a working arm sees it. 0 keeps every keypoint
    /// inside.
    pub cut_prob: f64,
    /// Chance that a clip's camera sits on the hand's side of the arm: its direction from
    /// the look-at target within [`HAND_SIDE_SPREAD_DEG`] of the direction from the arm's
    /// centroid to its hand (the keypoint deepest down the chain) in the clip's first
    /// frame, so that the hand is nearer the camera than the base, as a camera in front of
    /// a working arm sees it (the real lab video: the base 1.4-5 times as far as the hand;
    /// uniform directions: 0.8-1.8). 0 draws nothing.
    pub hand_side_prob: f64,
    pub intrinsics: IntrinsicsSource,
}

/// How far a hand-side camera's direction may be from the centroid-to-hand direction,
/// degrees (azimuth and elevation each).
pub const HAND_SIDE_SPREAD_DEG: f64 = 45.0;

#[derive(Debug, Clone)]
pub enum IntrinsicsSource {
    Fixed(Intrinsics),
    /// Random image size from common sensors, horizontal FOV uniform in the range (degrees).
    Random { hfov_deg: (f64, f64) },
}

impl Default for CameraRig {
    /// The operating envelope of the shipped model.
    fn default() -> Self {
        CameraRig {
            distance: (0.8, 3.0),
            elevation_deg: (-10.0, 70.0),
            roll_deg: 15.0,
            lookat_jitter: 0.1,
            cut_prob: 0.0,
            hand_side_prob: 0.0,
            intrinsics: IntrinsicsSource::Random { hfov_deg: (50.0, 100.0) },
        }
    }
}

impl CameraRig {
    /// `PRESET`, or `random` for random intrinsics within the envelope.
    pub fn from_camera_arg(arg: &str) -> Result<CameraRig> {
        let mut rig = CameraRig::default();
        if arg != "random" {
            let k = Intrinsics::preset(arg).with_context(|| format!("--camera {arg:?}: expected a camera preset or \"random\""))?;
            rig.intrinsics = IntrinsicsSource::Fixed(k);
        }
        Ok(rig)
    }
}

/// One sampled view: the ground truth of a frame.
#[derive(Debug, Clone)]
pub struct View {
    pub q: Vec<f64>,
    pub t_cam_base: DAffine3,
    pub intrinsics: Intrinsics,
    /// Model points in the camera frame (metres) and their projections (pixels).
    pub points_cam: Vec<DVec3>,
    pub uv: Vec<DVec2>,
}

const SENSORS: &[(u32, u32)] = &[(640, 480), (640, 360), (848, 480), (1280, 720), (1920, 1080), (1024, 768), (720, 720)];

fn sample_intrinsics<R: Rng>(src: &IntrinsicsSource, rng: &mut R) -> Intrinsics {
    match src {
        IntrinsicsSource::Fixed(k) => *k,
        IntrinsicsSource::Random { hfov_deg } => {
            let (w, h) = SENSORS[rng.random_range(0..SENSORS.len())];
            let hfov = rng.random_range(hfov_deg.0..=hfov_deg.1).to_radians();
            let fx = w as f64 / 2.0 / (hfov / 2.0).tan();
            let fy = fx * rng.random_range(0.99..=1.01);
            let cx = w as f64 / 2.0 + rng.random_range(-0.03..=0.03) * w as f64;
            let cy = h as f64 / 2.0 + rng.random_range(-0.03..=0.03) * h as f64;
            Intrinsics { fx, fy, cx, cy, width: w, height: h }
        }
    }
}

/// Uniform joint angles inside the limits (continuous joints: -pi..pi).
pub fn sample_joints<R: Rng>(robot: &RobotModel, rng: &mut R) -> Vec<f64> {
    robot
        .chain
        .limits()
        .iter()
        .map(|&(lo, hi)| rng.random_range(lo.max(-std::f64::consts::PI)..=hi.min(std::f64::consts::PI)))
        .collect()
}

/// Camera pose looking at `target` from spherical coordinates around it (base frame, z up),
/// OpenCV axes (x right, y down, z forward).
pub fn look_at(target: DVec3, distance: f64, azimuth: f64, elevation: f64, roll: f64) -> DAffine3 {
    let dir = DVec3::new(elevation.cos() * azimuth.cos(), elevation.cos() * azimuth.sin(), elevation.sin());
    let centre = target + dir * distance;
    let fwd = -dir;
    let right0 = fwd.cross(DVec3::Z).normalize();
    let down0 = fwd.cross(right0);
    let (s, c) = roll.sin_cos();
    let right = right0 * c + down0 * s;
    let down = down0 * c - right0 * s;
    let r_base_cam = DMat3::from_cols(right, down, fwd);
    let r_cam_base = r_base_cam.transpose();
    DAffine3::from_mat3_translation(r_cam_base, -(r_cam_base * centre))
}

/// Projects and checks visibility: every point in front of the camera and inside the image.
pub fn project_all(intr: &Intrinsics, points_cam: &[DVec3]) -> Option<Vec<DVec2>> {
    project_inside(intr, points_cam, points_cam.len())
}

/// Projects: every point in front of the camera, at least `min_inside` of them inside the
/// image (the others are projected where they fall).
pub fn project_inside(intr: &Intrinsics, points_cam: &[DVec3], min_inside: usize) -> Option<Vec<DVec2>> {
    let mut uv = Vec::with_capacity(points_cam.len());
    let mut inside = 0;
    for p in points_cam {
        if p.z < 0.05 {
            return None;
        }
        let px = intr.project(*p);
        inside += intr.in_image(px) as usize;
        uv.push(px);
    }
    (inside >= min_inside).then_some(uv)
}

fn centroid(points: &[DVec3]) -> DVec3 {
    points.iter().copied().sum::<DVec3>() / points.len() as f64
}

/// Camera pose parameters, kept so that sequences can move them smoothly.
#[derive(Debug, Clone, Copy)]
struct CamParams {
    distance: f64,
    azimuth: f64,
    elevation: f64,
    roll: f64,
    jitter: DVec3,
    /// A cut clip: the look-at target moved past keypoint `.0` by `.1` times its offset
    /// from the centroid.
    focus: Option<(usize, f64)>,
}

fn sample_cam_params<R: Rng>(rig: &CameraRig, rng: &mut R) -> CamParams {
    let n = Normal::new(0.0, rig.lookat_jitter.max(1e-12)).expect("std > 0");
    CamParams {
        distance: rng.random_range(rig.distance.0..=rig.distance.1),
        azimuth: rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
        elevation: rng.random_range(rig.elevation_deg.0..=rig.elevation_deg.1).to_radians(),
        roll: rng.random_range(-rig.roll_deg..=rig.roll_deg).to_radians(),
        jitter: DVec3::new(n.sample(rng), n.sample(rng), n.sample(rng)),
        focus: None,
    }
}

fn make_view(robot: &RobotModel, q: Vec<f64>, cam: &CamParams, intr: Intrinsics) -> Option<View> {
    let base = robot.model_points_base(&q);
    let c = centroid(&base);
    let target = match cam.focus {
        Some((k, f)) => c + (base[k] - c) * f + cam.jitter,
        None => c + cam.jitter,
    };
    let t_cam_base = look_at(target, cam.distance, cam.azimuth, cam.elevation, cam.roll);
    let points_cam: Vec<DVec3> = base.iter().map(|p| t_cam_base.transform_point3(*p)).collect();
    let min_inside = if cam.focus.is_some() { points_cam.len().div_ceil(2) } else { points_cam.len() };
    let uv = project_inside(&intr, &points_cam, min_inside)?;
    Some(View { q, t_cam_base, intrinsics: intr, points_cam, uv })
}

/// Samples one view with every model point in the image (rejection sampling).
pub fn sample_view<R: Rng>(robot: &RobotModel, rig: &CameraRig, rng: &mut R) -> Result<View> {
    for _ in 0..10_000 {
        let q = sample_joints(robot, rng);
        let cam = sample_cam_params(rig, rng);
        let intr = sample_intrinsics(&rig.intrinsics, rng);
        if let Some(v) = make_view(robot, q, &cam, intr) {
            return Ok(v);
        }
    }
    bail!("no view with every keypoint inside the image after 10000 tries: the camera rig cannot see the whole arm")
}

/// How a sequence moves from frame to frame (30 fps-like motion).
#[derive(Debug, Clone)]
pub struct Motion {
    /// Joint speed, radians per frame (peak of each joint's sinusoid).
    pub joint_step: f64,
    /// Camera drift per frame: metres of distance, radians of azimuth/elevation.
    pub cam_step: f64,
}

impl Default for Motion {
    fn default() -> Self {
        Motion { joint_step: 0.02, cam_step: 0.002 }
    }
}

/// A smooth clip of `len` frames: every joint follows a sinusoid around a random centre,
/// reflected into the limits, and the camera drifts slowly. Whole clips are rejected until
/// every frame sees every keypoint (half of them in a cut clip, `CameraRig::cut_prob`).
pub fn sample_sequence<R: Rng>(robot: &RobotModel, rig: &CameraRig, motion: &Motion, len: usize, rng: &mut R) -> Result<Vec<View>> {
    let limits = robot.chain.limits();
    // drawn only when on, so that sets rendered before the option render the same
    let cut = rig.cut_prob > 0.0 && rng.random_bool(rig.cut_prob);
    let hand_side = (rig.hand_side_prob > 0.0 && rng.random_bool(rig.hand_side_prob)).then(|| hand_keypoint(robot));
    for _ in 0..2_000 {
        let q0 = sample_joints(robot, rng);
        let mut cam0 = sample_cam_params(rig, rng);
        let intr = sample_intrinsics(&rig.intrinsics, rng);
        if cut {
            cam0.focus = Some((rng.random_range(0..robot.keypoints.points.len()), rng.random_range(1.5..=4.0)));
        }
        if let Some(hand) = hand_side {
            let spread = HAND_SIDE_SPREAD_DEG.to_radians();
            let (da, de) = (rng.random_range(-spread..=spread), rng.random_range(-spread..=spread));
            (cam0.azimuth, cam0.elevation) = hand_side_direction(robot, hand, &q0, da, de, rig.elevation_deg);
        }
        let omega: Vec<f64> = q0.iter().map(|_| rng.random_range(0.02..0.15)).collect();
        let phase: Vec<f64> = q0.iter().map(|_| rng.random_range(0.0..std::f64::consts::TAU)).collect();
        let drift = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
        let mut views = Vec::with_capacity(len);
        for f in 0..len {
            let t = f as f64;
            let q: Vec<f64> = (0..q0.len())
                .map(|j| {
                    // amplitude so that peak speed (amp * omega) is joint_step
                    let amp = motion.joint_step / omega[j];
                    let raw = q0[j] + amp * ((omega[j] * t + phase[j]).sin() - phase[j].sin());
                    reflect(raw, limits[j].0, limits[j].1)
                })
                .collect();
            let cam = CamParams {
                distance: (cam0.distance + drift[0] * motion.cam_step * t).clamp(rig.distance.0, rig.distance.1),
                azimuth: cam0.azimuth + drift[1] * motion.cam_step * t,
                elevation: cam0.elevation + drift[2] * motion.cam_step * t,
                ..cam0
            };
            match make_view(robot, q, &cam, intr) {
                Some(v) => views.push(v),
                None => break,
            }
        }
        // a cut clip has the border cut the arm in at least one frame
        let border_cuts = views.iter().any(|v| v.uv.iter().any(|p| !intr.in_image(*p)));
        if views.len() == len && (!cut || border_cuts) {
            return Ok(views);
        }
    }
    bail!("no clip of {len} frames kept every keypoint inside the image after 2000 tries")
}

/// The model point that stands for the hand: the first of those deepest down the chain.
fn hand_keypoint(robot: &RobotModel) -> usize {
    let chain = &robot.chain;
    (0..robot.keypoints.points.len()).max_by_key(|&i| (chain.ancestors(robot.keypoints.points[i].link).len(), usize::MAX - i)).unwrap_or(0)
}

/// The azimuth and elevation (radians, [`look_at`]'s) of the direction from the arm's
/// keypoint centroid to model point `hand` at joints `q`, turned by `da` and `de`; the
/// elevation kept inside the rig's range (degrees), so that the camera stays where the rig
/// may put one.
fn hand_side_direction(robot: &RobotModel, hand: usize, q: &[f64], da: f64, de: f64, elevation_deg: (f64, f64)) -> (f64, f64) {
    let base = robot.model_points_base(q);
    let d = (base[hand] - centroid(&base)).normalize_or(DVec3::X);
    let azimuth = d.y.atan2(d.x) + da;
    let elevation = (d.z.clamp(-1.0, 1.0).asin() + de).clamp(elevation_deg.0.to_radians(), elevation_deg.1.to_radians());
    (azimuth, elevation)
}

/// Reflects `x` into [lo, hi] (a joint bouncing off its limit).
fn reflect(x: f64, lo: f64, hi: f64) -> f64 {
    if !lo.is_finite() || !hi.is_finite() || hi <= lo {
        return x.clamp(lo, hi);
    }
    let w = hi - lo;
    let m = (x - lo).rem_euclid(2.0 * w);
    if m <= w { lo + m } else { hi - (m - w) }
}
