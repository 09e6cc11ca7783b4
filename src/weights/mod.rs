//! Weight files: `NAME.safetensors` beside `NAME.json` (architecture, schedule, keypoint
//! names and how the weights were made). Loading checks every tensor against the network
//! that asks for it (name, shape, dtype, finite values).
//!
//! Generic file I/O only, and no network module is used here: a config is read and written
//! as whatever serde type the caller names. Each network's config type is defined beside
//! its network (`nn::detector::DetectorConfig`, `nn::score::LiftConfig`, ...), and so is
//! the check of a file of any kind against the network it names (`nn::check`).
//! [`TrainRecord`], the record of how a file was made, is common to every config. [`half`]
//! stores a file's tensors in half precision.

pub mod half;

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
    /// The runs this one continued (`--init`), oldest first, each as its own weights
    /// recorded it: with `command`, the whole chain that made the file.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub started_from: Vec<TrainRecord>,
}

impl TrainRecord {
    /// The chain a run continuing from the weights whose config is `json` carries: that
    /// file's earlier runs, then its own record (none when the file has no record).
    pub fn chain_of(json: &Path) -> Result<Vec<TrainRecord>> {
        let text = std::fs::read_to_string(json).with_context(|| format!("{}: cannot read", json.display()))?;
        let v: serde_json::Value = serde_json::from_str(&text).with_context(|| format!("{}: not JSON", json.display()))?;
        let Some(t) = v.get("training") else { return Ok(Vec::new()) };
        let mut rec: TrainRecord = serde_json::from_value(t.clone()).with_context(|| format!("{}: field training: not a training record", json.display()))?;
        let mut chain = std::mem::take(&mut rec.started_from);
        chain.push(rec);
        Ok(chain)
    }
}

/// `dir/name.json`, `dir/name.safetensors`.
pub fn paths(dir: &Path, name: &str) -> (PathBuf, PathBuf) {
    (dir.join(format!("{name}.json")), dir.join(format!("{name}.safetensors")))
}

pub fn read_config<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read weights config", path.display()))?;
    parse_config(&text, path)
}

/// Parses the text of a weights config; `path` names the file in errors.
pub fn parse_config<T: DeserializeOwned>(text: &str, path: &Path) -> Result<T> {
    serde_json::from_str(text).with_context(|| format!("{}: not a valid weights config", path.display()))
}

pub fn write_config<T: Serialize>(path: &Path, cfg: &T) -> Result<()> {
    let mut text = serde_json::to_string_pretty(cfg)?;
    text.push('\n');
    crate::util::write_atomic(path, text.as_bytes())
}

/// Loads tensors into an already-built VarMap, checking names, shapes and dtype.
pub fn load_into(varmap: &VarMap, path: &Path) -> Result<()> {
    let bytes = std::fs::read(path).with_context(|| format!("{}: cannot read weights", path.display()))?;
    load_buffer_into(varmap, &bytes, path)
}

/// The tensors of a safetensors buffer; `path` names the file in errors. F16 tensors (the
/// shipped weights are stored in half precision, see [`half`]) come back as F32:
/// compute is always f32.
pub fn parse_safetensors(bytes: &[u8], path: &Path) -> Result<HashMap<String, Tensor>> {
    let tensors = candle_core::safetensors::load_buffer(bytes, &Device::Cpu)
        .map_err(|e| anyhow::anyhow!("{}: not a valid safetensors file: {e}", path.display()))?;
    tensors
        .into_iter()
        .map(|(name, t)| {
            let t = if t.dtype() == DType::F16 { t.to_dtype(DType::F32).with_context(|| format!("{}: tensor {name:?}: cannot widen F16 to F32", path.display()))? } else { t };
            Ok((name, t))
        })
        .collect()
}

/// [`parse_safetensors`] on the file at `path`.
pub fn read_safetensors(path: &Path) -> Result<HashMap<String, Tensor>> {
    let bytes = std::fs::read(path).with_context(|| format!("{}: cannot read weights", path.display()))?;
    parse_safetensors(&bytes, path)
}

/// A loaded tensor must have the shape the architecture declares, dtype F32 (F16 on disk is
/// widened by [`parse_safetensors`]) and finite values.
fn check_tensor(f: &str, name: &str, t: &Tensor, want: &[usize]) -> Result<()> {
    if t.dims() != want {
        bail!("{f}: tensor {name:?}: shape {:?}, expected {want:?} from the config", t.dims());
    }
    if t.dtype() != DType::F32 {
        bail!("{f}: tensor {name:?}: dtype {:?}, expected F32 or F16", t.dtype());
    }
    if t.flatten_all()?.to_vec1::<f32>()?.iter().any(|v| !v.is_finite()) {
        bail!("{f}: tensor {name:?}: contains non-finite values");
    }
    Ok(())
}

