//! The joint-angle network's inference pass on flat buffers: what
//! [`crate::nn::angles::AngleNet::forward`] computes, for the CPU lifter. At the few rows
//! of an online frame (K + 1 hypotheses) candle's per-op allocations and packed products
//! cost more than the arithmetic; here each layer is one [`super::matmul::linear_rows`] and
//! a pass of bias and GELU. `AngleNet` stays the reference: the test checks this pass
//! against it.

use super::matmul::{linear_rows_with, Kernel};
use crate::nn::angles::AngleNetConfig;
use crate::train::flat::ParamLayout;
use anyhow::Result;
use candle_core::Tensor;
use std::collections::HashMap;
use std::ops::Range;
use std::path::Path;

/// One Linear: where its weight (out, in), as candle keeps it, and bias (out) lie.
struct Layer {
    w: Range<usize>,
    b: Range<usize>,
    out: usize,
    inp: usize,
}

pub struct AngleInfer {
    layers: Vec<Layer>,
    p: Vec<f32>,
}

impl AngleInfer {
    /// From named tensors (`fc{i}.weight`, `fc{i}.bias`, as `AngleNet` names them); `what`
    /// names their source in errors.
    pub fn from_tensors(cfg: &AngleNetConfig, tensors: &HashMap<String, Tensor>, what: &Path) -> Result<AngleInfer> {
        let mut dims = vec![3 * cfg.points];
        dims.extend(&cfg.hidden);
        dims.push(cfg.dof);
        let mut layout = ParamLayout::default();
        let layers = dims
            .windows(2)
            .enumerate()
            .map(|(i, d)| Layer { w: layout.push(&format!("fc{i}.weight"), &[d[1], d[0]]), b: layout.push(&format!("fc{i}.bias"), &[d[1]]), out: d[1], inp: d[0] })
            .collect();
        Ok(AngleInfer { layers, p: layout.buffer_from(tensors, what)? })
    }

    /// Raw outputs (rows, dof) for inputs (rows, 3N): Linear, GELU between layers, the
    /// products on `kernel`.
    pub fn forward(&self, x: &[f32], rows: usize, kernel: Kernel) -> Vec<f32> {
        let mut h = x.to_vec();
        for (i, l) in self.layers.iter().enumerate() {
            let mut y = vec![0f32; rows * l.out];
            linear_rows_with(&mut y, &h, rows, &self.p[l.w.clone()], l.out, l.inp, kernel);
            let act = i + 1 < self.layers.len();
            for row in y.chunks_mut(l.out) {
                for (v, b) in row.iter_mut().zip(&self.p[l.b.clone()]) {
                    *v += b;
                    if act {
                        *v = gelu(*v);
                    }
                }
            }
            h = y;
        }
        h
    }
}

/// candle's `gelu`: the tanh approximation 0.5 x (1 + tanh(sqrt(2 / pi) (x + 0.044715 x^3))).
fn gelu(x: f32) -> f32 {
    const S: f32 = 0.797_884_6; // sqrt(2 / pi)
    0.5 * x * (1.0 + (S * (x + 0.044715 * x * x * x)).tanh())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::angles::AngleNet;
    use candle_core::Device;
    use candle_nn::VarMap;
    use rand::{Rng, SeedableRng};

    /// The flat pass equals candle's forward on the same seeded weights, at row counts on
    /// both sides of `linear_rows`' switch to gemm, on both kernels.
    #[test]
    fn equals_the_candle_reference() {
        let cfg = AngleNetConfig { points: 5, dof: 4, hidden: vec![32, 16] };
        let varmap = VarMap::new();
        let net = AngleNet::new(&cfg, crate::train::init::seeded(&varmap, 7, &Device::Cpu)).unwrap();
        let flat = AngleInfer::from_tensors(&cfg, &crate::weights::varmap_tensors(&varmap), Path::new("test")).unwrap();
        let mut rng = rand::rngs::StdRng::seed_from_u64(8);
        for rows in [1, 4, 40] {
            let x: Vec<f32> = (0..rows * 15).map(|_| rng.random_range(-1.5f32..1.5)).collect();
            let want: Vec<f32> = net.forward(&Tensor::from_vec(x.clone(), (rows, 15), &Device::Cpu).unwrap()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
            for kernel in [Kernel::BySize, Kernel::Rows] {
                let got = flat.forward(&x, rows, kernel);
                let worst = got.iter().zip(&want).map(|(g, w)| (g - w).abs()).fold(0f32, f32::max);
                assert!(worst < 1e-5, "rows {rows} {kernel:?}: worst {worst}");
            }
        }
    }
}
