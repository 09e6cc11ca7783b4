//! The score network: a GFPose-style MLP that predicts the noise epsilon added to the
//! (normalised) camera-frame 3D model points, conditioned on their NCCS 2D positions.
//!
//! input:   h = Linear(x) + Linear(temb) + Linear(cemb) -> GroupNorm -> SiLU -> Dropout
//! blocks:  h = h + sub(sub(h)), each sub of the same form as the input layer
//! output:  Linear(h) -> epsilon
//! temb = SiLU(Linear(sinusoid(999 t))), cemb = SiLU(Linear(cond)).

use super::layers::{time_embedding, GroupNorm1d};
use crate::diffusion::VpSchedule;
use crate::weights::TrainRecord;
use candle_core::{Module, Result, Tensor};
use candle_nn::{linear, linear_no_bias, Linear, VarBuilder};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ScoreNetConfig {
    /// Number of model points N (x and epsilon are 3N wide, the condition 3N).
    pub points: usize,
    pub hidden: usize,
    pub time_dim: usize,
    pub blocks: usize,
    pub groups: usize,
    pub dropout: f32,
}

impl ScoreNetConfig {
    /// The network of the paper (12.5 M parameters at 14 points).
    pub fn paper(points: usize) -> Self {
        ScoreNetConfig { points, hidden: 1024, time_dim: 512, blocks: 2, groups: 32, dropout: 0.25 }
    }
    /// Multiply-accumulates per sample per evaluation, for GFLOP/s figures.
    pub fn macs(&self) -> usize {
        let (n3, h, e) = (3 * self.points, self.hidden, self.time_dim);
        let subs = 1 + 2 * self.blocks;
        e * e + n3 * h + n3 * h + (subs - 1) * h * h + subs * (e * h + h * h) + h * n3
    }
}

/// The score network's file (`lift.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LiftConfig {
    pub kind: String,
    /// Names of each model point (own name first, then aliases).
    pub points: Vec<Vec<String>>,
    pub arch: ScoreNetConfig,
    /// Per-axis normalisation of camera-frame metres: x_n = (x - mean) / std.
    pub norm_mean: [f64; 3],
    pub norm_std: [f64; 3],
    pub schedule: VpSchedule,
    /// The 2D space of the condition (absent in older files: NCCS).
    #[serde(default)]
    pub cond: super::cond::CondSpace,
    pub training: TrainRecord,
}

impl LiftConfig {
    pub fn norm(&self) -> super::norm::PointNorm {
        super::norm::PointNorm { mean: self.norm_mean, std: self.norm_std }
    }
}

/// One sub-layer: Linear(h) + Linear(temb) + Linear(cemb), GroupNorm, SiLU, Dropout.
#[derive(Debug, Clone)]
struct SubLayer {
    lin_h: Linear,
    lin_t: Linear,
    lin_c: Linear,
    norm: GroupNorm1d,
}

impl SubLayer {
    fn new(in_dim: usize, cfg: &ScoreNetConfig, vb: VarBuilder) -> Result<Self> {
        Ok(SubLayer {
            lin_h: linear(in_dim, cfg.hidden, vb.pp("lin_h"))?,
            lin_t: linear_no_bias(cfg.time_dim, cfg.hidden, vb.pp("lin_t"))?,
            lin_c: linear_no_bias(cfg.hidden, cfg.hidden, vb.pp("lin_c"))?,
            norm: GroupNorm1d::new(cfg.groups, cfg.hidden, vb.pp("norm"))?,
        })
    }

    fn forward(&self, h: &Tensor, temb: &Tensor, cproj: &Tensor, dropout: f32, train: bool) -> Result<Tensor> {
        let y = (self.lin_h.forward(h)? + self.lin_t.forward(temb)?)?.broadcast_add(cproj)?;
        let y = self.norm.forward(&y)?.silu()?;
        if train && dropout > 0.0 {
            candle_nn::ops::dropout(&y, dropout)
        } else {
            Ok(y)
        }
    }
}

#[derive(Debug, Clone)]
pub struct ScoreNet {
    pub cfg: ScoreNetConfig,
    time_lin: Linear,
    cond_lin: Linear,
    subs: Vec<SubLayer>,
    out: Linear,
}

/// The condition's projection into every sub-layer, computed once per frame and reused at
/// every sampler step (the condition does not change between steps).
#[derive(Debug, Clone)]
pub struct CondCache {
    per_sub: Vec<Tensor>,
}

impl CondCache {
    /// Repeats each frame's rows `k` times (frames x candidates form one batch).
    pub fn repeat_rows(&self, k: usize) -> Result<CondCache> {
        let per_sub = self
            .per_sub
            .iter()
            .map(|t| {
                let (f, h) = t.dims2()?;
                t.unsqueeze(1)?.broadcast_as((f, k, h))?.reshape((f * k, h))
            })
            .collect::<Result<_>>()?;
        Ok(CondCache { per_sub })
    }
}

impl ScoreNet {
    pub fn new(cfg: &ScoreNetConfig, vb: VarBuilder) -> Result<Self> {
        let n3 = 3 * cfg.points;
        let mut subs = vec![SubLayer::new(n3, cfg, vb.pp("input"))?];
        for b in 0..cfg.blocks {
            for s in 0..2 {
                subs.push(SubLayer::new(cfg.hidden, cfg, vb.pp(format!("block{b}.sub{s}")))?);
            }
        }
        Ok(ScoreNet {
            cfg: cfg.clone(),
            time_lin: linear(cfg.time_dim, cfg.time_dim, vb.pp("time"))?,
            cond_lin: linear(super::cond::COND_PER_POINT * cfg.points, cfg.hidden, vb.pp("cond"))?,
            subs,
            out: linear(cfg.hidden, n3, vb.pp("out"))?,
        })
    }

    /// Projects the condition (B, 3N) once for all sub-layers.
    pub fn cond_cache(&self, cond: &Tensor) -> Result<CondCache> {
        let cemb = self.cond_lin.forward(cond)?.silu()?;
        let per_sub = self.subs.iter().map(|s| s.lin_c.forward(&cemb)).collect::<Result<_>>()?;
        Ok(CondCache { per_sub })
    }

    /// Predicted epsilon for x (B, 3N) at times t (B) given a condition cache of B rows.
    pub fn forward_cached(&self, x: &Tensor, t: &Tensor, cache: &CondCache, train: bool) -> Result<Tensor> {
        let temb = time_embedding(t, self.cfg.time_dim, x.device())?;
        let temb = self.time_lin.forward(&temb)?.silu()?;
        let p = self.cfg.dropout;
        let mut h = self.subs[0].forward(x, &temb, &cache.per_sub[0], p, train)?;
        for b in 0..self.cfg.blocks {
            let (s0, s1) = (1 + 2 * b, 2 + 2 * b);
            let y = self.subs[s0].forward(&h, &temb, &cache.per_sub[s0], p, train)?;
            let y = self.subs[s1].forward(&y, &temb, &cache.per_sub[s1], p, train)?;
            h = (h + y)?;
        }
        self.out.forward(&h)
    }

    pub fn forward(&self, x: &Tensor, t: &Tensor, cond: &Tensor, train: bool) -> Result<Tensor> {
        let cache = self.cond_cache(cond)?;
        self.forward_cached(x, t, &cache, train)
    }
}
