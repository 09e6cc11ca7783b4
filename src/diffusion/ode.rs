//! Probability-flow ODE sampler over K candidates per frame, with an adaptive Dormand-Prince
//! 5(4) integrator (beside the DDIM sampler, same shapes and noise).
//!
//! The VP-SDE's probability flow, with sigma(t) = sqrt(1 - alpha_bar(t)) and the network's
//! eps(x, t) standing in for -sigma(t) * score:
//!   dx/dt = -0.5 beta(t) (x - eps(x, t) / sigma(t)),
//! integrated from t_start (noise) down to t_end > 0 (sigma(0) = 0, so t = 0 is singular);
//! at t_end one more evaluation gives the denoised x0 = (x - sigma eps) / sqrt(alpha_bar).
//!
//! DOPRI5: seven stages with FSAL (the last stage of an accepted step is the first of the
//! next), so a step costs six evaluations. The embedded 4th-order solution gives the error
//! estimate; its norm is the RMS over a frame's K x 3N entries of
//! err / (atol + rtol max(|x|, |x_new|)); a step is accepted when the norm is <= 1 and the
//! next step is h * clamp(0.9 norm^(-1/5), 0.2, 5) (at most h after a rejection).
//!
//! Each frame (its K rows) has its own t, h and accept/reject: all unfinished frames go
//! through the network together, each row with its own time, and finished frames leave the
//! batch, so a frame's result does not depend on which other frames share its batch.

use super::{stream_id, NoiseStream, SampleInit, VpSchedule};
use crate::nn::cond::COND_PER_POINT;
use crate::nn::score::{CondCache, ScoreNet};
use candle_core::{bail, DType, Device, Result, Tensor};

#[derive(Debug, Clone, Copy)]
pub struct OdeConfig {
    pub rtol: f64,
    pub atol: f64,
    /// Candidates per frame.
    pub k: usize,
    /// Start time: 1 from pure noise; online mode starts lower from the previous estimate.
    pub t_start: f64,
    /// End time (> 0), where the denoised estimate is taken.
    pub t_end: f64,
    /// First step size (in t).
    pub h_init: f64,
    /// Most steps (accepted + rejected) one frame may take.
    pub max_steps: usize,
    pub seed: u64,
}

impl Default for OdeConfig {
    fn default() -> Self {
        OdeConfig { rtol: 1e-3, atol: 1e-3, k: 10, t_start: 1.0, t_end: 1e-3, h_init: 0.05, max_steps: 500, seed: 0 }
    }
}

/// Per-frame cost of one `ode_sample` call (index f = frame f).
#[derive(Debug, Clone, Default)]
pub struct OdeStats {
    /// Network evaluations, the final denoising one included.
    pub nfe_per_frame: Vec<usize>,
    pub accepted: Vec<usize>,
    pub rejected: Vec<usize>,
}

