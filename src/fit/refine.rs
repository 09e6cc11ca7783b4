//! Levenberg–Marquardt refinement of (base pose in the camera frame, joint angles) against
//! observed 2D keypoints, with a Huber loss on each point's pixel error and an optional
//! soft prior toward the previous frame.
//!
//! Parameters: δ = (ω, v, dq); the update is R' = exp(ω) R, t' = t + v (a small rotation
//! left-multiplied in camera axes, about the robot base, and a camera-frame translation) and
//! q' = clamp(q + dq) into the joint limits. Joints at a limit whose gradient pushes
//! outward are held fixed for that step.

use crate::camera::Intrinsics;
use crate::robot::RobotModel;
use anyhow::{bail, Result};
use glam::{DAffine3, DMat3, DQuat, DVec2, DVec3};

/// Observed 2D keypoints of one frame.
#[derive(Debug, Clone, Copy)]
pub struct Observation<'a> {
    pub intrinsics: &'a Intrinsics,
    /// One entry per model point (`robot.keypoints.points`), pixels; None = not observed.
    pub uv: &'a [Option<DVec2>],
    /// A second guess per model point, or empty for none: a point's error is then that of
    /// the nearer of its two positions (a max-mixture), so a detector's second peak counts
    /// where the fit puts the point, and the wrong peak does not pull.
    pub alt: &'a [Option<DVec2>],
    /// A weight per model point in (0, 1], or empty for all 1: a point's pixel error counts
    /// as `weight x error` in the loss (e.g. a detector's confidence, [`confidence_weights`]),
    /// so a keypoint the detector is unsure of pulls less. RMS and maximum errors stay
    /// unweighted.
    pub weight: &'a [f64],
    /// Optional pull toward 3D points (e.g. the lifted keypoints), or, with no 2D points,
    /// a plain 3D fit of the kinematic model to them.
    pub anchor: Option<Anchor3d<'a>>,
}

/// 3D points the model's points are pulled toward, Huber like the pixels: a point `d`
/// metres off costs like a `w_px_per_m * d` pixel error.
#[derive(Debug, Clone, Copy)]
pub struct Anchor3d<'a> {
    /// One per model point, camera frame, metres.
    pub points: &'a [DVec3],
    pub w_px_per_m: f64,
}

/// Soft pull toward the previous frame's estimate (online mode). The weights are pixels
/// of residual per unit of deviation: a rotation off by `a` radians costs like a point
/// `w_rot * a` pixels off.
#[derive(Debug, Clone)]
pub struct Prior {
    pub pose: DAffine3,
    pub q: Vec<f64>,
    /// Pixels per radian of rotation deviation.
    pub w_rot: f64,
    /// Pixels per metre of translation deviation.
    pub w_trans: f64,
    /// Pixels per radian of joint deviation.
    pub w_q: f64,
}

/// The robust loss on a point's pixel error r, at scale c ([`RefineConfig::huber_px`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RobustLoss {
    /// Quadratic below c, linear above: a far-off point still pulls, with a bounded force.
    #[default]
    Huber,
    /// c^2 / 2 ln(1 + (r / c)^2): the pull of a point falls off beyond c, so a keypoint the
    /// detector put on the wrong part (tens of pixels off) stops steering the fit; from a
    /// poor start it can also let good points go, so it suits refinement near an answer.
    Cauchy,
}

/// Settings of [`refine`].
#[derive(Debug, Clone, Copy)]
pub struct RefineConfig {
    /// Most LM iterations (each one solve; rejected steps count).
    pub max_iters: usize,
    /// Scale of the robust loss on a point's pixel error (Huber: its threshold, quadratic
    /// below, linear above; Cauchy: its c).
    pub huber_px: f64,
    pub loss: RobustLoss,
    /// Stop when the largest step component (rad, m) falls below this.
    pub tol: f64,
    /// Also stop when two accepted steps in a row lower the cost by less than this
    /// fraction (a flat valley, where the noise decides the position anyway).
    pub rel_tol: f64,
    /// Points closer to the camera plane than this (metres) count as not visible.
    pub min_depth: f64,
    /// Initial damping, relative to the normal matrix's diagonal.
    pub lambda_init: f64,
    /// Hold every joint at its initial value: the base pose alone is fitted (known joints).
    pub fix_joints: bool,
}

