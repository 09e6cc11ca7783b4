//! The network both image stages run: an input square (B, 4, S, S) to C maps at the
//! heatmap stride (B, C, n, n). The keypoint detector's maps are its K heatmaps and a mask
//! logit, the segmenter's one mask logit. Either network kind runs on either engine:
//!
//! - the compact network folded into a [`Program`]: candle on the CPU, or the WGSL
//!   kernels of [`GpuDetector`];
//! - a [`ConvNet`] on pretrained features (RGB only): its CPU path, or [`GpuConvNet`].

use crate::gpu::{GpuContext, GpuConvNet, GpuDetector};
use crate::nn::convnet::ConvNet;
use crate::nn::detector::{DetectorNetConfig, Program};
use anyhow::{bail, Result};
use candle_core::{Device, Tensor};
use std::sync::Arc;

enum Net {
    Folded(Program),
    Pretrained(ConvNet),
}

/// Where the network runs.
enum Engine {
    Cpu,
    Gpu(GpuDetector),
    GpuNet(GpuConvNet),
}

pub struct MapNet {
    net: Net,
    engine: Engine,
}

impl MapNet {
    /// The compact network, on `ctx` (None: the CPU).
    pub fn folded(program: Program, ctx: Option<Arc<GpuContext>>) -> Result<MapNet> {
        let engine = match ctx {
            Some(ctx) => Engine::Gpu(GpuDetector::new(ctx, &program)?),
            None => Engine::Cpu,
        };
        Ok(MapNet { net: Net::Folded(program), engine })
    }

    /// A network on pretrained features, on `ctx` (None: the CPU).
    pub fn pretrained(net: ConvNet, ctx: Option<Arc<GpuContext>>) -> Result<MapNet> {
        let engine = match ctx {
            Some(ctx) => Engine::GpuNet(GpuConvNet::new(ctx, &net)?),
            None => Engine::Cpu,
        };
        Ok(MapNet { net: Net::Pretrained(net), engine })
    }

    /// Multiply-adds x 2 of one pass (`arch`: the compact network's shape).
    pub fn flops(&self, arch: &DetectorNetConfig) -> u64 {
        match &self.net {
            Net::Folded(_) => arch.flops(),
            Net::Pretrained(n) => n.flops(),
        }
    }

    pub fn backend_name(&self) -> String {
        match &self.engine {
            Engine::Cpu if matches!(self.net, Net::Pretrained(_)) => "cpu (pretrained-feature network)".into(),
            Engine::Cpu => "cpu (candle)".into(),
            Engine::Gpu(g) => format!("gpu ({})", g.describe()),
            Engine::GpuNet(g) => format!("gpu ({})", g.describe()),
        }
    }

    /// The WGSL engine of the compact network, which can also decode peaks on the device.
    pub fn gpu_detector(&self) -> Option<&GpuDetector> {
        match &self.engine {
            Engine::Gpu(g) => Some(g),
            _ => None,
        }
    }

    /// Every map of a batch of inputs `x` (B, 4, S, S) with S = `arch.input`: (B, C, n, n),
    /// C = `channels`, n = `arch.heat_size()`. `what` names the stage in errors.
    pub fn maps(&self, x: &[f32], b: usize, arch: &DetectorNetConfig, channels: usize, what: &str) -> Result<Vec<f32>> {
        let (s, n, c) = (arch.input, arch.heat_size(), channels);
        if x.len() != b * 4 * s * s {
            bail!("{what} input: {} values; expected {b} x 4 x {s} x {s}", x.len());
        }
        match (&self.engine, &self.net) {
            (Engine::Cpu | Engine::GpuNet(_), Net::Pretrained(net)) => {
                let x = net.from_unit_nchw(x, b, s, 4);
                let out = match &self.engine {
                    Engine::GpuNet(g) => g.forward(&x)?,
                    _ => net.forward(x),
                };
                if c == 1 {
                    // one channel: the NHWC maps are the NCHW ones
                    return Ok(out.data);
                }
                Ok((0..b * c * n * n)
                    .map(|i| {
                        let (bi, ch, p) = (i / (c * n * n), (i / (n * n)) % c, i % (n * n));
                        out.data[(bi * n * n + p) * c + ch]
                    })
                    .collect())
            }
            (Engine::Cpu, Net::Folded(program)) => Ok(program.forward(&Tensor::from_slice(x, (b, 4, s, s), &Device::Cpu)?)?.flatten_all()?.to_vec1::<f32>()?),
            (Engine::Gpu(g), _) => g.forward(x, b),
            (Engine::GpuNet(_), Net::Folded(_)) => bail!("{what}: a folded network on the pretrained-network engine (not made by the constructors)"),
        }
    }
}
