//! The GPU path: hand-written WGSL compute kernels (`shaders/`) run through wgpu on any
//! Vulkan, Metal or DX12 device (lavapipe in CI), checked against the candle reference.
//!
//! - [`device`]: adapter choice (`WGPU_BACKEND`, `WGPU_ADAPTER_NAME`), limits, errors and
//!   device loss, buffers and read-back.
//! - [`pipelines`]: explicit bind-group layouts and the pipeline cache.
//! - [`shaders`]: the WGSL sources (with `//!include` expansion).
//! - [`kernels`]: one recorded dispatch per kernel, and one-shot helpers.
//! - [`score`]: the score network's weights on the device and its forward plan.
//! - [`angles`]: the joint-angle network's weights on the device and its forward plan.
//! - [`detector`]: the keypoint detector's folded network (`shaders/conv.wgsl`: conv,
//!   upsample + skip, heatmap decode), one command buffer per forward.
//! - [`convnet`]: a pretrained-feature network (`shaders/convnet.wgsl`: NHWC conv,
//!   depthwise conv, add, bilinear x2), one command buffer per forward.
//! - [`sampler`]: DDIM over frames x K candidates in one command buffer per run, and the
//!   candidates' mean and spread.

pub mod angles;
pub mod convnet;
pub mod detector;
pub mod device;
pub mod kernels;
pub mod pipelines;
pub mod sampler;
pub mod score;
pub mod selftest;
pub mod shaders;

pub use angles::GpuAngleNet;
pub use convnet::GpuConvNet;
pub use detector::GpuDetector;
pub use device::{context_or_skip, is_device_lost, stop_on_device_loss, AdapterChoice, GpuContext, MatmulKernel, DEVICE_LOST};
pub use kernels::Act;
pub use sampler::{GpuSampler, GpuSamples};
pub use score::GpuScoreNet;
