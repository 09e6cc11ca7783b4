//! Parameters as one flat f32 buffer, with AdamW, gradient clipping and the EMA as fused
//! passes over it. candle's optimiser runs about ten tensor ops per variable per step, each
//! a pass over memory with its own allocation; here a step is one pass over (parameter,
//! gradient, moments) and one over (EMA, parameter).
//!
//! Names and shapes are candle's (a Linear's weight is (out, in)), so checkpoints and
//! shipped weights are the files the candle networks load.

use anyhow::{bail, Context, Result};
use candle_core::{Device, Tensor};
use rayon::prelude::*;
use std::collections::HashMap;
use std::ops::Range;
use std::path::Path;

/// Where each named parameter lies in the flat buffer.
#[derive(Debug, Clone, Default)]
pub struct ParamLayout {
    entries: Vec<(String, Vec<usize>, Range<usize>)>,
    len: usize,
}

impl ParamLayout {
    /// Appends a parameter; returns its range in the buffer.
    pub fn push(&mut self, name: &str, shape: &[usize]) -> Range<usize> {
        let n: usize = shape.iter().product();
        let r = self.len..self.len + n;
        self.entries.push((name.to_string(), shape.to_vec(), r.clone()));
        self.len += n;
        r
    }

    /// Total number of scalars.
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The buffer's parameters as named tensors.
    pub fn tensors(&self, data: &[f32]) -> Result<HashMap<String, Tensor>> {
        self.entries
            .iter()
            .map(|(name, shape, r)| Ok((name.clone(), Tensor::from_slice(&data[r.clone()], shape.as_slice(), &Device::Cpu)?)))
            .collect()
    }

    /// A buffer filled from named tensors (every parameter must be there with its shape;
    /// `what` names the source in errors).
    pub fn buffer_from(&self, tensors: &HashMap<String, Tensor>, what: &Path) -> Result<Vec<f32>> {
        let mut data = vec![0f32; self.len];
        for (name, shape, r) in &self.entries {
            let t = tensors.get(name).with_context(|| format!("{}: no tensor {name:?}", what.display()))?;
            if t.dims() != shape.as_slice() {
                bail!("{}: tensor {name:?} has shape {:?}, expected {shape:?}", what.display(), t.dims());
            }
            let v = t.to_dtype(candle_core::DType::F32)?.flatten_all()?.to_vec1::<f32>()?;
            data[r.clone()].copy_from_slice(&v);
        }
        Ok(data)
    }
}

/// Elements per parallel chunk of the fused passes.
const CHUNK: usize = 1 << 14;

/// AdamW as candle's `AdamW` computes it (bias-corrected moments, decoupled weight
/// decay), over flat buffers, leaving frozen ranges (a batch norm's running statistics)
/// as they are.
#[derive(Debug, Clone)]
pub struct AdamW {
    m: Vec<f32>,
    v: Vec<f32>,
    /// The ranges it moves: the buffer less the frozen ranges, in order.
    trained: Vec<Range<usize>>,
    t: i32,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
}

impl AdamW {
    /// For a buffer of `len` scalars; the `frozen` ranges are never moved.
    pub fn new(len: usize, frozen: &[Range<usize>], weight_decay: f64) -> Self {
        let mut cuts: Vec<Range<usize>> = frozen.to_vec();
        cuts.sort_by_key(|r| r.start);
        let (mut trained, mut at) = (Vec::new(), 0);
        for r in cuts {
            if r.start > at {
                trained.push(at..r.start);
            }
            at = at.max(r.end);
        }
        if at < len {
            trained.push(at..len);
        }
        AdamW { m: vec![0.0; len], v: vec![0.0; len], trained, t: 0, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay }
    }

