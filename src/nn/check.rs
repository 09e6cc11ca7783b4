//! A weights file of any kind checked against the network its config's `kind` names
//! ([`check_weights`], in memory, the fuzz target's entry): the config must parse as that
//! network's file config and describe a buildable network, and the tensors must be that
//! network's. Here rather than in [`crate::weights`] because it knows every network; the
//! tensor checks themselves are the weight files' ([`build_from_buffer`]).

use super::angles::AngleConfig;
use super::detector::DetectorConfig;
use super::regress::RegressConfig;
use super::score::LiftConfig;
use super::segmenter::SegmenterConfig;
use crate::weights::{build_from_buffer, parse_config};
use anyhow::{bail, Context, Result};
use candle_core::Device;
use serde::Deserialize;
use std::path::Path;

/// A weights config of any kind, as its `kind` field names it.
#[derive(Debug, Clone)]
pub enum AnyConfig {
    Lift(LiftConfig),
    Angles(AngleConfig),
    Detector(DetectorConfig),
    Regress(RegressConfig),
    Segmenter(SegmenterConfig),
}

/// Largest width, point count, block count or group count a config may ask for: far above
/// any real network, and it keeps the size arithmetic of the constructors from overflowing.
pub const MAX_ARCH: usize = 1 << 16;

fn check_sizes(path: &Path, sizes: &[(&str, usize)]) -> Result<()> {
    for &(field, v) in sizes {
        if v > MAX_ARCH {
            bail!("{}: {field} = {v}: expected at most {MAX_ARCH}", path.display());
        }
    }
    Ok(())
}

fn check_point_names(path: &Path, names: &[Vec<String>], arch_points: usize) -> Result<()> {
    if names.len() != arch_points || names.iter().any(|n| n.is_empty()) {
        bail!("{}: points: {} entries, arch.points {arch_points}; expected one non-empty name list per model point", path.display(), names.len());
    }
    Ok(())
}

/// Checks a weights config (its text) against its tensors (the bytes of the safetensors
/// file), without touching disk: the config must parse as the kind it names, describe a
/// buildable network, and every tensor of that network must be in the buffer with the right
/// shape, dtype F32 and finite values, with no tensor left over. The paths name the files
/// in errors.
pub fn check_weights(config_text: &str, config_path: &Path, weights: &[u8], weights_path: &Path) -> Result<AnyConfig> {
    #[derive(Deserialize)]
    struct Kind {
        kind: String,
    }
    let p = config_path;
    let kind: Kind = parse_config(config_text, p)?;
    let dev = Device::Cpu;
    match kind.kind.as_str() {
        "lift" => {
            let cfg: LiftConfig = parse_config(config_text, p)?;
            let a = &cfg.arch;
            check_sizes(p, &[("arch.points", a.points), ("arch.hidden", a.hidden), ("arch.time_dim", a.time_dim), ("arch.blocks", a.blocks), ("arch.groups", a.groups)])?;
            check_point_names(p, &cfg.points, a.points)?;
            if a.groups == 0 || a.hidden % a.groups != 0 {
                bail!("{}: arch.groups = {}: expected a divisor of arch.hidden = {}", p.display(), a.groups, a.hidden);
            }
            build_from_buffer(weights, weights_path, &dev, |vb| super::score::ScoreNet::new(a, vb))?;
            Ok(AnyConfig::Lift(cfg))
        }
        "angles" => {
            let cfg: AngleConfig = parse_config(config_text, p)?;
            let a = &cfg.arch;
            check_sizes(p, &[("arch.points", a.points), ("arch.dof", a.dof), ("arch.hidden (layers)", a.hidden.len())])?;
            for (i, &h) in a.hidden.iter().enumerate() {
                check_sizes(p, &[(&format!("arch.hidden[{i}]"), h)])?;
            }
            check_point_names(p, &cfg.points, a.points)?;
            if cfg.joints.len() != a.dof {
                bail!("{}: joints: {} names, arch.dof {}; expected one name per joint", p.display(), cfg.joints.len(), a.dof);
            }
            build_from_buffer(weights, weights_path, &dev, |vb| super::angles::AngleNet::new(a, vb))?;
            Ok(AnyConfig::Angles(cfg))
        }
        "detector" => {
            let cfg: DetectorConfig = parse_config(config_text, p)?;
            let a = &cfg.arch;
            check_sizes(p, &[("arch.input", a.input), ("arch.stem", a.stem), ("arch.widths[0]", a.widths[0]), ("arch.widths[1]", a.widths[1]), ("arch.widths[2]", a.widths[2]), ("arch.keypoints", a.keypoints), ("arch.head", a.head)])?;
            a.check().with_context(|| p.display().to_string())?;
            check_point_names(p, &cfg.points, a.keypoints)?;
            build_from_buffer(weights, weights_path, &dev, |vb| super::detector::DetectorNet::new(a, vb))?;
            Ok(AnyConfig::Detector(cfg))
        }
        "regress" => {
            let cfg: RegressConfig = parse_config(config_text, p)?;
            let a = &cfg.arch;
            check_sizes(p, &[("arch.points", a.points), ("arch.hidden", a.hidden), ("arch.blocks", a.blocks)])?;
            check_point_names(p, &cfg.points, a.points)?;
            build_from_buffer(weights, weights_path, &dev, |vb| super::regress::RegressNet::new(a, vb))?;
            Ok(AnyConfig::Regress(cfg))
        }
        "segmenter" => {
            let cfg: SegmenterConfig = parse_config(config_text, p)?;
            let a = &cfg.arch;
            check_sizes(p, &[("arch.input", a.input), ("arch.stem", a.stem), ("arch.widths[0]", a.widths[0]), ("arch.widths[1]", a.widths[1]), ("arch.widths[2]", a.widths[2]), ("arch.head", a.head)])?;
            cfg.check(&p.display().to_string())?;
            match &cfg.convnet {
                Some(c) => {
                    let tensors = candle_core::safetensors::load_buffer(weights, &dev).with_context(|| format!("{}: not a safetensors file", weights_path.display()))?;
                    super::convnet::ConvNet::from_tensors(c.clone(), tensors, &weights_path.display().to_string())?;
                }
                None => {
                    build_from_buffer(weights, weights_path, &dev, |vb| super::detector::DetectorNet::new(a, vb))?;
                }
            }
            Ok(AnyConfig::Segmenter(cfg))
        }
        other => bail!("{}: kind {other:?}: expected \"lift\", \"angles\", \"detector\", \"regress\" or \"segmenter\"", p.display()),
    }
}
