//! Every WGSL file compiled into the binary parses and validates with naga (after the
//! `//!include` expansion the runtime does), comments every binding, declares exactly the
//! bindings of its bind-group layout, and has the entry points the code asks for. Needs no
//! GPU.

use super::Check;
use crate::gpu::detector::SLOTS;
use crate::gpu::pipelines::{Family, Slot};
use crate::gpu::shaders;
use anyhow::{anyhow, bail, Result};
use naga::valid::{Capabilities, ValidationFlags, Validator};
use naga::AddressSpace;

pub fn all() -> Result<Vec<Check>> {
    Ok(vec![validate_all(), layouts(), entry_points()])
}

/// The expanded text of shaders/`name` (or of `text`, a file as written) as a validated
/// naga module; errors carry naga's own report with the line.
pub fn parse(name: &str, text: &str) -> Result<naga::Module> {
    let src = shaders::expand_text(name, text)?;
    let module = naga::front::wgsl::parse_str(&src).map_err(|e| anyhow!("shaders/{name}: {}", e.emit_to_string_with_path(&src, name)))?;
    Validator::new(ValidationFlags::all(), Capabilities::empty())
        .validate(&module)
        .map_err(|e| anyhow!("shaders/{name}: {}", e.emit_to_string_with_path(&src, name)))?;
    Ok(module)
}

/// Each compiled-in file validates, and each binding line has a layout comment.
pub fn validate_all() -> Check {
    let mut c = Check::new("shaders validate (naga)");
    for (name, text) in shaders::FILES {
        let r = parse(name, text);
        c.require(*name, r.is_ok(), || format!("{:#}", r.err().expect("checked")));
        for (i, line) in text.lines().enumerate() {
            if line.contains("@binding(") {
                c.require(format!("{name}:{}", i + 1), line.contains("//"), || "binding without a layout comment".into());
            }
        }
    }
    c
}

fn slot_of(space: AddressSpace) -> Option<Slot> {
    match space {
        AddressSpace::Uniform => Some(Slot::Uniform),
        AddressSpace::Storage { access } if access.contains(naga::StorageAccess::STORE) => Some(Slot::ReadWrite),
        AddressSpace::Storage { .. } => Some(Slot::Read),
        _ => None,
    }
}

/// The group-0 slots `module` declares (None where a slot is not declared) and whether it
/// declares the step table (group 1, binding 0, uniform); any other binding is an error.
fn bindings(name: &str, module: &naga::Module, slots: usize) -> Result<(Vec<Option<Slot>>, bool)> {
    let mut g0 = vec![None; slots];
    let mut g1 = false;
    for (_, var) in module.global_variables.iter() {
        let Some(b) = &var.binding else { continue };
        let slot = slot_of(var.space).ok_or_else(|| anyhow!("{name}: binding {b:?} in {:?}", var.space))?;
        match b.group {
            0 if (b.binding as usize) < slots => g0[b.binding as usize] = Some(slot),
            0 => bail!("{name}: binding {} is not in the layout ({slots} slots)", b.binding),
            1 if b.binding == 0 && slot == Slot::Uniform => g1 = true,
            g => bail!("{name}: unexpected binding {} in group {g}", b.binding),
        }
    }
    Ok((g0, g1))
}

/// Every pipeline family's shader declares exactly its layout's slots (and the step table
/// where the family uses one), and conv.wgsl the detector's six.
pub fn layouts() -> Check {
    let mut c = Check::new("shader bindings match the layouts");
    for f in Family::ALL {
        let r = shaders::source(f.shader()).and_then(|src| parse(f.shader(), &src)).and_then(|m| bindings(f.shader(), &m, f.slots().len()));
        match r {
            Ok((g0, g1)) => {
                for (i, (got, want)) in g0.iter().zip(f.slots()).enumerate() {
                    c.require(format!("{:?} ({}) binding {i}", f, f.shader()), got.as_ref() == Some(want), || format!("declared {got:?}, layout {want:?}"));
                }
                c.require(format!("{:?} ({}) step table", f, f.shader()), g1 == f.uses_step(), || format!("declared {g1}, layout {}", f.uses_step()));
            }
            Err(e) => c.require(format!("{f:?}"), false, || format!("{e:#}")),
        }
    }
    let r = shaders::source("conv.wgsl").and_then(|src| parse("conv.wgsl", &src)).and_then(|m| bindings("conv.wgsl", &m, SLOTS.len()));
    match r {
        Ok((g0, g1)) => {
            for (i, (got, want)) in g0.iter().zip(SLOTS.iter()).enumerate() {
                c.require(format!("conv.wgsl binding {i}"), got.as_ref() == Some(want), || format!("declared {got:?}, layout {want:?}"));
            }
            c.require("conv.wgsl step table", !g1, || "declares a step table the detector does not bind".into());
        }
        Err(e) => c.require("conv.wgsl", false, || format!("{e:#}")),
    }
    c
}

/// The entry points the renderer and the detector look up by name.
pub fn entry_points() -> Check {
    let mut c = Check::new("shader entry points");
    let wanted: [(&str, &[(&str, naga::ShaderStage)]); 2] = [
        ("render.wgsl", &[("vs_main", naga::ShaderStage::Vertex), ("vs_label", naga::ShaderStage::Vertex), ("fs_rgb", naga::ShaderStage::Fragment), ("fs_label", naga::ShaderStage::Fragment)]),
        ("conv.wgsl", &[("conv2d", naga::ShaderStage::Compute), ("upsample2_add", naga::ShaderStage::Compute), ("heat_decode", naga::ShaderStage::Compute)]),
    ];
    for (file, entries) in wanted {
        match shaders::source(file).and_then(|src| parse(file, &src)) {
            Ok(m) => {
                let stages: Vec<(String, naga::ShaderStage)> = m.entry_points.iter().map(|e| (e.name.clone(), e.stage)).collect();
                for &(name, stage) in entries {
                    c.require(format!("{file} {name}"), stages.contains(&(name.to_string(), stage)), || format!("no {stage:?} entry point {name:?} in {stages:?}"));
                }
            }
            Err(e) => c.require(file, false, || format!("{e:#}")),
        }
    }
    c
}
