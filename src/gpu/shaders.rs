//! The WGSL sources in `shaders/`, compiled into the binary, and the one preprocessing
//! step they need: `//!include NAME.wgsl` lines are replaced by that file's text (WGSL
//! has no includes; math.wgsl holds the functions several kernels share).

use anyhow::{bail, Result};

/// Every file in `shaders/`: (file name, text as written).
pub const FILES: &[(&str, &str)] = &[
    ("math.wgsl", include_str!("../../shaders/math.wgsl")),
    ("linear.wgsl", include_str!("../../shaders/linear.wgsl")),
    ("groupnorm.wgsl", include_str!("../../shaders/groupnorm.wgsl")),
    ("act.wgsl", include_str!("../../shaders/act.wgsl")),
    ("time_embed.wgsl", include_str!("../../shaders/time_embed.wgsl")),
    ("philox.wgsl", include_str!("../../shaders/philox.wgsl")),
    ("ddim.wgsl", include_str!("../../shaders/ddim.wgsl")),
    ("reduce.wgsl", include_str!("../../shaders/reduce.wgsl")),
    ("render.wgsl", include_str!("../../shaders/render.wgsl")),
    ("conv.wgsl", include_str!("../../shaders/conv.wgsl")),
    ("convnet.wgsl", include_str!("../../shaders/convnet.wgsl")),
];

const INCLUDE: &str = "//!include ";

fn raw(name: &str) -> Result<&'static str> {
    match FILES.iter().find(|(n, _)| *n == name) {
        Some((_, text)) => Ok(text),
        None => bail!("shader {name:?}: not one of the files compiled in ({:?})", FILES.iter().map(|f| f.0).collect::<Vec<_>>()),
    }
}

/// The text of `name` with its includes expanded (each file at most once, so that two
/// includes of the same file do not define its functions twice).
pub fn source(name: &str) -> Result<String> {
    let mut out = String::new();
    let mut seen = vec![name.to_string()];
    expand(name, &mut out, &mut seen)?;
    Ok(out)
}

/// Expands `text` (a WGSL file as written, e.g. read from disk) the same way.
pub fn expand_text(name: &str, text: &str) -> Result<String> {
    let mut out = String::new();
    let mut seen = vec![name.to_string()];
    expand_into(name, text, &mut out, &mut seen)?;
    Ok(out)
}

fn expand(name: &str, out: &mut String, seen: &mut Vec<String>) -> Result<()> {
    let text = raw(name)?;
    expand_into(name, text, out, seen)
}

fn expand_into(name: &str, text: &str, out: &mut String, seen: &mut Vec<String>) -> Result<()> {
    for (i, line) in text.lines().enumerate() {
        if let Some(inc) = line.trim().strip_prefix(INCLUDE) {
            let inc = inc.trim();
            if inc.is_empty() {
                bail!("shaders/{name}: line {}: `{INCLUDE}` names no file", i + 1);
            }
            if !seen.iter().any(|s| s == inc) {
                seen.push(inc.to_string());
                expand(inc, out, seen).map_err(|e| anyhow::anyhow!("shaders/{name}: line {}: {e}", i + 1))?;
            }
        } else {
            out.push_str(line);
            out.push('\n');
        }
    }
    Ok(())
}
