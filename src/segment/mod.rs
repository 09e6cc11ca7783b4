//! The segmentation stage: frame -> the arm's mask over the whole image -> the square crop
//! the keypoint detector looks through, where no previous frame places it (a first frame,
//! single-frame mode, a lost track). As in RoboKeyGen's detector, which segments the arm
//! (PIDNet) before it looks for keypoints: a whole-frame keypoint pass latches onto clutter
//! (docs/results-real.md), a mask is a simpler thing to get right.
//!
//! - [`region`]: the mask's regions, the arm's bounds, IoU.
//! - [`eval`]: masks and crops of a DREAM folder against its rendered masks.

pub mod eval;
pub mod region;

use crate::detect::crop::{network_input, prior_heatmap, sample_rgb, CropBox};
use crate::detect::heatmap::{crop_to_heat, heat_to_crop};
use crate::detect::mapnet::MapNet;
use crate::gpu::GpuContext;
use crate::nn::convnet::ConvNet;
use crate::nn::detector::{DetectorNet, Program};
use crate::nn::segmenter::SegmenterConfig;
use crate::weights::{paths, read_config};
use anyhow::{bail, Context, Result};
use candle_core::Device;
use glam::DVec2;
use std::path::Path;
use std::sync::Arc;

/// Crop side over the mask's bounding box: the silhouette's box is already wider than the
/// keypoints' (which the detector's own 1.3 is over), by the arm's thickness.
pub const MASK_CROP_MARGIN: f64 = 1.15;

/// The arm's mask of one frame, at the network's map resolution.
#[derive(Debug, Clone)]
pub struct ArmMask {
    /// The square the network saw: the whole frame letterboxed.
    pub bx: CropBox,
    /// Network input side S, and input pixels per map pixel (the map is S / stride on a side).
    pub input: usize,
    pub stride: usize,
    /// Map side n and the arm probability per map pixel, row-major n x n.
    pub side: usize,
    pub prob: Vec<f32>,
    pub threshold: f32,
    pub width: u32,
    pub height: u32,
}

impl ArmMask {
    /// The mask of `rgb` from the one logit map (n x n) of a network of shape `arch` that
    /// saw it through `bx`.
    pub fn from_logits(rgb: &image::RgbImage, bx: CropBox, arch: &crate::nn::detector::DetectorNetConfig, logits: &[f32], threshold: f32) -> ArmMask {
        let prob = logits.iter().map(|&z| 1.0 / (1.0 + (-z).exp())).collect();
        ArmMask { bx, input: arch.input, stride: arch.heat_stride, side: arch.heat_size(), prob, threshold, width: rgb.width(), height: rgb.height() }
    }

    /// A mask given at the image's own pixels (`NNNNNN.mask.png`, nonzero the arm; the truth
    /// of a labelled frame): the map is the frame letterboxed at one map pixel per image pixel.
    pub fn from_image_mask(mask: &image::GrayImage) -> ArmMask {
        let (w, h) = mask.dimensions();
        let bx = CropBox::full_image(w, h);
        let side = w.max(h) as usize;
        let (ox, oy) = ((side - w as usize) / 2, (side - h as usize) / 2);
        let mut prob = vec![0f32; side * side];
        for (x, y, p) in mask.enumerate_pixels() {
            if p.0[0] > 0 {
                prob[(y as usize + oy) * side + x as usize + ox] = 1.0;
            }
        }
        ArmMask { bx, input: side, stride: 1, side, prob, threshold: 0.5, width: w, height: h }
    }

    /// Map pixel under the image point `uv` (pixel coordinates), None outside the map.
    fn map_index(&self, uv: DVec2) -> Option<usize> {
        let q = crop_to_heat(self.bx.to_crop(uv, self.input as u32), self.stride);
        let (i, j) = (q.x.round(), q.y.round());
        let n = self.side as f64;
        (i >= 0.0 && j >= 0.0 && i < n && j < n).then(|| j as usize * self.side + i as usize)
    }

    /// Whether the image point `uv` is the arm (nearest map pixel).
    pub fn is_arm(&self, uv: DVec2) -> bool {
        self.map_index(uv).is_some_and(|i| self.prob[i] >= self.threshold)
    }

    /// The mask seen through the crop `bx` at S x S, row-major.
    pub fn in_crop(&self, bx: &CropBox, s: u32) -> Vec<bool> {
        (0..s * s).map(|p| self.is_arm(bx.to_image(DVec2::new((p % s) as f64, (p / s) as f64), s))).collect()
    }

    /// The mask at the image's pixels (nearest map pixel), row-major width x height.
    pub fn image_mask(&self) -> Vec<bool> {
        let mut out = Vec::with_capacity((self.width * self.height) as usize);
        for y in 0..self.height {
            for x in 0..self.width {
                out.push(self.is_arm(DVec2::new(x as f64, y as f64)));
            }
        }
        out
    }