impl Default for RefineConfig {
    fn default() -> Self {
        RefineConfig { max_iters: 50, huber_px: 5.0, loss: RobustLoss::Huber, tol: 1e-10, rel_tol: 1e-6, min_depth: 1e-3, lambda_init: 1e-3, fix_joints: false }
    }
}

/// Result of [`refine`].
#[derive(Debug, Clone)]
pub struct Refined {
    pub pose: DAffine3,
    pub q: Vec<f64>,
    /// Unweighted RMS reprojection error over the observed points, pixels (infinite when
    /// an observed point ends up behind the camera).
    pub rms_px: f64,
    /// Largest reprojection error over the observed points, pixels.
    pub max_px: f64,
    /// The error the loss sees, as an RMS: sqrt(2 x mean point cost), pixels. Equal to
    /// `rms_px` when every error is under the loss's scale; a point beyond it counts for
    /// less (with Cauchy, far less), so answers are ranked by the keypoints they explain.
    pub robust_px: f64,
    pub iters: usize,
    /// True when a stopping test (small step, small decreases, zero gradient) ended the run, false when
    /// `max_iters` did or an observed point is still behind the camera.
    pub converged: bool,
}

/// Cost a point behind the camera adds: that of a 1e6 px error (constant, so the other
/// points steer; a step that brings it in front lowers the cost by a lot).
const BEHIND_PX: f64 = 1e6;

/// The refinement problem: observed points, limits, prior and settings.
struct Problem<'a> {
    robot: &'a RobotModel,
    k: Intrinsics,
    /// (model point index, observed pixel).
    obs: Vec<(usize, DVec2)>,
    /// Each observation's second guess ([`Observation::alt`]), in `obs` order.
    alt: Vec<Option<DVec2>>,
    /// Each observation's weight ([`Observation::weight`]), in `obs` order.
    wt: Vec<f64>,
    /// (model point index, 3D anchor) and the anchor weight (pixels per metre).
    anchors: Vec<(usize, DVec3)>,
    w3: f64,
    limits: Vec<(f64, f64)>,
    prior: Option<&'a Prior>,
    huber: f64,
    loss: RobustLoss,
    min_depth: f64,
    np: usize,
}

fn pose_is_valid(p: &DAffine3) -> bool {
    let r = p.matrix3;
    let e = (r.transpose() * r - DMat3::IDENTITY).to_cols_array().iter().fold(0.0f64, |a, v| a.max(v.abs()));
    p.matrix3.is_finite() && p.translation.is_finite() && e < 1e-6 && r.determinant() > 0.0
}

