//! Training on CPU with candle: the score network (VP-SDE denoising score matching with
//! EMA) and the joint-angle network, both on samples drawn on the fly.

pub mod angles;
pub mod batch;
pub mod bench;
pub mod detector;
pub mod detector_data;
pub mod flat;
pub mod lift;
mod loop_;
pub mod regress;

pub use loop_::{Engine, StepProfile, TrainOptions, TrainOutcome, Trained, Validate, Validation};
