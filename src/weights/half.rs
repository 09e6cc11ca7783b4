//! Half-precision storage of shipped weights: a safetensors file's F32 tensors rewritten as
//! F16, half the bytes. Loading widens them back to F32 ([`super::parse_safetensors`]),
//! so compute stays f32; trainers and their checkpoints keep writing F32.

use anyhow::{bail, Context, Result};
use candle_core::{DType, Tensor};
use std::collections::HashMap;
use std::path::Path;

/// Largest finite F16 value: an F32 weight beyond it would be stored as infinity.
const F16_MAX: f32 = 65504.0;

/// What converting one file did.
#[derive(Debug, Clone)]
pub struct HalfReport {
    pub tensors: usize,
    pub bytes_in: u64,
    pub bytes_out: u64,
    /// Largest |f16(w) - w| over all weights.
    pub max_abs_err: f32,
    /// Largest |f16(w) - w| / |w| over weights with |w| >= 1e-3 (below that F16 keeps
    /// fewer significant bits, and such weights hardly matter to the output).
    pub max_rel_err: f32,
}

/// Rewrites the F32 tensors of the safetensors file `input` as F16 into `output` (which may be
/// `input`); tensors already F16 are kept. A weight too large for F16, a non-finite weight or
/// a tensor of any other dtype is an error naming the file and the tensor.
pub fn write_half(input: &Path, output: &Path) -> Result<HalfReport> {
    let f = input.display();
    let bytes = std::fs::read(input).with_context(|| format!("{f}: cannot read weights"))?;
    let tensors = candle_core::safetensors::load_buffer(&bytes, &candle_core::Device::Cpu).map_err(|e| anyhow::anyhow!("{f}: not a valid safetensors file: {e}"))?;
    let mut half: HashMap<String, Tensor> = HashMap::new();
    let (mut max_abs_err, mut max_rel_err) = (0f32, 0f32);
    for (name, t) in tensors {
        let h = match t.dtype() {
            DType::F16 => t,
            DType::F32 => {
                let v: Vec<f32> = t.flatten_all()?.to_vec1()?;
                if let Some(w) = v.iter().find(|w| !w.is_finite() || w.abs() > F16_MAX) {
                    bail!("{f}: tensor {name:?}: value {w}: expected finite weights of magnitude at most {F16_MAX} (the F16 range)");
                }
                let h = t.to_dtype(DType::F16)?;
                let back: Vec<f32> = h.to_dtype(DType::F32)?.flatten_all()?.to_vec1()?;
                for (w, b) in v.iter().zip(&back) {
                    let e = (w - b).abs();
                    max_abs_err = max_abs_err.max(e);
                    if w.abs() >= 1e-3 {
                        max_rel_err = max_rel_err.max(e / w.abs());
                    }
                }
                h
            }
            other => bail!("{f}: tensor {name:?}: dtype {other:?}, expected F32 or F16"),
        };
        half.insert(name, h);
    }
    let n = half.len();
    super::save_tensors(&half, output)?;
    let bytes_out = std::fs::metadata(output).with_context(|| format!("{}: cannot read back", output.display()))?.len();
    Ok(HalfReport { tensors: n, bytes_in: bytes.len() as u64, bytes_out, max_abs_err, max_rel_err })
}