impl<'a> Problem<'a> {
    /// `enough_points`: enforce [`refine`]'s point-count rule (else one observed point will do).
    fn new(
        robot: &'a RobotModel,
        obs: &Observation,
        prior: Option<&'a Prior>,
        cfg: &RefineConfig,
        enough_points: bool,
    ) -> Result<Self> {
        obs.intrinsics.validate("refine: observation intrinsics")?;
        let n = robot.keypoints.len();
        if obs.uv.len() != n {
            bail!("refine: observation uv has {} entries; expected one per model point ({n})", obs.uv.len());
        }
        if !(obs.alt.is_empty() || obs.alt.len() == n) {
            bail!("refine: observation alt has {} entries; expected none or one per model point ({n})", obs.alt.len());
        }
        if !(obs.weight.is_empty() || obs.weight.len() == n) {
            bail!("refine: observation weight has {} entries; expected none or one per model point ({n})", obs.weight.len());
        }
        let (mut list, mut alt, mut wt) = (Vec::with_capacity(n), Vec::with_capacity(n), Vec::with_capacity(n));
        for (i, uv) in obs.uv.iter().enumerate() {
            if let Some(uv) = uv {
                if !uv.is_finite() {
                    bail!("refine: observation uv[{i}] = {uv}: expected finite pixel coordinates or None");
                }
                let second = obs.alt.get(i).copied().flatten();
                if second.is_some_and(|a| !a.is_finite()) {
                    bail!("refine: observation alt[{i}]: expected finite pixel coordinates or None");
                }
                let w = obs.weight.get(i).copied().unwrap_or(1.0);
                if !(w.is_finite() && w > 0.0 && w <= 1.0) {
                    bail!("refine: observation weight[{i}] = {w}: expected a weight in (0, 1]");
                }
                list.push((i, *uv));
                alt.push(second);
                wt.push(w);
            }
        }
        let dof = robot.dof();
        let np = 6 + dof;
        let (mut anchors, mut w3) = (Vec::new(), 0.0);
        if let Some(a) = &obs.anchor {
            if a.points.len() != n {
                bail!("refine: anchor points: {} entries; expected one per model point ({n})", a.points.len());
            }
            if !(a.w_px_per_m.is_finite() && a.w_px_per_m > 0.0) {
                bail!("refine: anchor w_px_per_m = {}: expected a finite weight > 0", a.w_px_per_m);
            }
            if let Some(i) = a.points.iter().position(|p| !p.is_finite()) {
                bail!("refine: anchor point {i}: expected finite coordinates");
            }
            anchors = a.points.iter().copied().enumerate().collect();
            w3 = a.w_px_per_m;
        }
        if let Some(p) = prior {
            if p.q.len() != dof || p.q.iter().any(|v| !v.is_finite()) {
                bail!("refine: prior q: expected {dof} finite joint values, got {:?}", p.q);
            }
            if !pose_is_valid(&p.pose) {
                bail!("refine: prior pose: expected a finite rigid transform");
            }
            for (field, w) in [("w_rot", p.w_rot), ("w_trans", p.w_trans), ("w_q", p.w_q)] {
                if !(w.is_finite() && w >= 0.0) {
                    bail!("refine: prior {field} = {w}: expected a finite weight >= 0");
                }
            }
        }
        // Without a prior the points alone must give as many equations as parameters.
        let needed = if prior.is_some() || !enough_points { 1 } else { np.div_ceil(2) };
        // A 3D anchor point gives three equations, a pixel two.
        if list.len() + (3 * anchors.len()).div_ceil(2) < needed {
            bail!(
                "refine: observation uv: {} points observed; expected at least {needed} ({})",
                list.len(),
                if needed == 1 { "nothing is observed" } else { "2 equations per point for 6 pose + joint parameters" }
            );
        }
        if !(cfg.huber_px.is_finite() && cfg.huber_px > 0.0) {
            bail!("refine: config huber_px = {}: expected a finite threshold > 0", cfg.huber_px);
        }
        if !(cfg.min_depth.is_finite() && cfg.min_depth > 0.0) {
            bail!("refine: config min_depth = {}: expected a finite depth > 0", cfg.min_depth);
        }
        let ok = |v: f64| v.is_finite() && v >= 0.0;
        if !(ok(cfg.tol) && ok(cfg.rel_tol) && ok(cfg.lambda_init) && cfg.lambda_init > 0.0) {
            bail!(
                "refine: config tol = {}, rel_tol = {}, lambda_init = {}: expected finite tol, rel_tol >= 0 and lambda_init > 0",
                cfg.tol, cfg.rel_tol, cfg.lambda_init
            );
        }
        Ok(Problem {
            robot,
            k: *obs.intrinsics,
            obs: list,
            alt,
            wt,
            anchors,
            w3,
            limits: robot.chain.limits(),
            prior,
            huber: cfg.huber_px,
            loss: cfg.loss,
            min_depth: cfg.min_depth,
            np,
        })
    }

    fn check_state(&self, pose: &DAffine3, q: &[f64], what: &str) -> Result<()> {
        if !pose_is_valid(pose) {
            bail!("refine: {what} pose: expected a finite rigid transform");
        }
        if q.len() != self.np - 6 || q.iter().any(|v| !v.is_finite()) {
            bail!("refine: {what} q: expected {} finite joint values, got {q:?}", self.np - 6);
        }
        Ok(())
    }

    fn huber_cost(&self, r: f64) -> f64 {
        if r <= self.huber { 0.5 * r * r } else { self.huber * (r - 0.5 * self.huber) }
    }

    /// The robust cost of an observed point's pixel error `r`.
    fn pixel_cost(&self, r: f64) -> f64 {
        match self.loss {
            RobustLoss::Huber => self.huber_cost(r),
            RobustLoss::Cauchy => 0.5 * self.huber * self.huber * (r / self.huber).powi(2).ln_1p(),
        }
    }

    /// The IRLS weight of an observed point's pixel error `r`: the loss's derivative over r.
    fn pixel_weight(&self, r: f64) -> f64 {
        match self.loss {
            RobustLoss::Huber if r <= self.huber => 1.0,
            RobustLoss::Huber => self.huber / r,
            RobustLoss::Cauchy => 1.0 / (1.0 + (r / self.huber).powi(2)),
        }
    }