    /// One step with the gradient scaled by `grad_scale` (the clipping factor).
    pub fn step(&mut self, params: &mut [f32], grads: &[f32], lr: f64, grad_scale: f64) {
        self.t += 1;
        let (b1, b2) = (self.beta1 as f32, self.beta2 as f32);
        let scale_m = (1.0 / (1.0 - self.beta1.powi(self.t))) as f32;
        let scale_v = (1.0 / (1.0 - self.beta2.powi(self.t))) as f32;
        let decay = (1.0 - lr * self.weight_decay) as f32;
        let (lr, eps, gs) = (lr as f32, self.eps as f32, grad_scale as f32);
        for r in &self.trained {
            params[r.clone()]
                .par_chunks_mut(CHUNK)
                .zip(grads[r.clone()].par_chunks(CHUNK))
                .zip(self.m[r.clone()].par_chunks_mut(CHUNK).zip(self.v[r.clone()].par_chunks_mut(CHUNK)))
                .for_each(|((p, g), (m, v))| {
                    for i in 0..p.len() {
                        let g = g[i] * gs;
                        m[i] = m[i] * b1 + g * (1.0 - b1);
                        v[i] = v[i] * b2 + g * g * (1.0 - b2);
                        let step = (m[i] * scale_m) / ((v[i] * scale_v).sqrt() + eps);
                        p[i] = p[i] * decay - step * lr;
                    }
                });
        }
    }
}

/// The L2 norm of a gradient buffer (summed in f64).
pub fn grad_norm(grads: &[f32]) -> f64 {
    grads.par_chunks(CHUNK).map(|c| c.iter().map(|&g| (g as f64) * (g as f64)).sum::<f64>()).sum::<f64>().sqrt()
}

/// ema = d ema + (1 - d) params.
pub fn ema_update(ema: &mut [f32], params: &[f32], d: f64) {
    let (d, e) = (d as f32, (1.0 - d) as f32);
    ema.par_chunks_mut(CHUNK).zip(params.par_chunks(CHUNK)).for_each(|(a, p)| {
        for (a, p) in a.iter_mut().zip(p) {
            *a = *a * d + *p * e;
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Var;
    use candle_nn::Optimizer;

    #[test]
    fn adamw_matches_candles() {
        let dev = Device::Cpu;
        let n = 3 * CHUNK + 17;
        let p0: Vec<f32> = (0..n).map(|i| ((i % 97) as f32 - 48.0) / 50.0).collect();
        let var = Var::from_slice(&p0, n, &dev).unwrap();
        let params = candle_nn::ParamsAdamW { lr: 1e-2, weight_decay: 0.1, ..Default::default() };
        let mut theirs = candle_nn::AdamW::new(vec![var.clone()], params).unwrap();
        let mut ours = AdamW::new(n, &[], 0.1);
        let mut p = p0.clone();
        for step in 0..5 {
            let g: Vec<f32> = (0..n).map(|i| (((i * (step + 3)) % 31) as f32 - 15.0) / 10.0).collect();
            let loss = (var.as_tensor() * Tensor::from_slice(&g, n, &dev).unwrap()).unwrap().sum_all().unwrap();
            theirs.step(&loss.backward().unwrap()).unwrap();
            ours.step(&mut p, &g, 1e-2, 1.0);
        }
        let want = var.as_tensor().to_vec1::<f32>().unwrap();
        let err = p.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
        assert!(err < 1e-6, "max difference {err}");
    }

    #[test]
    fn adamw_leaves_frozen_ranges_alone() {
        let mut p = vec![1f32; 10];
        let mut opt = AdamW::new(10, &[7..9, 2..4], 0.1);
        opt.step(&mut p, &[1.0; 10], 1e-2, 1.0);
        for (i, v) in p.iter().enumerate() {
            let frozen = (2..4).contains(&i) || (7..9).contains(&i);
            assert_eq!(*v == 1.0, frozen, "element {i}: {v}");
        }
    }

    #[test]
    fn layout_round_trips_through_tensors() {
        let mut l = ParamLayout::default();
        l.push("a.weight", &[3, 2]);
        l.push("a.bias", &[3]);
        let data: Vec<f32> = (0..9).map(|i| i as f32).collect();
        let t = l.tensors(&data).unwrap();
        assert_eq!(t["a.weight"].dims(), &[3, 2]);
        assert_eq!(l.buffer_from(&t, Path::new("x")).unwrap(), data);
        let mut wrong = t.clone();
        wrong.insert("a.bias".into(), Tensor::zeros(4, candle_core::DType::F32, &Device::Cpu).unwrap());
        let e = l.buffer_from(&wrong, Path::new("w.safetensors")).unwrap_err().to_string();
        assert!(e.contains("w.safetensors") && e.contains("a.bias") && e.contains("[3]"), "{e}");
        assert_eq!(grad_norm(&[3.0, 4.0]), 5.0);
    }
}