/// Dormand-Prince 5(4) nodes, stage matrix (row s uses entries 0..s), 5th-order weights
/// (equal to the last row of A: FSAL) and error weights b5 - b4.
const C: [f64; 7] = [0.0, 1.0 / 5.0, 3.0 / 10.0, 4.0 / 5.0, 8.0 / 9.0, 1.0, 1.0];
const A: [[f64; 6]; 7] = [
    [0.0; 6],
    [1.0 / 5.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [3.0 / 40.0, 9.0 / 40.0, 0.0, 0.0, 0.0, 0.0],
    [44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0, 0.0, 0.0, 0.0],
    [19372.0 / 6561.0, -25360.0 / 2187.0, 64448.0 / 6561.0, -212.0 / 729.0, 0.0, 0.0],
    [9017.0 / 3168.0, -355.0 / 33.0, 46732.0 / 5247.0, 49.0 / 176.0, -5103.0 / 18656.0, 0.0],
    [35.0 / 384.0, 0.0, 500.0 / 1113.0, 125.0 / 192.0, -2187.0 / 6784.0, 11.0 / 84.0],
];
const E: [f64; 7] = [
    71.0 / 57600.0,
    0.0,
    -71.0 / 16695.0,
    71.0 / 1920.0,
    -17253.0 / 339200.0,
    22.0 / 525.0,
    -1.0 / 40.0,
];

/// Step-size control, the same for every frame.
#[derive(Debug, Clone, Copy)]
struct Control {
    rtol: f64,
    atol: f64,
    h_init: f64,
    max_steps: usize,
}

/// One frame's integration state.
struct Track {
    t: f64,
    h: f64,
    y: Vec<f64>,
    /// dy/dt at (t, y): the FSAL stage.
    k1: Vec<f64>,
    done: bool,
    accepted: usize,
    rejected: usize,
    evals: usize,
}

/// Integrates dy/dt = rhs(t, y) for several independent frames from t0 to t1 (either
/// direction). `rhs(active, t, y)` gets the indices of the frames to evaluate with their
/// times and states and returns their derivatives in the same order. `names` label frames
/// in errors. Returns the states at t1 and each frame's (accepted, rejected, evaluations).
fn integrate<R>(y0: Vec<Vec<f64>>, t0: f64, t1: f64, ctl: &Control, names: &[u64], mut rhs: R) -> Result<(Vec<Vec<f64>>, Vec<[usize; 3]>)>
where
    R: FnMut(&[usize], &[f64], &[&[f64]]) -> Result<Vec<Vec<f64>>>,
{
    let dir = if t1 >= t0 { 1.0 } else { -1.0 };
    let all: Vec<usize> = (0..y0.len()).collect();
    let k1 = rhs(&all, &vec![t0; y0.len()], &y0.iter().map(|y| y.as_slice()).collect::<Vec<_>>())?;
    let mut tr: Vec<Track> = y0
        .into_iter()
        .zip(k1)
        .map(|(y, k1)| Track { t: t0, h: ctl.h_init, y, k1, done: t0 == t1, accepted: 0, rejected: 0, evals: 1 })
        .collect();
    loop {
        let active: Vec<usize> = (0..tr.len()).filter(|&i| !tr[i].done).collect();
        if active.is_empty() {
            break;
        }
        // The step that reaches t1 lands on it exactly.
        let last: Vec<bool> = active
            .iter()
            .map(|&i| {
                let rem = (t1 - tr[i].t).abs();
                let l = tr[i].h >= rem;
                if l {
                    tr[i].h = rem;
                }
                l
            })
            .collect();
        let mut ks: Vec<Vec<Vec<f64>>> = vec![active.iter().map(|&i| std::mem::take(&mut tr[i].k1)).collect()];
        let mut y_stage: Vec<Vec<f64>> = Vec::new();
        for s in 1..7 {
            let ts: Vec<f64> = active.iter().map(|&i| tr[i].t + dir * C[s] * tr[i].h).collect();
            y_stage = active
                .iter()
                .enumerate()
                .map(|(j, &i)| {
                    let dh = dir * tr[i].h;
                    let mut y = tr[i].y.clone();
                    for (m, k) in ks.iter().enumerate() {
                        let a = A[s][m] * dh;
                        if a != 0.0 {
                            y.iter_mut().zip(&k[j]).for_each(|(y, k)| *y += a * k);
                        }
                    }
                    y
                })
                .collect();
            ks.push(rhs(&active, &ts, &y_stage.iter().map(|y| y.as_slice()).collect::<Vec<_>>())?);
        }
        // The 7th stage's state is the 5th-order solution (A[6] = b5).
        for (j, &i) in active.iter().enumerate() {
            let f = &mut tr[i];
            f.evals += 6;
            let (y_new, dh) = (&y_stage[j], dir * f.h);
            let mut sq = 0.0;
            for e in 0..f.y.len() {
                let err: f64 = dh * (0..7).map(|m| E[m] * ks[m][j][e]).sum::<f64>();
                let sc = ctl.atol + ctl.rtol * f.y[e].abs().max(y_new[e].abs());
                sq += (err / sc) * (err / sc);
            }
            let norm = (sq / f.y.len().max(1) as f64).sqrt();
            let ok = norm <= 1.0;
            // A NaN norm (a blown-up stage) counts as a rejection with the largest cut.
            let mut fac = if norm.is_nan() { 0.2 } else { (0.9 * norm.powf(-0.2)).clamp(0.2, 5.0) };
            if ok {
                f.accepted += 1;
                f.t = if last[j] { t1 } else { f.t + dh };
                f.y = y_new.clone();
                f.k1 = std::mem::take(&mut ks[6][j]);
                f.done = last[j];
            } else {
                f.rejected += 1;
                f.k1 = std::mem::take(&mut ks[0][j]);
                fac = fac.min(1.0);
            }
            f.h *= fac;
            if !f.done && f.accepted + f.rejected >= ctl.max_steps {
                bail!(
                    "ode sampler: frame {} took more than max_steps = {} steps ({} accepted, {} rejected; t = {}, h = {:e}, error norm {:e}); loosen rtol/atol or raise max_steps",
                    names[i], ctl.max_steps, f.accepted, f.rejected, f.t, f.h, norm
                );
            }
        }
    }
    let stats = tr.iter().map(|f| [f.accepted, f.rejected, f.evals]).collect();
    Ok((tr.into_iter().map(|f| f.y).collect(), stats))
}

/// The network's eps for some frames (K rows each), each frame at its own time; the
/// condition cache is rebuilt only when the set of frames changes.
struct EpsEval<'a> {
    net: &'a ScoreNet,
    cond: &'a Tensor,
    k: usize,
    cache: Option<(Vec<usize>, CondCache)>,
}