    /// Camera-frame position of observed point `i` given the link poses.
    fn point_cam(&self, pose: &DAffine3, links: &[DAffine3], point: usize) -> (DVec3, DVec3) {
        let mp = &self.robot.keypoints.points[point];
        let pb = links[mp.link].transform_point3(mp.offset);
        (pb, pose.transform_point3(pb))
    }

    /// Observation `k`'s residual given `r`, its residual (predicted - observed) against
    /// the first guess: the shorter of that and the one against its second guess.
    fn nearer(&self, k: usize, r: DVec2) -> DVec2 {
        match self.alt[k] {
            Some(a) => {
                let r2 = r + self.obs[k].1 - a;
                if r2.length_squared() < r.length_squared() { r2 } else { r }
            }
            None => r,
        }
    }

    /// Total cost: Huber over the points plus half the squared prior residuals.
    fn cost(&self, pose: &DAffine3, links: &[DAffine3], q: &[f64]) -> f64 {
        let mut c = 0.0;
        for (k, &(i, uv)) in self.obs.iter().enumerate() {
            let (_, pc) = self.point_cam(pose, links, i);
            c += if pc.z > self.min_depth {
                self.pixel_cost(self.wt[k] * self.nearer(k, self.k.project(pc) - uv).length())
            } else {
                // a Huber cost whatever the loss: Cauchy's would hardly grow with distance
                self.huber_cost(BEHIND_PX)
            };
        }
        for &(i, x) in &self.anchors {
            let (_, pc) = self.point_cam(pose, links, i);
            c += self.huber_cost(self.w3 * (pc - x).length());
        }
        if let Some(p) = self.prior {
            let (rr, rt, _) = prior_pose_residuals(p, pose);
            c += 0.5 * (rr.length_squared() + rt.length_squared());
            c += 0.5 * q.iter().zip(&p.q).map(|(a, b)| (p.w_q * (a - b)).powi(2)).sum::<f64>();
        }
        c
    }

    /// Residual (predicted - observed, pixels) and its two Jacobian rows for one point;
    /// None when the point is behind the camera.
    #[allow(clippy::too_many_arguments)]
    fn point_rows(
        &self,
        pose: &DAffine3,
        links: &[DAffine3],
        frames: &[(DVec3, DVec3)],
        point: usize,
        uv: DVec2,
        cols: &mut [DVec3],
        ju: &mut [f64],
        jv: &mut [f64],
    ) -> Option<DVec2> {
        let (pb, pc) = self.point_cam(pose, links, point);
        if pc.z <= self.min_depth {
            return None;
        }
        let (fx, fy) = (self.k.fx, self.k.fy);
        let iz = 1.0 / pc.z;
        // d(u, v)/d(p_cam).
        let du = DVec3::new(fx * iz, 0.0, -fx * pc.x * iz * iz);
        let dv = DVec3::new(0.0, fy * iz, -fy * pc.y * iz * iz);
        // d p_cam / d omega_k = e_k x (p_cam - t), so du . (e_k x a) = e_k . (a x du).
        let arm = pc - pose.translation;
        let (ru, rv) = (arm.cross(du), arm.cross(dv));
        ju[..3].copy_from_slice(&ru.to_array());
        jv[..3].copy_from_slice(&rv.to_array());
        ju[3..6].copy_from_slice(&du.to_array());
        jv[3..6].copy_from_slice(&dv.to_array());
        let link = self.robot.keypoints.points[point].link;
        self.robot.chain.point_jacobian(link, pb, frames, cols);
        for (d, c) in cols.iter().enumerate() {
            let cc = pose.matrix3 * *c;
            ju[6 + d] = du.dot(cc);
            jv[6 + d] = dv.dot(cc);
        }
        Some(self.k.project(pc) - uv)
    }

    /// Weighted 3D residual w3 (p_cam - x) of anchor point `point` and its three Jacobian rows.
    #[allow(clippy::too_many_arguments)]
    fn anchor_rows(&self, pose: &DAffine3, links: &[DAffine3], frames: &[(DVec3, DVec3)], point: usize, x: DVec3, cols: &mut [DVec3], rows: &mut [Vec<f64>; 3]) -> DVec3 {
        let (pb, pc) = self.point_cam(pose, links, point);
        let arm = pc - pose.translation;
        let link = self.robot.keypoints.points[point].link;
        self.robot.chain.point_jacobian(link, pb, frames, cols);
        for (a, row) in rows.iter_mut().enumerate() {
            let e = DVec3::AXES[a];
            // d p_a / d omega_k = (e_k x arm) . e_a = e_k . (arm x e_a)
            row[..3].copy_from_slice(&(self.w3 * arm.cross(e)).to_array());
            row[3..6].copy_from_slice(&(self.w3 * e).to_array());
            for (d, c) in cols.iter().enumerate() {
                row[6 + d] = self.w3 * (pose.matrix3 * *c)[a];
            }
        }
        self.w3 * (pc - x)
    }

