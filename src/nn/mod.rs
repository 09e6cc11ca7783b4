//! Network architectures (candle) and their configs: the score network that lifts 2D
//! keypoints to 3D, the joint-angle network, the keypoint detector (and the graph of NHWC
//! convolutions that pretrained image features run as), and the regression baseline. These
//! candle models are the reference that the fast CPU passes ([`crate::infer`]), the
//! hand-written training passes ([`crate::train::backprop`]) and the WGSL kernels are
//! checked against.
//!
//! Each network's file config (the `NAME.json` beside its weights: `LiftConfig`,
//! `AngleConfig`, `DetectorConfig`, `RegressConfig`) is defined beside the network, and
//! [`check`] checks a file of any kind against the network it names; reading and writing
//! the files themselves is [`crate::weights`], which uses no module here.

pub mod angles;
pub mod check;
pub mod cond;
pub mod convnet;
pub mod detector;
pub mod layers;
pub mod norm;
pub mod regress;
pub mod score;
pub mod segmenter;
