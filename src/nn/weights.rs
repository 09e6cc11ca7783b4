//! Weight files: `NAME.safetensors` beside `NAME.json` (architecture, schedule, keypoint
//! names and how the weights were made). Loading checks every tensor against the config.

use super::angles::AngleNetConfig;
use super::score::ScoreNetConfig;
use crate::diffusion::VpSchedule;
use anyhow::{bail, Context, Result};
use candle_core::{DType, Device, Tensor};
use candle_nn::VarMap;
use serde::{de::DeserializeOwned, Deserialize, Serialize};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// How a weight file was made, so that anyone can make it again.
#[derive(Debug, Clone, Serialize, Deserialize, Default)]
pub struct TrainRecord {
    pub command: String,
    pub seed: u64,
    pub steps: usize,
    pub batch: usize,
    pub wall_s: f64,
    pub final_loss: f64,
    /// Free-form summary of the log (loss at a few points).
    pub log_summary: Vec<String>,
}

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

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AngleConfig {
    pub kind: String,
    pub points: Vec<Vec<String>>,
    pub joints: Vec<String>,
    pub arch: AngleNetConfig,
    pub training: TrainRecord,
}

/// The keypoint detector's file (`detector.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectorConfig {
    pub kind: String,
    /// Names of each heatmap's model point (own name first, then aliases).
    pub points: Vec<Vec<String>>,
    pub arch: super::detector::DetectorNetConfig,
    /// Prior channel Gaussian sigma, input pixels.
    pub prior_sigma: f64,
    /// Training target sigma, heatmap pixels.
    pub heat_sigma: f64,
    pub training: TrainRecord,
}

/// The regression baseline's file (`regress.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegressConfig {
    pub kind: String,
    pub points: Vec<Vec<String>>,
    pub arch: super::regress::RegressNetConfig,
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

impl LiftConfig {
    pub fn norm(&self) -> super::norm::PointNorm {
        super::norm::PointNorm { mean: self.norm_mean, std: self.norm_std }
    }
}

/// `dir/name.json`, `dir/name.safetensors`.
pub fn paths(dir: &Path, name: &str) -> (PathBuf, PathBuf) {
    (dir.join(format!("{name}.json")), dir.join(format!("{name}.safetensors")))
}

pub fn read_config<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read weights config", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: not a valid weights config", path.display()))
}

pub fn write_config<T: Serialize>(path: &Path, cfg: &T) -> Result<()> {
    let mut text = serde_json::to_string_pretty(cfg)?;
    text.push('\n');
    crate::util::write_atomic(path, text.as_bytes())
}

/// Loads tensors into an already-built VarMap, checking names, shapes and dtype.
pub fn load_into(varmap: &VarMap, path: &Path) -> Result<()> {
    let f = path.display();
    let bytes = std::fs::read(path).with_context(|| format!("{f}: cannot read weights"))?;
    let loaded = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)
        .map_err(|e| anyhow::anyhow!("{f}: not a valid safetensors file: {e}"))?;
    let data = varmap.data().lock().expect("varmap lock");
    for (name, var) in data.iter() {
        let t = loaded
            .get(name)
            .with_context(|| format!("{f}: tensor {name:?} is missing; expected shape {:?} (does the .json config match?)", var.dims()))?;
        if t.dims() != var.dims() {
            bail!("{f}: tensor {name:?}: shape {:?}, expected {:?} from the config", t.dims(), var.dims());
        }
        if t.dtype() != DType::F32 {
            bail!("{f}: tensor {name:?}: dtype {:?}, expected F32", t.dtype());
        }
        if t.flatten_all()?.to_vec1::<f32>()?.iter().any(|v| !v.is_finite()) {
            bail!("{f}: tensor {name:?}: contains non-finite values");
        }
        var.set(t)?;
    }
    if let Some(extra) = loaded.keys().find(|k| !data.contains_key(*k)) {
        bail!("{f}: tensor {extra:?} is not part of the architecture in the config");
    }
    Ok(())
}

/// Saves tensors atomically.
pub fn save_tensors(tensors: &HashMap<String, Tensor>, path: &Path) -> Result<()> {
    let tmp = path.with_extension(format!("safetensors.{}.tmp", std::process::id()));
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d)?;
    }
    candle_core::safetensors::save(tensors, &tmp).with_context(|| format!("{}: cannot write", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("{}: cannot rename into place", path.display()))?;
    Ok(())
}

/// A VarBuilder over detached copies of the VarMap's tensors: a network built from it for
/// inference records no autograd graph (which would keep every intermediate of a sampler
/// run alive, and overflow the stack when dropped after many steps).
pub fn inference_vb(varmap: &VarMap, device: &Device) -> candle_nn::VarBuilder<'static> {
    let t: HashMap<String, Tensor> = varmap.data().lock().expect("varmap lock").iter().map(|(k, v)| (k.clone(), v.as_tensor().detach())).collect();
    candle_nn::VarBuilder::from_tensors(t, DType::F32, device)
}

pub fn varmap_tensors(varmap: &VarMap) -> HashMap<String, Tensor> {
    varmap.data().lock().expect("varmap lock").iter().map(|(k, v)| (k.clone(), v.as_tensor().clone())).collect()
}