impl EpsEval<'_> {
    fn eval(&mut self, active: &[usize], t: &[f64], y: &[&[f64]]) -> Result<Vec<Vec<f64>>> {
        let dev = self.cond.device();
        if self.cache.as_ref().is_none_or(|(a, _)| a != active) {
            let idx = Tensor::from_vec(active.iter().map(|&i| i as u32).collect::<Vec<_>>(), active.len(), dev)?;
            let c = self.net.cond_cache(&self.cond.index_select(&idx, 0)?)?.repeat_rows(self.k)?;
            self.cache = Some((active.to_vec(), c));
        }
        let cache = &self.cache.as_ref().expect("cache set above").1;
        let per = y.first().map_or(0, |y| y.len());
        let rows = active.len() * self.k;
        let x: Vec<f32> = y.iter().flat_map(|y| y.iter().map(|&v| v as f32)).collect();
        let x = Tensor::from_vec(x, (rows, per / self.k), dev)?;
        let tt: Vec<f32> = t.iter().flat_map(|&t| std::iter::repeat_n(t as f32, self.k)).collect();
        let tt = Tensor::from_vec(tt, rows, dev)?;
        let eps: Vec<f32> = self.net.forward_cached(&x, &tt, cache, false)?.flatten_all()?.to_vec1()?;
        Ok(eps.chunks(per).map(|c| c.iter().map(|&v| v as f64).collect()).collect())
    }
}

