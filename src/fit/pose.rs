//! Rigid fitting of robot-frame points (FK of the predicted joints) to camera-frame points
//! (the lifted keypoints): find T with dst ≈ T * src, rotation proper, no scale.

use glam::{DAffine3, DMat3, DQuat, DVec3};

/// Which robust rigid fit [`fit_pose`] runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoseFitMethod {
    /// REDE-like: Kabsch on every triplet, softmax(1/residual) average ([`fit_triplets`]).
    Triplets,
    /// Iteratively reweighted Kabsch with Cauchy weights ([`fit_irls`]).
    Irls,
}

/// The method [`fit_pose`] should be called with unless there is a reason not to; see the
/// figures in [`fit_pose`]'s documentation.
pub const DEFAULT_POSE_FIT: PoseFitMethod = PoseFitMethod::Irls;

/// IRLS iterations [`fit_pose`] runs (it stops earlier once the pose stops moving).
pub const IRLS_ITERS: usize = 10;

/// Cauchy scale of [`fit_irls`] as a multiple of the median residual: a point this many
/// median residuals away gets weight 1/2.
const CAUCHY_K: f64 = 2.5;

/// Runs the chosen robust fit of `src` (robot frame) onto `dst` (camera frame) over the
/// points with `valid[i]`; None when fewer than 3 usable, non-collinear points remain.
///
/// IRLS won, and is [`DEFAULT_POSE_FIT`]: lower median and mean ADD than triplets in all 8
/// settings, about 47x faster, and within ~1 % of plain Kabsch when there are no outliers.
/// Measured by `cargo run --release --example compare_pose_fit` (seed 20240607, 2000
/// trials per row; built-in Panda, 17 points; src = FK(true joints + N(0, 0.05 rad)),
/// dst = true camera points + Gaussian noise per coordinate; "2 out" = 2 of 17 points
/// moved 20 cm; ADD = mean over the 7 metric points, fitted vs true pose, both with the
/// true joints; median / mean in mm; 2 shared CPU cores):
///
/// | noise | Kabsch | triplets | IRLS |
/// |---|---|---|---|
/// | 0.5 cm | 21.65 / 23.90 | 22.10 / 24.52 | 21.90 / 24.11 |
/// | 1 cm | 23.21 / 25.50 | 23.86 / 26.05 | 23.26 / 25.61 |
/// | 2 cm | 24.92 / 27.34 | 26.00 / 28.23 | 25.13 / 27.43 |
/// | 4 cm | 31.55 / 33.60 | 33.48 / 35.30 | 31.78 / 33.79 |
/// | 0.5 cm, 2 out | 32.12 / 33.91 | 22.76 / 25.04 | 22.50 / 24.81 |
/// | 1 cm, 2 out | 31.62 / 33.71 | 22.75 / 25.06 | 22.45 / 24.87 |
/// | 2 cm, 2 out | 33.64 / 35.36 | 26.46 / 28.42 | 26.06 / 28.32 |
/// | 4 cm, 2 out | 38.78 / 40.11 | 35.00 / 36.65 | 34.79 / 36.43 |
/// | time per fit | 1.8 us | 1100 us | 23 us |
///
/// (The joint noise dominates these ADDs; with the predicted joints instead of the true
/// ones, the pipeline's own ADD, the ranking is the same: e.g. 1 cm, 2 out: Kabsch 23.2,
/// triplets 10.1, IRLS 9.7 mm mean.)
pub fn fit_pose(method: PoseFitMethod, src: &[DVec3], dst: &[DVec3], valid: &[bool]) -> Option<DAffine3> {
    match method {
        PoseFitMethod::Triplets => fit_triplets(src, dst, valid),
        PoseFitMethod::Irls => fit_irls(src, dst, valid, IRLS_ITERS),
    }
}

/// Weighted least-squares rigid fit (Kabsch, solved with Horn's quaternion method, so the
/// rotation is always proper). Points with weight 0 are ignored (they may be non-finite).
/// None when the lengths differ, a weight is negative or non-finite, a weighted point is
/// non-finite, fewer than 3 points carry weight, or the weighted points are collinear
/// (rotation about the line undetermined).
pub fn kabsch(src: &[DVec3], dst: &[DVec3], w: &[f64]) -> Option<DAffine3> {
    if src.len() != dst.len() || src.len() != w.len() {
        return None;
    }
    if w.iter().any(|&wi| !(wi.is_finite() && wi >= 0.0)) {
        return None;
    }
    let pts = (0..src.len()).filter(|&i| w[i] > 0.0).map(|i| (src[i], dst[i], w[i]));
    let (q, t) = kabsch_core(pts)?;
    Some(DAffine3::from_mat3_translation(DMat3::from_quat(q), t))
}

