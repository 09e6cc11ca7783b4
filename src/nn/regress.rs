//! The regression baseline: the 2D-to-3D lifter of Martinez et al. (2017), a single answer
//! per frame where the diffusion model draws K candidates.
//!
//! input:   Linear(cond) -> BatchNorm -> ReLU -> Dropout
//! blocks:  h = h + sub(sub(h)), each sub of the same form
//! output:  Linear(h) -> normalised camera-frame 3D model points

use crate::weights::TrainRecord;
use candle_core::{ModuleT, Result, Tensor};
use candle_nn::{batch_norm, linear, BatchNorm, Linear, Module, VarBuilder};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RegressNetConfig {
    pub points: usize,
    pub hidden: usize,
    pub blocks: usize,
    pub dropout: f32,
}

impl RegressNetConfig {
    /// Martinez et al.: two residual blocks of 1024 units, dropout 0.5.
    pub fn martinez(points: usize) -> Self {
        RegressNetConfig { points, hidden: 1024, blocks: 2, dropout: 0.5 }
    }
}

/// The regression baseline's file (`regress.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegressConfig {
    pub kind: String,
    pub points: Vec<Vec<String>>,
    pub arch: RegressNetConfig,
    pub norm_mean: [f64; 3],
    pub norm_std: [f64; 3],
    #[serde(default)]
    pub cond: super::cond::CondSpace,
    pub training: TrainRecord,
}

impl RegressConfig {
    pub fn norm(&self) -> super::norm::PointNorm {
        super::norm::PointNorm { mean: self.norm_mean, std: self.norm_std }
    }
}

#[derive(Debug, Clone)]
struct Sub {
    lin: Linear,
    bn: BatchNorm,
}

impl Sub {
    fn new(i: usize, o: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Sub { lin: linear(i, o, vb.pp("lin"))?, bn: batch_norm(o, 1e-5, vb.pp("bn"))? })
    }
    fn forward(&self, x: &Tensor, dropout: f32, train: bool) -> Result<Tensor> {
        let y = self.bn.forward_t(&self.lin.forward(x)?, train)?.relu()?;
        if train && dropout > 0.0 {
            candle_nn::ops::dropout(&y, dropout)
        } else {
            Ok(y)
        }
    }
}

#[derive(Debug, Clone)]
pub struct RegressNet {
    pub cfg: RegressNetConfig,
    input: Sub,
    blocks: Vec<(Sub, Sub)>,
    out: Linear,
}

impl RegressNet {
    pub fn new(cfg: &RegressNetConfig, vb: VarBuilder) -> Result<Self> {
        let n3 = 3 * cfg.points;
        let input = Sub::new(n3, cfg.hidden, vb.pp("input"))?;
        let blocks = (0..cfg.blocks)
            .map(|b| Ok((Sub::new(cfg.hidden, cfg.hidden, vb.pp(format!("block{b}.a")))?, Sub::new(cfg.hidden, cfg.hidden, vb.pp(format!("block{b}.b")))?)))
            .collect::<Result<Vec<_>>>()?;
        Ok(RegressNet { cfg: cfg.clone(), input, blocks, out: linear(cfg.hidden, n3, vb.pp("out"))? })
    }

    /// cond (B, 3N) -> normalised points (B, 3N). `train` uses batch statistics and dropout.
    pub fn forward(&self, cond: &Tensor, train: bool) -> Result<Tensor> {
        let p = self.cfg.dropout;
        let mut h = self.input.forward(cond, p, train)?;
        for (a, b) in &self.blocks {
            let y = b.forward(&a.forward(&h, p, train)?, p, train)?;
            h = (h + y)?;
        }
        self.out.forward(&h)
    }
}
