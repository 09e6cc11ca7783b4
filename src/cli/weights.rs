//! `weights half IN OUT`: a safetensors file's F32 tensors stored as F16 (shipped weights).

use anyhow::Result;
use std::path::PathBuf;

#[derive(clap::Subcommand, Debug)]
pub enum Weights {
    /// Write IN's F32 tensors as F16 into OUT (OUT may be IN): half the bytes; loading
    /// widens them back to F32. For shipped weights; trainers keep writing F32.
    Half(HalfArgs),
    /// Convert the part of a TF.js graph model that computes node --cut (pretrained image
    /// features, e.g. MoveNet: scripts/fetch-movenet.sh) into DIR/NAME.json + .safetensors.
    FromTfjs(FromTfjsArgs),
}

#[derive(clap::Args, Debug)]
pub struct FromTfjsArgs {
    /// The graph model's model.json (its weight shards beside it).
    pub model: PathBuf,
    /// The node whose value the converted network computes.
    #[arg(long)]
    pub cut: String,
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long)]
    pub name: String,
    /// Where the model came from (package and version), recorded in NAME.json.
    #[arg(long, default_value = "")]
    pub source: String,
}

#[derive(clap::Args, Debug)]
pub struct HalfArgs {
    /// A .safetensors file.
    pub input: PathBuf,
    /// Where the F16 copy goes.
    pub output: PathBuf,
}

pub fn run(w: Weights) -> Result<()> {
    match w {
        Weights::FromTfjs(a) => from_tfjs(a),
        Weights::Half(a) => {
            let r = robokeygen::weights::half::write_half(&a.input, &a.output)?;
            outln!(
                "{} -> {}: {} tensors, {} -> {} bytes, max abs rounding error {:.2e}, max rel {:.2e} (weights >= 1e-3)",
                a.input.display(),
                a.output.display(),
                r.tensors,
                r.bytes_in,
                r.bytes_out,
                r.max_abs_err,
                r.max_rel_err
            );
            Ok(())
        }
    }
}

fn from_tfjs(a: FromTfjsArgs) -> Result<()> {
    use robokeygen::import::tfjs;
    use robokeygen::nn::convnet;
    let g = tfjs::read_graph_model(&a.model)?;
    let source = serde_json::json!({"package": a.source, "file": a.model.file_name().map(|f| f.to_string_lossy().into_owned()), "cut": a.cut, "command": super::command_line()});
    let net = tfjs::convert(&g, &a.cut, source)?;
    let (json, st) = robokeygen::weights::paths(&a.out, &a.name);
    let f16_exact = net.weights.values().flatten().all(|&v| half::f16::from_f32(v).to_f32() == v);
    let dtype = if f16_exact { candle_core::DType::F16 } else { candle_core::DType::F32 };
    let mut tensors = std::collections::HashMap::new();
    for (k, v) in &net.weights {
        tensors.insert(k.clone(), candle_core::Tensor::from_slice(v, v.len(), &candle_core::Device::Cpu)?.to_dtype(dtype)?);
    }
    robokeygen::weights::save_tensors(&tensors, &st)?;
    robokeygen::weights::write_config(&json, &net.cfg)?;
    let params: usize = net.weights.values().map(Vec::len).sum();
    let convnet::InputSpec { height, width, .. } = net.cfg.input;
    outln!("{} -> {}: {} layers, {params} parameters ({dtype:?}), input {height}x{width}, output {} channels", a.model.display(), st.display(), net.cfg.layers.len(), net.out_channels());
    Ok(())
}
