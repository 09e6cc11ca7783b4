//! Training on CPU with candle: the score network (VP-SDE denoising score matching with
//! EMA) and the joint-angle network, both on samples drawn on the fly.
//!
//! Beside the trainers: [`backprop`], the hand-written training passes (forward and
//! backward over a flat parameter buffer) of the score network, the detector and the
//! convolution graph, and [`init`], the seeded initial weights every trainer starts from.

pub mod angles;
pub mod backprop;
pub mod batch;
pub mod bench;
pub mod detector;
pub mod detector_data;
pub mod flat;
pub mod init;
pub mod lift;
mod loop_;
pub mod regress;
pub mod segmenter;

pub use loop_::{checkpoint_cpu_s, Engine, StepProfile, TrainOptions, TrainOutcome, Trained, Validate, Validation};
