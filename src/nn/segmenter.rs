//! The segmentation stage's network and file (`segmenter.json`): the detector's compact
//! encoder-decoder ([`super::detector::DetectorNet`]) with no keypoint maps, so its one
//! output map is the arm-mask logit at half the input side. It sees the whole frame
//! letterboxed into its input square (the prior channel stays zero), and its mask places
//! the keypoint detector's crop where no previous frame does (`crate::segment`).
//!
//! A segmenter on pretrained features ([`SegmenterConfig::convnet`]) is instead a
//! [`super::convnet::ConvNet`] with a one-map head, as the detector on pretrained features is.
//!
//! Sharing the detector's network means sharing its folded [`super::detector::Program`],
//! its WGSL kernels (`crate::gpu::GpuDetector`) and its hand-written training pass, each
//! already checked against the candle reference.

use super::detector::DetectorNetConfig;
use crate::weights::TrainRecord;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegmenterConfig {
    /// "segmenter".
    pub kind: String,
    /// `keypoints` 0: the head gives the mask logit alone.
    pub arch: DetectorNetConfig,
    /// A pixel is the arm where the sigmoid of its logit reaches this.
    pub threshold: f32,
    pub training: TrainRecord,
    /// Set for a segmenter on pretrained features (`train-segmenter --backbone`): the whole
    /// network, pretrained image features with a 1x1 head of one map (RGB input only, the
    /// map at 1 / arch.heat_stride), its weights under its layer names; `arch` then gives
    /// only the input side and the stride.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub convnet: Option<super::convnet::ConvNetConfig>,
}

impl SegmenterConfig {
    /// The shipped size: 160 px input (a 640 x 480 frame at a quarter of its width),
    /// the mask at 80 x 80.
    pub fn compact() -> DetectorNetConfig {
        DetectorNetConfig { input: 160, stem: 16, widths: [24, 48, 96], keypoints: 0, head: 16, heat_stride: 2 }
    }

    pub fn check(&self, what: &str) -> anyhow::Result<()> {
        if self.kind != "segmenter" {
            anyhow::bail!("{what}: kind {:?}: expected \"segmenter\"", self.kind);
        }
        let stride_ok = match &self.convnet {
            None => self.arch.heat_stride == 2,
            Some(_) => self.arch.heat_stride > 0 && self.arch.input % self.arch.heat_stride == 0,
        };
        if self.arch.keypoints != 0 || !stride_ok {
            anyhow::bail!("{what}: arch.keypoints {} and arch.heat_stride {}: expected 0 and a stride that divides the input (2 for the compact network): one mask map", self.arch.keypoints, self.arch.heat_stride);
        }
        if !(self.threshold > 0.0 && self.threshold < 1.0) {
            anyhow::bail!("{what}: threshold {}: expected a number in (0, 1)", self.threshold);
        }
        self.arch.check().map_err(|e| anyhow::anyhow!("{what}: {e}"))
    }
}