    /// Calls `f(residual, row)` for every prior residual (6 pose rows, then one per joint).
    fn prior_rows(&self, pose: &DAffine3, q: &[f64], row: &mut [f64], mut f: impl FnMut(f64, &[f64])) {
        let Some(p) = self.prior else { return };
        let (rr, rt, phi) = prior_pose_residuals(p, pose);
        let jinv = left_jacobian_inv(phi);
        for a in 0..3 {
            row.fill(0.0);
            for (k, v) in row[..3].iter_mut().enumerate() {
                *v = p.w_rot * jinv.col(k)[a];
            }
            f(rr[a], row);
        }
        for a in 0..3 {
            row.fill(0.0);
            row[3 + a] = p.w_trans;
            f(rt[a], row);
        }
        for (d, (qa, qb)) in q.iter().zip(&p.q).enumerate() {
            row.fill(0.0);
            row[6 + d] = p.w_q;
            f(p.w_q * (qa - qb), row);
        }
    }
}

/// Weighted prior residuals w_rot phi and w_trans (t - t_prior), plus phi = log(R R_prior^T).
fn prior_pose_residuals(p: &Prior, pose: &DAffine3) -> (DVec3, DVec3, DVec3) {
    let phi = rot_log(pose.matrix3 * p.pose.matrix3.transpose());
    (p.w_rot * phi, p.w_trans * (pose.translation - p.pose.translation), phi)
}

/// Rotation vector of a rotation matrix, accurate near the identity (atan2, not acos).
fn rot_log(r: DMat3) -> DVec3 {
    let mut q = DQuat::from_mat3(&r).normalize();
    if q.w < 0.0 {
        q = -q;
    }
    let v = DVec3::new(q.x, q.y, q.z);
    let s = v.length();
    if s < 1e-300 {
        return 2.0 * v;
    }
    v * (2.0 * s.atan2(q.w) / s)
}

/// Inverse left Jacobian of SO(3): log(exp(w) exp(phi)) ≈ phi + J_l^{-1}(phi) w.
fn left_jacobian_inv(phi: DVec3) -> DMat3 {
    let th = phi.length();
    let k = DMat3::from_cols(
        DVec3::new(0.0, phi.z, -phi.y),
        DVec3::new(-phi.z, 0.0, phi.x),
        DVec3::new(phi.y, -phi.x, 0.0),
    );
    let c = if th < 1e-4 {
        1.0 / 12.0 + th * th / 720.0
    } else {
        1.0 / (th * th) - (1.0 + th.cos()) / (2.0 * th * th.sin())
    };
    DMat3::IDENTITY - 0.5 * k + c * (k * k)
}

/// Applies δ = (ω, v, dq) without clamping: R' = exp(ω) R, t' = t + v, q' = q + dq.
pub(crate) fn apply(pose: &DAffine3, q: &[f64], delta: &[f64], q_out: &mut [f64]) -> DAffine3 {
    let w = DVec3::new(delta[0], delta[1], delta[2]);
    let rot = DQuat::from_scaled_axis(w);
    let r = DQuat::from_mat3(&(DMat3::from_quat(rot) * pose.matrix3)).normalize();
    for (d, o) in q_out.iter_mut().enumerate() {
        *o = q[d] + delta[6 + d];
    }
    DAffine3::from_mat3_translation(DMat3::from_quat(r), pose.translation + DVec3::new(delta[3], delta[4], delta[5]))
}

/// In-place Cholesky of the n x n row-major `m` and solve m x = b (x overwrites b).
/// False when m is not numerically positive definite.
pub(crate) fn cholesky_solve(m: &mut [f64], n: usize, b: &mut [f64]) -> bool {
    for j in 0..n {
        let mut d = m[j * n + j];
        for k in 0..j {
            d -= m[j * n + k] * m[j * n + k];
        }
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        let d = d.sqrt();
        m[j * n + j] = d;
        for i in j + 1..n {
            let mut s = m[i * n + j];
            for k in 0..j {
                s -= m[i * n + k] * m[j * n + k];
            }
            m[i * n + j] = s / d;
        }
    }
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= m[i * n + k] * b[k];
        }
        b[i] = s / m[i * n + i];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= m[k * n + i] * b[k];
        }
        b[i] = s / m[i * n + i];
    }
    b.iter().all(|v| v.is_finite())
}

