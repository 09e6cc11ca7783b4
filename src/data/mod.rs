//! Data: DREAM-format folders (reading and writing) and synthetic sampling.

pub mod dream;
pub mod keypoints2d;
pub mod preds;
pub mod synth;
pub mod synth_dream;
