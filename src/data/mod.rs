//! Data: DREAM-format folders (reading and writing) and synthetic sampling.

pub mod batch_output;
pub mod dream;
pub mod fields;
pub mod joint_log;
pub mod keypoints2d;
pub mod label;
pub mod preds;
pub mod pseudo;
pub mod resume;
pub mod shard;
pub mod synth;
pub mod synth_dream;