/// Buffers of one refinement, sized once.
struct Work {
    a: Vec<f64>,
    g: Vec<f64>,
    m: Vec<f64>,
    delta: Vec<f64>,
    cols: Vec<DVec3>,
    ju: Vec<f64>,
    jv: Vec<f64>,
    j3: [Vec<f64>; 3],
    /// Joints held at a limit this step.
    held: Vec<bool>,
}

impl Work {
    fn new(np: usize) -> Work {
        Work {
            a: vec![0.0; np * np],
            g: vec![0.0; np],
            m: vec![0.0; np * np],
            delta: vec![0.0; np],
            cols: vec![DVec3::ZERO; np - 6],
            ju: vec![0.0; np],
            jv: vec![0.0; np],
            j3: [vec![0.0; np], vec![0.0; np], vec![0.0; np]],
            held: vec![false; np - 6],
        }
    }
}

impl Problem<'_> {
    /// Normal equations of the robustly weighted (IRLS) Gauss–Newton model: A = Σ w JᵀJ, g = Σ w Jᵀr.
    fn linearize(&self, pose: &DAffine3, q: &[f64], links: &[DAffine3], frames: &[(DVec3, DVec3)], w: &mut Work) {
        let np = self.np;
        w.a.fill(0.0);
        w.g.fill(0.0);
        for (k, &(i, uv)) in self.obs.iter().enumerate() {
            let Some(r) = self.point_rows(pose, links, frames, i, uv, &mut w.cols, &mut w.ju, &mut w.jv) else {
                continue;
            };
            // the weighted residual w r, with rows w J: w^2 in the normal equations
            let (r, pw) = (self.nearer(k, r), self.wt[k]);
            let wt = pw * pw * self.pixel_weight(pw * r.length());
            for a in 0..np {
                let (ua, va) = (wt * w.ju[a], wt * w.jv[a]);
                w.g[a] += ua * r.x + va * r.y;
                for b in a..np {
                    w.a[a * np + b] += ua * w.ju[b] + va * w.jv[b];
                }
            }
        }
        for &(i, x) in &self.anchors {
            let r = self.anchor_rows(pose, links, frames, i, x, &mut w.cols, &mut w.j3);
            let n = r.length();
            let wt = if n <= self.huber { 1.0 } else { self.huber / n };
            for (c, row) in w.j3.iter().enumerate() {
                for a in 0..np {
                    let ra = wt * row[a];
                    w.g[a] += ra * r[c];
                    for b in a..np {
                        w.a[a * np + b] += ra * row[b];
                    }
                }
            }
        }
        let (a, g) = (&mut w.a, &mut w.g);
        self.prior_rows(pose, q, &mut w.ju, |r, row| {
            for i in 0..np {
                if row[i] == 0.0 {
                    continue;
                }
                g[i] += row[i] * r;
                for j in i..np {
                    a[i * np + j] += row[i] * row[j];
                }
            }
        });
        for i in 0..np {
            for j in 0..i {
                w.a[i * np + j] = w.a[j * np + i];
            }
        }
    }
}

