//! Building blocks shared by the networks (reference implementations for the WGSL kernels).

use candle_core::{DType, Device, Result, Tensor, D};
use candle_nn::{Module, VarBuilder};

/// Group normalisation of a (B, C) activation: C split into `groups`, each normalised over
/// its channels, then a per-channel affine. candle's GroupNorm wants rank >= 3.
#[derive(Debug, Clone)]
pub struct GroupNorm1d {
    groups: usize,
    weight: Tensor,
    bias: Tensor,
    eps: f64,
}

impl GroupNorm1d {
    pub fn new(groups: usize, channels: usize, vb: VarBuilder) -> Result<Self> {
        let weight = vb.get_with_hints(channels, "weight", candle_nn::Init::Const(1.0))?;
        let bias = vb.get_with_hints(channels, "bias", candle_nn::Init::Const(0.0))?;
        Ok(GroupNorm1d { groups, weight, bias, eps: 1e-5 })
    }
}

impl Module for GroupNorm1d {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, c) = x.dims2()?;
        let g = x.reshape((b, self.groups, c / self.groups))?;
        let mean = g.mean_keepdim(D::Minus1)?;
        let centred = g.broadcast_sub(&mean)?;
        let var = centred.sqr()?.mean_keepdim(D::Minus1)?;
        let normed = centred.broadcast_div(&(var + self.eps)?.sqrt()?)?.reshape((b, c))?;
        normed.broadcast_mul(&self.weight)?.broadcast_add(&self.bias)
    }
}

/// Sinusoidal embedding of diffusion time: label 999 t, `dim` features
/// ([sin, cos] of label * exp(-k ln(10000) / (half - 1)), k < half).
pub fn time_embedding(t: &Tensor, dim: usize, device: &Device) -> Result<Tensor> {
    let half = dim / 2;
    let denom = (half.max(2) - 1) as f64;
    let freqs: Vec<f32> = (0..half).map(|k| (-(k as f64) * 10000f64.ln() / denom).exp() as f32).collect();
    let freqs = Tensor::from_vec(freqs, (1, half), device)?;
    let label = (t.to_dtype(DType::F32)? * 999.0)?.unsqueeze(1)?;
    let arg = label.broadcast_mul(&freqs)?;
    Tensor::cat(&[arg.sin()?, arg.cos()?], 1)
}
