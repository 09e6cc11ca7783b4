//! Hand-written training passes: each network's forward over one flat parameter buffer (a
//! [`crate::train::flat::ParamLayout`], so that the training loop's fused AdamW and EMA
//! (`train_flat`) can step it) and its backward, written out around gemm
//! ([`crate::infer::matmul`]) instead of candle's autograd. The candle networks in
//! [`crate::nn`] stay the reference: each pass's tests hold its loss and gradient to them
//! (or to central differences).
//!
//! - [`score`]: the score network ([`crate::nn::score::ScoreNet`]);
//! - [`detector`]: the keypoint detector ([`crate::nn::detector::DetectorNet`]), NHWC;
//! - [`convnet`]: a graph of NHWC convolutions ([`crate::nn::convnet::ConvNet`]), the
//!   detector on pretrained features.

pub mod convnet;
pub mod detector;
pub mod score;
