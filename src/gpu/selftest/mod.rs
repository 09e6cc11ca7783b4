//! Parity checks of the GPU path against the CPU reference (candle, or plain Rust), on small
//! inputs of awkward sizes. The tests (tests/gpu_*.rs) and `robokeygen selftest gpu` both run
//! them, so a machine lent with a GPU but without a Rust toolchain checks the kernels with
//! the release binary alone, by the same comparisons CI makes on lavapipe.
//!
//! - [`shaders`]: every WGSL file validates with naga and declares its layout's bindings.
//! - [`kernels`]: each kernel of the score network and the sampler.
//! - [`sampler`]: the score network's forward and DDIM runs, random and shipped weights.
//! - [`angles`]: the joint-angle network on the shipped weights.
//! - [`lift`]: the lifter on the GPU backend against the CPU backend.
//! - [`detector`]: conv, upsample, heatmap decode and the folded detector network.
//! - [`convnet`]: the pretrained-feature network's kernels and MoveNet's converted graph.

pub mod angles;
pub mod convnet;
pub mod detector;
pub mod kernels;
pub mod lift;
pub mod sampler;
pub mod shaders;

use super::GpuContext;
use anyhow::Result;
use rand::{rngs::StdRng, Rng};
use std::sync::Arc;

/// How much of each check to run: `Full` is what the tests run; `Quick` leaves out the
/// largest inputs (the compact detector, trained-weights sampling at K = 10) so that a
/// software rasteriser gets through in a minute or two.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Size {
    Quick,
    Full,
}

/// One comparison over several inputs ("cases"), reported by its worst case: the one whose
/// error is largest against its tolerance.
#[derive(Debug, Clone)]
pub struct Check {
    pub name: String,
    pub cases: usize,
    /// The worst case: (what, error, tolerance).
    pub worst: Option<(String, f64, f64)>,
    /// Every case over its tolerance, and every condition that did not hold.
    pub failures: Vec<String>,
}

impl Check {
    pub fn new(name: &str) -> Check {
        Check { name: name.to_string(), cases: 0, worst: None, failures: Vec::new() }
    }

    /// One case: `err` must be at most `tol` (a NaN error fails).
    pub fn case(&mut self, what: impl Into<String>, err: f64, tol: f64) {
        let what = what.into();
        self.cases += 1;
        let ratio = |e: f64, t: f64| if e <= t && t == 0.0 { 0.0 } else { e / t };
        let worse = match &self.worst {
            None => true,
            Some((_, e, t)) => err.is_nan() || ratio(err, tol) > ratio(*e, *t),
        };
        if worse {
            self.worst = Some((what.clone(), err, tol));
        }
        if !(err <= tol) {
            self.failures.push(format!("{what}: error {err:.3e} over tolerance {tol:.1e}"));
        }
    }

    /// A condition that must hold (no error figure), e.g. a shader that validates.
    pub fn require(&mut self, what: impl Into<String>, ok: bool, why: impl FnOnce() -> String) {
        let what = what.into();
        self.cases += 1;
        if !ok {
            self.failures.push(format!("{what}: {}", why()));
        }
    }

    pub fn passed(&self) -> bool {
        self.cases > 0 && self.failures.is_empty()
    }

    /// `PASS name: max err E (tol T) at WHAT, N cases`, and the failures after a FAIL.
    pub fn line(&self) -> String {
        let status = if self.passed() { "PASS" } else { "FAIL" };
        let figure = match &self.worst {
            Some((what, e, t)) => format!("max err {e:.2e} (tol {t:.1e}) at {what}"),
            None => "conditions only".to_string(),
        };
        let mut s = format!("{status} {}: {figure}, {} cases", self.name, self.cases);
        if self.cases == 0 {
            s.push_str(" (nothing was compared)");
        }
        for f in &self.failures {
            s.push_str("\n    ");
            s.push_str(f);
        }
        s
    }

    /// For tests: panics with the line when any case failed.
    pub fn assert_passed(&self) {
        assert!(self.passed(), "{}", self.line());
    }
}

/// Runs every check on `ctx` (the shader validation needs none), calling `each` as each
/// one finishes; a check that cannot run (an error building its inputs) is a failed check
/// naming the error.
pub fn run_all(ctx: &Arc<GpuContext>, size: Size, mut each: impl FnMut(&Check)) -> Vec<Check> {
    let mut all = Vec::new();
    let mut add = |name: &str, r: Result<Vec<Check>>| {
        let checks = r.unwrap_or_else(|e| {
            let mut c = Check::new(name);
            c.require("run", false, || format!("{e:#}"));
            vec![c]
        });
        for c in checks {
            each(&c);
            all.push(c);
        }
    };
    add("shaders", shaders::all());
    add("kernels", kernels::all(ctx));
    add("sampler", sampler::all(ctx, size));
    add("angles", angles::all(ctx));
    add("lift", lift::all(size));
    add("detector", detector::all(ctx, size));
    add("convnet", convnet::all(ctx, size));
    all
}

pub fn rand_vec(rng: &mut StdRng, n: usize, lo: f32, hi: f32) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(lo..hi)).collect()
}

/// max |a - b|
pub fn max_abs(got: &[f32], want: &[f32]) -> f64 {
    if got.len() != want.len() {
        return f64::NAN;
    }
    got.iter().zip(want).map(|(a, b)| (a - b).abs() as f64).fold(0.0, f64::max)
}

/// max |a - b| / (1 + |b|)
pub fn max_rel(got: &[f32], want: &[f32]) -> f64 {
    if got.len() != want.len() {
        return f64::NAN;
    }
    got.iter().zip(want).map(|(a, b)| ((a - b).abs() / (1.0 + b.abs())) as f64).fold(0.0, f64::max)
}

/// max |a - b| / max |b|; an error when the reference is degenerate (max |b| under `floor`),
/// where any answer would pass.
pub fn rel_to_scale(got: &[f32], want: &[f32], floor: f32) -> Result<f64> {
    let scale = want.iter().fold(0f32, |m, v| m.max(v.abs()));
    if scale <= floor {
        anyhow::bail!("reference output is degenerate (max |out| {scale}, expected over {floor})");
    }
    Ok(max_abs(got, want) / scale as f64)
}

/// The values of a candle tensor.
pub(crate) fn values(t: &candle_core::Tensor) -> Result<Vec<f32>> {
    Ok(t.flatten_all()?.to_vec1()?)
}

pub(crate) fn tensor(v: &[f32], shape: &[usize]) -> Result<candle_core::Tensor> {
    Ok(candle_core::Tensor::from_vec(v.to_vec(), shape, &candle_core::Device::Cpu)?)
}
