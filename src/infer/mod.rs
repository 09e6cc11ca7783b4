//! Fast CPU inference: the score and joint-angle networks' passes on flat buffers
//! ([`score`], [`angles`], what the CPU lifter runs in place of the candle networks of
//! [`crate::nn`], which stay their reference), and the CPU kernels under them: [`matmul`],
//! row-major f32 products on gemm and a loop of its own for a few rows, and [`im2col`],
//! convolution as im2col + matmul (a candle op, forward and backward, which the detector
//! network runs). The reference loops of [`crate::nn::convnet`] and the hand-written
//! training passes of [`crate::train::backprop`] call these kernels too.

pub mod angles;
pub mod im2col;
pub mod matmul;
pub mod score;
