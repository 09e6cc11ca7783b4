//! `weights half IN OUT`: a safetensors file's F32 tensors stored as F16 (shipped weights).

use anyhow::Result;
use std::path::PathBuf;

#[derive(clap::Subcommand, Debug)]
pub enum Weights {
    /// Write IN's F32 tensors as F16 into OUT (OUT may be IN): half the bytes; loading
    /// widens them back to F32. For shipped weights; trainers keep writing F32.
    Half(HalfArgs),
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
        Weights::Half(a) => {
            let r = robokeygen::nn::half::write_half(&a.input, &a.output)?;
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