/// Core of [`kabsch`] over `(src, dst, weight > 0)` triples: rotation quaternion and
/// translation. The iterator is walked twice (centroids first, for precision).
fn kabsch_core<I>(pts: I) -> Option<(DQuat, DVec3)>
where
    I: Iterator<Item = (DVec3, DVec3, f64)> + Clone,
{
    let (mut wsum, mut cs, mut cd, mut n) = (0.0, DVec3::ZERO, DVec3::ZERO, 0usize);
    for (s, d, w) in pts.clone() {
        if !(s.is_finite() && d.is_finite()) {
            return None;
        }
        wsum += w;
        cs += w * s;
        cd += w * d;
        n += 1;
    }
    if n < 3 || !(wsum > 0.0 && wsum.is_finite()) {
        return None;
    }
    cs /= wsum;
    cd /= wsum;
    // m[a][b] = sum w s_a d_b (cross-covariance); c = sum w s s^T (src spread).
    let mut m = [[0.0f64; 3]; 3];
    let mut c = [[0.0f64; 3]; 3];
    for (s, d, w) in pts {
        let (s, d) = ((s - cs).to_array(), (d - cd).to_array());
        for a in 0..3 {
            for b in 0..3 {
                m[a][b] += w * s[a] * d[b];
                c[a][b] += w * s[a] * s[b];
            }
        }
    }
    // Collinear or coincident points: the second principal spread vanishes. With the
    // spread's eigenvalues l1 >= l2 >= l3, trace = l1 + l2 + l3 and the sum of principal
    // 2x2 minors is l1 l2 + l1 l3 + l2 l3, within 3x of l1 l2: their ratio tracks l2 / l1.
    let trace = c[0][0] + c[1][1] + c[2][2];
    let minors = c[0][0] * c[1][1] - c[0][1] * c[1][0] + c[0][0] * c[2][2] - c[0][2] * c[2][0]
        + c[1][1] * c[2][2] - c[1][2] * c[2][1];
    if trace.is_nan() || trace <= 0.0 || minors <= 1e-12 * trace * trace {
        return None;
    }
    let (sxx, sxy, sxz) = (m[0][0], m[0][1], m[0][2]);
    let (syx, syy, syz) = (m[1][0], m[1][1], m[1][2]);
    let (szx, szy, szz) = (m[2][0], m[2][1], m[2][2]);
    // Horn (1987): the unit quaternion (w, x, y, z) maximising sum w d.(R s) is the top
    // eigenvector of this symmetric matrix.
    let n4 = [
        [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
        [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
        [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
        [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
    ];
    let (vals, vecs) = jacobi_eigen(n4);
    let mut order = [0usize, 1, 2, 3];
    order.sort_by(|&a, &b| vals[b].total_cmp(&vals[a]));
    let (top, second) = (vals[order[0]], vals[order[1]]);
    let scale = vals.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    // A repeated top eigenvalue leaves the rotation undetermined (e.g. all dst equal).
    let gap = top - second;
    if gap.is_nan() || gap <= 1e-12 * scale {
        return None;
    }
    let k = order[0];
    let q = DQuat::from_xyzw(vecs[1][k], vecs[2][k], vecs[3][k], vecs[0][k]).normalize();
    if !q.is_finite() {
        return None;
    }
    let t = cd - q * cs;
    Some((q, t))
}

/// Eigen-decomposition of a symmetric matrix by cyclic Jacobi rotations: eigenvalues and
/// eigenvectors as columns (`vecs[i][k]` = component i of eigenvector k).
#[allow(clippy::needless_range_loop)] // the (p, q) index pairs are the algorithm
fn jacobi_eigen<const N: usize>(mut a: [[f64; N]; N]) -> ([f64; N], [[f64; N]; N]) {
    let mut v = [[0.0f64; N]; N];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    let norm: f64 = a.iter().flatten().map(|x| x * x).sum();
    for _sweep in 0..50 {
        let mut off = 0.0;
        for p in 0..N {
            for q in p + 1..N {
                off += a[p][q] * a[p][q];
            }
        }
        if off <= 1e-32 * norm || off == 0.0 {
            break;
        }
        for p in 0..N {
            for q in p + 1..N {
                let apq = a[p][q];
                if apq == 0.0 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * apq);
                let t = if theta.abs() > 1e150 {
                    0.5 / theta
                } else {
                    theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt())
                };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                // A <- J^T A J with J the (p, q) plane rotation [[c, s], [-s, c]].
                for row in a.iter_mut() {
                    let (kp, kq) = (row[p], row[q]);
                    row[p] = c * kp - s * kq;
                    row[q] = s * kp + c * kq;
                }
                for k in 0..N {
                    let (pk, qk) = (a[p][k], a[q][k]);
                    a[p][k] = c * pk - s * qk;
                    a[q][k] = s * pk + c * qk;
                }
                a[p][q] = 0.0;
                a[q][p] = 0.0;
                for row in v.iter_mut() {
                    let (kp, kq) = (row[p], row[q]);
                    row[p] = c * kp - s * kq;
                    row[q] = s * kp + c * kq;
                }
            }
        }
    }
    let mut vals = [0.0; N];
    for (i, val) in vals.iter_mut().enumerate() {
        *val = a[i][i];
    }
    (vals, v)
}

/// Indices with `valid[i]` whose src and dst are finite; None when the lengths differ.
fn usable(src: &[DVec3], dst: &[DVec3], valid: &[bool]) -> Option<Vec<usize>> {
    if src.len() != dst.len() || src.len() != valid.len() {
        return None;
    }
    Some((0..src.len()).filter(|&i| valid[i] && src[i].is_finite() && dst[i].is_finite()).collect())
}

fn mean_residual(q: DQuat, t: DVec3, src: &[DVec3], dst: &[DVec3], idx: &[usize]) -> f64 {
    idx.iter().map(|&i| (q * src[i] + t - dst[i]).length()).sum::<f64>() / idx.len() as f64
}

/// REDE-like fit: a Kabsch hypothesis for every triplet of usable points (collinear
/// triplets skipped), each scored by its mean residual e over all usable points, weights
/// softmax(1/e); the rotation is the weighted average of the quaternions sign-aligned to
/// the best hypothesis, the translation the weighted average of the translations.
/// Points with `valid[i]` false or non-finite coordinates are not used. None when the
/// lengths differ or no non-collinear triplet exists.
pub fn fit_triplets(src: &[DVec3], dst: &[DVec3], valid: &[bool]) -> Option<DAffine3> {
    let idx = usable(src, dst, valid)?;
    let n = idx.len();
    if n < 3 {
        return None;
    }
    let mut hyps: Vec<(DQuat, DVec3, f64)> = Vec::with_capacity(n * (n - 1) * (n - 2) / 6);
    for a in 0..n {
        for b in a + 1..n {
            for c in b + 1..n {
                let (i, j, k) = (idx[a], idx[b], idx[c]);
                let (e1, e2) = (src[j] - src[i], src[k] - src[i]);
                let longest = e1.length_squared().max(e2.length_squared()).max((src[k] - src[j]).length_squared());
                // Height of the triangle below 1e-3 of its longest edge: the rotation about
                // that edge is not determined by these three points.
                if e1.cross(e2).length() <= 1e-3 * longest {
                    continue;
                }
                let tri = [i, j, k].into_iter().map(|p| (src[p], dst[p], 1.0));
                if let Some((q, t)) = kabsch_core(tri) {
                    hyps.push((q, t, mean_residual(q, t, src, dst, &idx)));
                }
            }
        }
    }
    let best = hyps.iter().min_by(|x, y| x.2.total_cmp(&y.2))?;
    let (qb, inv_best) = (best.0, 1.0 / best.2.max(1e-300));
    let (mut qs, mut ts, mut ws) = (DQuat::from_xyzw(0.0, 0.0, 0.0, 0.0), DVec3::ZERO, 0.0);
    for &(q, t, e) in &hyps {
        // softmax(1/e) with the maximum (the best hypothesis) subtracted: no overflow.
        let w = (1.0 / e.max(1e-300) - inv_best).exp();
        let q = if q.dot(qb) < 0.0 { -q } else { q };
        qs += q * w;
        ts += w * t;
        ws += w;
    }
    let q = qs.normalize();
    if !(q.is_finite() && ws > 0.0) {
        return None;
    }
    Some(DAffine3::from_mat3_translation(DMat3::from_quat(q), ts / ws))
}

/// IRLS: plain Kabsch over the usable points, then up to `iters` rounds of weighted Kabsch
/// with Cauchy weights 1 / (1 + (r / (2.5 median r))^2) from the current residuals r.
/// Stops early once the pose moves less than 1e-12 (m, rad). Points with `valid[i]` false
/// or non-finite coordinates are not used. None when the lengths differ or fewer than 3
/// usable non-collinear points remain.
pub fn fit_irls(src: &[DVec3], dst: &[DVec3], valid: &[bool], iters: usize) -> Option<DAffine3> {
    let idx = usable(src, dst, valid)?;
    let mut w = vec![0.0; src.len()];
    for &i in &idx {
        w[i] = 1.0;
    }
    let mut pose = kabsch(src, dst, &w)?;
    let mut r = vec![0.0; idx.len()];
    for _ in 0..iters {
        for (ri, &i) in r.iter_mut().zip(&idx) {
            *ri = (pose.transform_point3(src[i]) - dst[i]).length();
        }
        let mut sorted = r.clone();
        sorted.sort_by(|a, b| a.total_cmp(b));
        let mid = sorted.len() / 2;
        let med = if sorted.len() % 2 == 1 { sorted[mid] } else { 0.5 * (sorted[mid - 1] + sorted[mid]) };
        if med.is_nan() || med <= 0.0 {
            break; // an exact fit: nothing to reweight
        }
        let scale = CAUCHY_K * med;
        for (&ri, &i) in r.iter().zip(&idx) {
            w[i] = 1.0 / (1.0 + (ri / scale).powi(2));
        }
        let Some(next) = kabsch(src, dst, &w) else { break };
        let moved = (next.translation - pose.translation).length()
            + (next.matrix3 - pose.matrix3).to_cols_array().iter().fold(0.0f64, |a, v| a.max(v.abs()));
        pose = next;
        if moved < 1e-12 {
            break;
        }
    }
    Some(pose)
}
