//! Diffusion: the VP-SDE schedule, a counter-based noise generator and the DDIM sampler
//! (single-frame from pure noise, online from the previous frame's estimate).

mod ddim;
mod ode;
mod rng;
mod schedule;

pub use ddim::{ddim_sample, ddim_sample_flat, noise_coefs, stream_id, time_grid, DdimConfig, SampleInit};
pub use ode::{ode_sample, OdeConfig, OdeStats};
pub use rng::{philox4x32, NoiseStream};
pub use schedule::VpSchedule;