    /// The arm's bounding box in image pixel coordinates (lowest and highest pixel centre
    /// covered): over the mask's largest region and every region at least a quarter of it
    /// (an occluder or the thing held can split the arm). None when nothing reaches the
    /// threshold.
    pub fn arm_bounds(&self) -> Option<(DVec2, DVec2)> {
        let on: Vec<bool> = self.prob.iter().map(|&p| p >= self.threshold).collect();
        let keep = region::main_regions(&on, self.side, 0.25);
        let s = self.input as u32;
        let (mut lo, mut hi) = (DVec2::splat(f64::INFINITY), DVec2::splat(f64::NEG_INFINITY));
        for (i, _) in keep.iter().enumerate().filter(|(_, &k)| k) {
            let c = DVec2::new((i % self.side) as f64, (i / self.side) as f64);
            // the map pixel's extent, half a map pixel either side of its centre
            for d in [-0.5, 0.5] {
                let p = self.bx.to_image(heat_to_crop(c + DVec2::splat(d), self.stride), s);
                lo = lo.min(p);
                hi = hi.max(p);
            }
        }
        lo.is_finite().then_some((lo, hi))
    }

    /// The detector's crop: `margin` x the arm's bounding box, None without an arm.
    pub fn crop(&self, margin: f64) -> Option<CropBox> {
        let (lo, hi) = self.arm_bounds()?;
        CropBox::around(&[lo, hi], margin)
    }
}

pub struct Segmenter {
    pub cfg: SegmenterConfig,
    net: MapNet,
    /// Crop side over the mask's bounding box.
    pub margin: f64,
}

impl Segmenter {
    /// `dir/segmenter.json` + `dir/segmenter.safetensors`, on `ctx` (None: the CPU).
    pub fn load(dir: &Path, ctx: Option<Arc<GpuContext>>) -> Result<Segmenter> {
        let (pj, ps) = paths(dir, "segmenter");
        let cfg: SegmenterConfig = read_config(&pj)?;
        cfg.check(&pj.display().to_string())?;
        if let Some(c) = &cfg.convnet {
            let net = ConvNet::from_tensors(c.clone(), crate::weights::read_safetensors(&ps)?, &ps.display().to_string())?;
            return Self::from_convnet(cfg, net, ctx).with_context(|| pj.display().to_string());
        }
        let (net, _) = crate::weights::build_from_file(&ps, &Device::Cpu, |vb| DetectorNet::new(&cfg.arch, vb))?;
        Self::from_program(cfg, net.fold()?, ctx)
    }

    /// A segmenter on pretrained features: `net` maps an RGB square of `cfg.arch.input` to
    /// one mask logit map at `cfg.arch.heat_stride`.
    pub fn from_convnet(cfg: SegmenterConfig, net: ConvNet, ctx: Option<Arc<GpuContext>>) -> Result<Segmenter> {
        cfg.check("segmenter")?;
        let (s, n) = (cfg.arch.input, cfg.arch.heat_size());
        let out = net.cfg.shapes(s, s).last().copied().unwrap_or((0, 0, 0));
        if out != (n, n, 1) {
            bail!("segmenter network: {s} x {s} in gives {} maps of {} x {}; the config asks for one of {n} x {n}", out.2, out.0, out.1);
        }
        Ok(Segmenter { cfg, net: MapNet::pretrained(net, ctx)?, margin: MASK_CROP_MARGIN })
    }

    /// Whether `dir` holds a segmenter's config.
    pub fn present(dir: &Path) -> bool {
        paths(dir, "segmenter").0.is_file()
    }

    pub fn from_program(cfg: SegmenterConfig, program: Program, ctx: Option<Arc<GpuContext>>) -> Result<Segmenter> {
        cfg.check("segmenter")?;
        Ok(Segmenter { cfg, net: MapNet::folded(program, ctx)?, margin: MASK_CROP_MARGIN })
    }

    pub fn backend_name(&self) -> String {
        self.net.backend_name()
    }

    /// Multiply-adds x 2 of one pass.
    pub fn flops(&self) -> u64 {
        self.net.flops(&self.cfg.arch)
    }

    /// The network input of `rgb`, letterboxed: (1, 4, S, S), the prior channel zero.
    pub fn input(&self, rgb: &image::RgbImage) -> (CropBox, Vec<f32>) {
        let s = self.cfg.arch.input as u32;
        let bx = CropBox::full_image(rgb.width(), rgb.height());
        let crop = sample_rgb(rgb.as_raw(), rgb.width(), rgb.height(), &bx, s);
        (bx, network_input(&crop, &prior_heatmap(&[], s, 1.0)))
    }

    /// Mask logits of a batch of inputs (B, 4, S, S): (B, n, n).
    pub fn logits(&self, x: &[f32], b: usize) -> Result<Vec<f32>> {
        self.net.maps(x, b, &self.cfg.arch, 1, "segmenter")
    }

    /// The arm's mask of a frame.
    pub fn mask(&self, rgb: &image::RgbImage) -> Result<ArmMask> {
        if rgb.width() == 0 || rgb.height() == 0 {
            bail!("segmenter: empty image");
        }
        let (bx, x) = self.input(rgb);
        let logits = self.logits(&x, 1).context("segmenter")?;
        Ok(ArmMask::from_logits(rgb, bx, &self.cfg.arch, &logits, self.cfg.threshold))
    }
}