/// Refines `init_pose` (base in camera frame) and `init_q` against the observed keypoints.
/// `init_q` is first clamped into the joint limits; every later iterate stays inside them.
/// Errors on non-finite or mis-sized input, invalid intrinsics or config, or too few
/// observed points (without a prior: at least half the parameter count, 7 for the Panda).
pub fn refine(
    robot: &RobotModel,
    obs: &Observation,
    init_pose: DAffine3,
    init_q: &[f64],
    prior: Option<&Prior>,
    cfg: &RefineConfig,
) -> Result<Refined> {
    let p = Problem::new(robot, obs, prior, cfg, true)?;
    p.check_state(&init_pose, init_q, "initial")?;
    let np = p.np;
    let mut w = Work::new(np);
    let mut pose = init_pose;
    let mut q: Vec<f64> = init_q.iter().zip(&p.limits).map(|(&v, &(lo, hi))| v.clamp(lo, hi)).collect();
    let mut q_new = q.clone();
    let (mut links, mut frames) = robot.chain.fk_with_joint_frames(&q);
    let mut cost = p.cost(&pose, &links, &q);
    p.linearize(&pose, &q, &links, &frames, &mut w);
    let mut lambda = cfg.lambda_init;
    let mut nu = 2.0;
    let (mut iters, mut converged) = (0, false);
    // Accepted steps in a row with a relative decrease below `rel_tol`.
    let mut small = 0;
    while iters < cfg.max_iters {
        iters += 1;
        if cost == 0.0 || w.g.iter().all(|&v| v == 0.0) {
            converged = true;
            break;
        }
        // Joints at a limit with the descent direction pointing out are held this step.
        for (d, &(lo, hi)) in p.limits.iter().enumerate() {
            let gd = w.g[6 + d];
            w.held[d] = cfg.fix_joints || (q[d] <= lo && gd > 0.0) || (q[d] >= hi && gd < 0.0);
        }
        let dmax = (0..np).map(|i| w.a[i * np + i]).fold(0.0f64, f64::max);
        let floor = if dmax > 0.0 { 1e-6 * dmax } else { 1.0 };
        w.m.copy_from_slice(&w.a);
        for i in 0..np {
            w.delta[i] = -w.g[i];
            w.m[i * np + i] += lambda * w.a[i * np + i].max(floor);
        }
        for d in 0..np - 6 {
            if w.held[d] {
                let i = 6 + d;
                for j in 0..np {
                    w.m[i * np + j] = 0.0;
                    w.m[j * np + i] = 0.0;
                }
                w.m[i * np + i] = 1.0;
                w.delta[i] = 0.0;
            }
        }
        if !cholesky_solve(&mut w.m, np, &mut w.delta) {
            lambda *= nu;
            nu *= 2.0;
            continue;
        }
        let new_pose = apply(&pose, &q, &w.delta, &mut q_new);
        for (v, &(lo, hi)) in q_new.iter_mut().zip(&p.limits) {
            *v = v.clamp(lo, hi);
        }
        // The step actually taken (after clamping) for the model's predicted decrease.
        for d in 0..np - 6 {
            w.delta[6 + d] = q_new[d] - q[d];
        }
        let step = w.delta.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        let (new_links, new_frames) = robot.chain.fk_with_joint_frames(&q_new);
        let new_cost = p.cost(&new_pose, &new_links, &q_new);
        let mut ad = 0.0;
        for i in 0..np {
            let row: f64 = (0..np).map(|j| w.a[i * np + j] * w.delta[j]).sum();
            ad += w.delta[i] * row;
        }
        let gd: f64 = w.g.iter().zip(&w.delta).map(|(g, d)| g * d).sum();
        let predicted = -gd - 0.5 * ad;
        if new_cost.is_finite() && new_cost < cost {
            let rel = (cost - new_cost) / cost;
            let rho = if predicted > 0.0 { (cost - new_cost) / predicted } else { 1.0 };
            lambda = (lambda * (1.0f64 / 3.0).max(1.0 - (2.0 * rho - 1.0).powi(3))).max(1e-9);
            nu = 2.0;
            pose = new_pose;
            std::mem::swap(&mut q, &mut q_new);
            links = new_links;
            frames = new_frames;
            cost = new_cost;
            small = if rel < cfg.rel_tol { small + 1 } else { 0 };
            if step < cfg.tol || small >= 2 {
                converged = true;
                break;
            }
            p.linearize(&pose, &q, &links, &frames, &mut w);
        } else {
            if step < cfg.tol {
                converged = true;
                break;
            }
            lambda *= nu;
            nu *= 2.0;
        }
    }
    let (rms_px, max_px, robust_px) = reprojection_stats(&p, &pose, &links);
    // Points left behind the camera leave no usable optimum, whatever stopped the loop.
    let converged = converged && rms_px.is_finite();
    Ok(Refined { pose, q, rms_px, max_px, robust_px, iters, converged })
}

