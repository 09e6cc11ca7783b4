//! `bench train`: a trainer's speed over a few steps, with the time of each phase of a
//! step. A figure, not a test: nothing here asserts a speed.

use super::loop_::StepProfile;
use serde::Serialize;

/// A short training run's speed.
#[derive(Debug, Clone, Serialize)]
pub struct TrainBench {
    /// `lift` or `detector`, and the engine that computed the steps.
    pub net: String,
    pub engine: String,
    pub batch: usize,
    /// Steps timed (the run's first step, the warm-up, is left out).
    pub steps: usize,
    pub step_ms: f64,
    pub samples_per_s: f64,
    /// FLOPs of forward + backward (3x forward) per second.
    pub gflops: f64,
    /// Milliseconds per step of each phase.
    pub phases_ms: Vec<(String, f64)>,
    /// Milliseconds per step of each layer kind and direction, largest first, where the
    /// trainer books them (the detector on pretrained features).
    pub layers_ms: Vec<(String, f64)>,
    pub threads: usize,
    /// This machine's `gemm` on a (1024 x 512) . (512 x 512) product, measured in the same
    /// run: the rate the trainer's GFLOP/s is read against.
    pub gemm_gflops: f64,
}

impl TrainBench {
    /// From the profile of the timed steps and the FLOPs of one step.
    pub fn new(net: &str, engine: &str, batch: usize, prof: &StepProfile, flops_per_step: f64) -> Self {
        let n = prof.steps.max(1) as f64;
        let step_s = prof.total() / n;
        TrainBench {
            net: net.into(),
            engine: engine.into(),
            batch,
            steps: prof.steps,
            step_ms: step_s * 1e3,
            samples_per_s: batch as f64 / step_s,
            gflops: flops_per_step / step_s / 1e9,
            phases_ms: prof.phases().iter().map(|(k, v)| (k.to_string(), v / n * 1e3)).collect(),
            layers_ms: {
                let mut l: Vec<(String, f64)> = prof.layers.iter().map(|(k, v)| (k.clone(), v.as_secs_f64() / n * 1e3)).collect();
                l.sort_by(|a, b| b.1.total_cmp(&a.1));
                l
            },
            threads: crate::cpu::threads(),
            gemm_gflops: crate::infer::matmul::reference_gflops(1024, 512, 512, 10),
        }
    }

    /// Two lines for a terminal: the rates, then the phases.
    pub fn text(&self) -> String {
        let phases: Vec<String> = self.phases_ms.iter().map(|(k, v)| format!("{k} {v:.1}")).collect();
        let mut text = format!(
            "bench train {} ({} engine, {} threads): batch {}, {} steps: {:.1} ms/step, {:.1} samples/s, {:.1} GFLOP/s ({:.0} % of gemm's {:.1})\n  ms per step: {}",
            self.net, self.engine, self.threads, self.batch, self.steps, self.step_ms, self.samples_per_s, self.gflops, 100.0 * self.gflops / self.gemm_gflops, self.gemm_gflops, phases.join(", ")
        );
        if !self.layers_ms.is_empty() {
            let layers: Vec<String> = self.layers_ms.iter().map(|(k, v)| format!("{k} {v:.1}")).collect();
            text += &format!("\n  ms per step by layer kind: {}", layers.join(", "));
        }
        text
    }
}