/// Samples (F*K, 3N) normalised candidates for a condition of F rows (frame f's candidates
/// are rows f*K .. f*K+K) by integrating the probability-flow ODE. `frames[f]` is frame f's
/// identity: its start noise is the same stream `ddim_sample` uses, so with the same seed
/// both samplers start from the same noise.
pub fn ode_sample(net: &ScoreNet, sched: &VpSchedule, cond: &Tensor, init: SampleInit, cfg: &OdeConfig, frames: &[u64]) -> Result<(Tensor, OdeStats)> {
    let dev: &Device = cond.device();
    let (f, cw) = cond.dims2()?;
    let n3 = 3 * net.cfg.points;
    if cw != COND_PER_POINT * net.cfg.points {
        bail!("ode sampler: cond has {cw} columns, expected {} ({} points)", COND_PER_POINT * net.cfg.points, net.cfg.points);
    }
    if frames.len() != f {
        bail!("ode sampler: {} frame ids for {f} condition rows, expected one per row", frames.len());
    }
    if cfg.k == 0 || cfg.max_steps == 0 {
        bail!("ode sampler: k = {} and max_steps = {}, expected both >= 1", cfg.k, cfg.max_steps);
    }
    if !(cfg.t_end > 0.0 && cfg.t_start > cfg.t_end) {
        bail!("ode sampler: t_start = {}, t_end = {}, expected t_start > t_end > 0", cfg.t_start, cfg.t_end);
    }
    if !(cfg.h_init > 0.0 && cfg.rtol >= 0.0 && cfg.atol >= 0.0 && cfg.rtol + cfg.atol > 0.0) {
        bail!("ode sampler: h_init = {}, rtol = {}, atol = {}, expected h_init > 0 and tolerances >= 0, not both 0", cfg.h_init, cfg.rtol, cfg.atol);
    }
    let per = cfg.k * n3;
    let prev: Option<Vec<f32>> = match init {
        SampleInit::Noise => None,
        SampleInit::From(p) => {
            if p.dims2()? != (f * cfg.k, n3) {
                bail!("ode sampler: previous estimate has shape {:?}, expected ({}, {n3})", p.dims(), f * cfg.k);
            }
            Some(p.to_dtype(DType::F32)?.flatten_all()?.to_vec1()?)
        }
    };
    let ab0 = sched.alpha_bar(cfg.t_start);
    let y0: Vec<Vec<f64>> = frames
        .iter()
        .enumerate()
        .map(|(i, &fr)| {
            let z = NoiseStream::new(cfg.seed, stream_id(fr, 0)).fill(per);
            match &prev {
                None => z.iter().map(|&v| v as f64).collect(),
                // As ddim: sqrt(ab) prev + sqrt(1 - ab) z, in f32.
                Some(p) => p[i * per..(i + 1) * per].iter().zip(&z).map(|(&p, &z)| (p * ab0.sqrt() as f32 + z * (1.0 - ab0).sqrt() as f32) as f64).collect(),
            }
        })
        .collect();
    let mut ev = EpsEval { net, cond, k: cfg.k, cache: None };
    let sigma = |t: f64| (1.0 - sched.alpha_bar(t)).sqrt();
    let ctl = Control { rtol: cfg.rtol, atol: cfg.atol, h_init: cfg.h_init, max_steps: cfg.max_steps };
    let (ys, st) = if f == 0 {
        (Vec::new(), Vec::new())
    } else {
        integrate(y0, cfg.t_start, cfg.t_end, &ctl, frames, |active, t, y| {
            let eps = ev.eval(active, t, y)?;
            Ok(eps
                .iter()
                .zip(y)
                .zip(t)
                .map(|((e, y), &t)| {
                    let (hb, s) = (-0.5 * sched.beta(t), sigma(t));
                    y.iter().zip(e).map(|(&y, &e)| hb * (y - e / s)).collect()
                })
                .collect())
        })?
    };
    let mut x0: Vec<f32> = Vec::with_capacity(f * per);
    if f > 0 {
        let all: Vec<usize> = (0..f).collect();
        let eps = ev.eval(&all, &vec![cfg.t_end; f], &ys.iter().map(|y| y.as_slice()).collect::<Vec<_>>())?;
        let (s, a) = (sigma(cfg.t_end), sched.alpha_bar(cfg.t_end).sqrt());
        for (y, e) in ys.iter().zip(&eps) {
            x0.extend(y.iter().zip(e).map(|(&y, &e)| ((y - s * e) / a) as f32));
        }
    }
    let stats = OdeStats {
        nfe_per_frame: st.iter().map(|s| s[2] + 1).collect(),
        accepted: st.iter().map(|s| s[0]).collect(),
        rejected: st.iter().map(|s| s[1]).collect(),
    };
    Ok((Tensor::from_vec(x0, (f * cfg.k, n3), dev)?, stats))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ctl(tol: f64) -> Control {
        Control { rtol: tol, atol: tol, h_init: 0.05, max_steps: 10_000 }
    }

    /// dy/dt = -lambda_f y for frames with different lambdas, two components each.
    fn decay(lams: &[f64], t0: f64, t1: f64, tol: f64) -> (Vec<Vec<f64>>, Vec<[usize; 3]>) {
        let y0: Vec<Vec<f64>> = lams.iter().map(|_| vec![1.0, -2.0]).collect();
        let names: Vec<u64> = (0..lams.len() as u64).collect();
        integrate(y0, t0, t1, &ctl(tol), &names, |act, _t, y| Ok(act.iter().zip(y).map(|(&i, y)| y.iter().map(|v| -lams[i] * v).collect()).collect())).unwrap()
    }

    #[test]
    fn tableau_is_consistent_and_of_orders_5_and_4() {
        for s in 0..7 {
            assert!((A[s].iter().sum::<f64>() - C[s]).abs() < 1e-13, "row {s} sum");
        }
        // quadrature conditions sum b c^q = 1 / (q + 1): q <= 4 for b5, q <= 3 for b4 = b5 - E
        let b5 = A[6].iter().copied().chain([0.0]).collect::<Vec<_>>();
        let b4: Vec<f64> = b5.iter().zip(E).map(|(b, e)| b - e).collect();
        for (b, order) in [(&b5, 5), (&b4, 4)] {
            for q in 0..order {
                let v: f64 = (0..7).map(|i| b[i] * C[i].powi(q as i32)).sum();
                assert!((v - 1.0 / (q + 1) as f64).abs() < 1e-13, "order {order}, q {q}: {v}");
            }
        }
        // sum b a c = 1/6 for both
        for b in [&b5, &b4] {
            let v: f64 = (0..7).map(|i| b[i] * (0..6).map(|j| A[i][j] * C[j]).sum::<f64>()).sum();
            assert!((v - 1.0 / 6.0).abs() < 1e-13, "{v}");
        }
    }

    #[test]
    fn dopri5_solves_exponential_decay_both_directions() {
        for (t0, t1) in [(0.0, 2.0), (2.0, 0.5)] {
            let lams = [1.0, 7.0];
            for tol in [1e-4, 1e-9] {
                let (ys, _) = decay(&lams, t0, t1, tol);
                for (y, l) in ys.iter().zip(lams) {
                    let g = (-l * (t1 - t0)).exp();
                    for (y, exact) in y.iter().zip([g, -2.0 * g]) {
                        // global error within a few times the mixed tolerance
                        let bound = 10.0 * tol * (1.0 + exact.abs());
                        assert!((y - exact).abs() < bound, "t0 {t0} t1 {t1} tol {tol} lambda {l}: {y} vs {exact}");
                    }
                }
            }
        }
    }

    #[test]
    fn frames_control_their_own_steps() {
        let (_, st) = decay(&[1.0, 30.0], 0.0, 1.0, 1e-6);
        assert!(st[1][0] > st[0][0], "stiffer frame should take more steps: {st:?}");
        // FSAL: one start evaluation plus six per attempted step.
        for s in &st {
            assert_eq!(s[2], 1 + 6 * (s[0] + s[1]));
        }
        // A frame alone takes exactly the same path as in a batch.
        let (alone, st_alone) = decay(&[30.0], 0.0, 1.0, 1e-6);
        let (both, _) = decay(&[1.0, 30.0], 0.0, 1.0, 1e-6);
        assert_eq!(alone[0], both[1]);
        assert_eq!(st_alone[0], st[1]);
    }

    #[test]
    fn too_many_steps_is_an_error() {
        let r = integrate(vec![vec![1.0]], 0.0, 10.0, &Control { max_steps: 3, ..ctl(1e-10) }, &[42], |_, _, y| Ok(y.iter().map(|y| vec![-y[0]]).collect()));
        let e = r.unwrap_err().to_string();
        assert!(e.contains("frame 42") && e.contains("max_steps = 3"), "{e}");
    }
}
