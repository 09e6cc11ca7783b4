//! Data: DREAM-format folders (reading and writing) and synthetic sampling.

pub mod dream;
pub mod fields;
pub mod keypoints2d;
pub mod preds;
pub mod resume;
pub mod synth;
pub mod synth_dream;