/// [`load_into`] from the bytes of a safetensors file; `path` names the file in errors.
pub fn load_buffer_into(varmap: &VarMap, bytes: &[u8], path: &Path) -> Result<()> {
    let f = path.display().to_string();
    let loaded = parse_safetensors(bytes, path)?;
    let data = varmap.data().lock().expect("varmap lock");
    for (name, var) in data.iter() {
        let t = loaded
            .get(name)
            .with_context(|| format!("{f}: tensor {name:?} is missing; expected shape {:?} (does the .json config match?)", var.dims()))?;
        check_tensor(&f, name, t, var.dims())?;
        var.set(t)?;
    }
    if let Some(extra) = loaded.keys().find(|k| !data.contains_key(*k)) {
        bail!("{f}: tensor {extra:?} is not part of the architecture in the config");
    }
    Ok(())
}

/// The tensors of one file, handed to a network as it asks for them (checked as
/// [`load_buffer_into`] checks them), each request recorded.
struct CheckedTensors {
    file: String,
    tensors: HashMap<String, Tensor>,
    used: std::sync::Arc<std::sync::Mutex<Vec<(String, Tensor)>>>,
}

impl candle_nn::var_builder::SimpleBackend for CheckedTensors {
    fn get(&self, s: candle_core::Shape, name: &str, _: candle_nn::Init, _: DType, dev: &Device) -> candle_core::Result<Tensor> {
        let msg = |e: anyhow::Error| candle_core::Error::Msg(format!("{e:#}"));
        let t = self.tensors.get(name).ok_or_else(|| {
            candle_core::Error::Msg(format!("{}: tensor {name:?} is missing; expected shape {:?} (does the .json config match?)", self.file, s.dims()))
        })?;
        check_tensor(&self.file, name, t, s.dims()).map_err(msg)?;
        let t = t.to_device(dev)?;
        let mut used = self.used.lock().expect("tensor list lock");
        if !used.iter().any(|(n, _)| n == name) {
            used.push((name.to_string(), t.clone()));
        }
        Ok(t)
    }

    fn get_unchecked(&self, name: &str, _: DType, dev: &Device) -> candle_core::Result<Tensor> {
        let t = self.tensors.get(name).ok_or_else(|| candle_core::Error::Msg(format!("{}: tensor {name:?} is missing", self.file)))?;
        t.to_device(dev)
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.tensors.contains_key(name)
    }
}

/// [`build_from_buffer`] on the bytes of the safetensors file at `path`.
pub fn build_from_file<T>(path: &Path, device: &Device, make: impl FnOnce(candle_nn::VarBuilder) -> candle_core::Result<T>) -> Result<(T, VarMap)> {
    let bytes = std::fs::read(path).with_context(|| format!("{}: cannot read weights", path.display()))?;
    build_from_buffer(&bytes, path, device, make)
}

/// Builds a network (`make`) straight from the tensors of a safetensors buffer: every
/// tensor it asks for must be there with the shape it asks for, dtype F32 and finite values,
/// and the buffer may hold no other tensors. Nothing is initialised or allocated beyond the
/// buffer's own tensors, so a config that asks for a huge network fails at its first
/// tensor instead of allocating it. The VarMap holds the same tensors (for GPU uploads).
pub fn build_from_buffer<T>(bytes: &[u8], path: &Path, device: &Device, make: impl FnOnce(candle_nn::VarBuilder) -> candle_core::Result<T>) -> Result<(T, VarMap)> {
    let f = path.display().to_string();
    let tensors = parse_safetensors(bytes, path)?;
    let names: Vec<String> = tensors.keys().cloned().collect();
    let used = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let backend = CheckedTensors { file: f.clone(), tensors, used: used.clone() };
    let vb = candle_nn::VarBuilder::from_backend(Box::new(backend), DType::F32, device.clone());
    // The backend's messages already name the file and tensor.
    let net = make(vb).map_err(|e| anyhow::anyhow!("{e}"))?;
    let used = std::mem::take(&mut *used.lock().expect("tensor list lock"));
    if let Some(extra) = names.iter().find(|n| !used.iter().any(|(u, _)| u == *n)) {
        bail!("{f}: tensor {extra:?} is not part of the architecture in the config");
    }
    let varmap = VarMap::new();
    {
        let mut data = varmap.data().lock().expect("varmap lock");
        for (name, t) in used {
            data.insert(name, candle_core::Var::from_tensor(&t)?);
        }
    }
    Ok((net, varmap))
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
