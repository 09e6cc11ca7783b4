//! VP-SDE: beta(t) = beta_min + t (beta_max - beta_min), t in [0, 1].

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct VpSchedule {
    pub beta_min: f64,
    pub beta_max: f64,
    /// Smallest training time (t ~ U(t_eps, 1)).
    pub t_eps: f64,
}

impl Default for VpSchedule {
    fn default() -> Self {
        VpSchedule { beta_min: 0.1, beta_max: 20.0, t_eps: 1e-3 }
    }
}

impl VpSchedule {
    /// alpha_bar(t) = exp(-integral_0^t beta) : the signal's variance share at time t.
    pub fn alpha_bar(&self, t: f64) -> f64 {
        (-(self.beta_min * t + 0.5 * (self.beta_max - self.beta_min) * t * t)).exp()
    }
    pub fn beta(&self, t: f64) -> f64 {
        self.beta_min + t * (self.beta_max - self.beta_min)
    }
}
