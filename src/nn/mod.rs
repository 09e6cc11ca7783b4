//! Network architectures (candle) and weight files: the score network that lifts 2D
//! keypoints to 3D, and the joint-angle network. These candle models are the reference the
//! WGSL kernels are checked against.

pub mod angles;
pub mod angles_infer;
pub mod cond;
pub mod convnet;
pub mod convnet_backprop;
pub mod detector;
pub mod detector_backprop;
pub mod half;
pub mod im2col;
pub mod init;
pub mod layers;
pub mod matmul;
pub mod norm;
pub mod regress;
pub mod score;
pub mod score_backprop;
pub mod score_infer;
pub mod tfjs;
pub mod weights;