/// The reprojection error of the observed points, in pixels: (RMS, maximum, robust RMS
/// = sqrt(2 x mean robust cost), [`Refined::robust_px`]); all infinite when a point is
/// behind the camera, all 0 with no points.
fn reprojection_stats(p: &Problem, pose: &DAffine3, links: &[DAffine3]) -> (f64, f64, f64) {
    let (mut ss, mut mx, mut cost) = (0.0, 0.0f64, 0.0);
    if p.obs.is_empty() {
        return (0.0, 0.0, 0.0);
    }
    for (k, &(i, uv)) in p.obs.iter().enumerate() {
        let (_, pc) = p.point_cam(pose, links, i);
        if pc.z <= p.min_depth {
            return (f64::INFINITY, f64::INFINITY, f64::INFINITY);
        }
        let e = p.nearer(k, p.k.project(pc) - uv).length();
        ss += e * e;
        mx = mx.max(e);
        cost += p.pixel_cost(p.wt[k] * e);
    }
    let n = p.obs.len() as f64;
    ((ss / n).sqrt(), mx, (2.0 * cost / n).sqrt())
}

/// Fit weights from detector confidences in [0, 1]: `min(1, c / full)^power`, at least
/// [`MIN_WEIGHT`]; empty (all 1) when `power` is 0 or there are no confidences. The
/// detector's typical error grows about as 1 / c^2 below 0.7 (docs/design-detect.md,
/// "Confidence weights"), so power 2 makes a point's weight follow one over its typical
/// error; the lifter's default, 3, was the better on the check sets.
pub fn confidence_weights(confidence: &[f32], power: f64, full: f64) -> Vec<f64> {
    if power == 0.0 || confidence.is_empty() {
        return Vec::new();
    }
    confidence.iter().map(|&c| (c as f64 / full).clamp(0.0, 1.0).powf(power).max(MIN_WEIGHT)).collect()
}

/// The smallest weight [`confidence_weights`] gives: a keypoint the detector barely sees
/// still counts a little, so that no frame is left with too few points to fit.
pub const MIN_WEIGHT: f64 = 0.02;

/// Unweighted RMS reprojection error (pixels) of the observed points for `pose` and `q`.
/// Infinite when the input is unusable (no observed points, a non-finite uv, a wrong
/// joint count, non-finite pose or joints) or an observed point is behind the camera.
pub fn reprojection_rms(robot: &RobotModel, obs: &Observation, pose: DAffine3, q: &[f64]) -> f64 {
    let Ok(p) = Problem::new(robot, obs, None, &RefineConfig::default(), false) else {
        return f64::INFINITY;
    };
    if p.check_state(&pose, q, "given").is_err() {
        return f64::INFINITY;
    }
    let links = robot.chain.fk(q);
    reprojection_stats(&p, &pose, &links).0
}

/// Residuals (pixels: 2 per observed point, predicted - observed, unweighted; then the
/// prior rows) and the row-major Jacobian with respect to δ = (ω, v, dq), for tests.
#[doc(hidden)]
pub fn jacobian_for_test(
    robot: &RobotModel,
    obs: &Observation,
    pose: DAffine3,
    q: &[f64],
    prior: Option<&Prior>,
) -> Result<(Vec<f64>, Vec<f64>)> {
    let p = Problem::new(robot, obs, prior, &RefineConfig::default(), false)?;
    p.check_state(&pose, q, "given")?;
    let mut w = Work::new(p.np);
    let (links, frames) = robot.chain.fk_with_joint_frames(q);
    let (mut r, mut j) = (Vec::new(), Vec::new());
    for (k, &(i, uv)) in p.obs.iter().enumerate() {
        let Some(res) = p.point_rows(&pose, &links, &frames, i, uv, &mut w.cols, &mut w.ju, &mut w.jv) else {
            bail!("model point {i} is behind the camera");
        };
        let res = p.nearer(k, res);
        r.extend([res.x, res.y]);
        j.extend_from_slice(&w.ju);
        j.extend_from_slice(&w.jv);
    }
    for &(i, x) in &p.anchors {
        let res = p.anchor_rows(&pose, &links, &frames, i, x, &mut w.cols, &mut w.j3);
        for (c, row) in w.j3.iter().enumerate() {
            r.push(res[c]);
            j.extend_from_slice(row);
        }
    }
    p.prior_rows(&pose, q, &mut w.ju, |res, row| {
        r.push(res);
        j.extend_from_slice(row);
    });
    Ok((r, j))
}

/// The parameter update of [`refine`] (without clamping), for tests.
#[doc(hidden)]
pub fn apply_update_for_test(pose: DAffine3, q: &[f64], delta: &[f64]) -> (DAffine3, Vec<f64>) {
    let mut out = q.to_vec();
    (apply(&pose, q, delta, &mut out), out)
}
