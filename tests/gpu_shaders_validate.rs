//! Every file in shaders/ parses and validates with naga (after the same `//!include`
//! expansion the runtime does), is compiled into the binary, comments every binding, and
//! declares exactly the bindings of its bind-group layout in src/gpu/pipelines.rs.
//! Needs no GPU.

use naga::valid::{Capabilities, ValidationFlags, Validator};
use naga::AddressSpace;
use robokeygen::gpu::pipelines::{Family, Slot};
use robokeygen::gpu::shaders;
use std::path::Path;

fn parse(name: &str, text: &str) -> naga::Module {
    let src = shaders::expand_text(name, text).unwrap_or_else(|e| panic!("{e:#}"));
    let module = naga::front::wgsl::parse_str(&src).unwrap_or_else(|e| panic!("shaders/{name}: {}", e.emit_to_string_with_path(&src, name)));
    Validator::new(ValidationFlags::all(), Capabilities::empty())
        .validate(&module)
        .unwrap_or_else(|e| panic!("shaders/{name}: {}", e.emit_to_string_with_path(&src, name)));
    module
}

#[test]
fn every_shader_file_parses_and_validates() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().and_then(|e| e.to_str()) != Some("wgsl") {
            continue;
        }
        let name = path.file_name().unwrap().to_str().unwrap().to_string();
        let text = std::fs::read_to_string(&path).unwrap();
        let compiled = shaders::FILES.iter().find(|f| f.0 == name).unwrap_or_else(|| panic!("shaders/{name} is not in gpu::shaders::FILES"));
        assert_eq!(compiled.1, text, "shaders/{name}: the compiled-in text is stale (rebuild)");
        parse(&name, &text);
        for (i, line) in text.lines().enumerate() {
            if line.contains("@binding(") {
                assert!(line.contains("//"), "shaders/{name}:{}: binding without a layout comment", i + 1);
            }
        }
        n += 1;
    }
    assert_eq!(n, shaders::FILES.len(), "shaders/ and gpu::shaders::FILES list different files");
}

#[test]
fn shader_bindings_match_the_layouts() {
    for f in Family::ALL {
        let module = parse(f.shader(), &shaders::source(f.shader()).unwrap());
        let mut g0 = vec![None; f.slots().len()];
        let mut g1 = false;
        for (_, var) in module.global_variables.iter() {
            let Some(b) = &var.binding else { continue };
            let slot = match var.space {
                AddressSpace::Uniform => Slot::Uniform,
                AddressSpace::Storage { access } if access.contains(naga::StorageAccess::STORE) => Slot::ReadWrite,
                AddressSpace::Storage { .. } => Slot::Read,
                other => panic!("{}: binding {b:?} in {other:?}", f.shader()),
            };
            match b.group {
                0 => {
                    let i = b.binding as usize;
                    assert!(i < g0.len(), "{}: binding {i} is not in the layout ({} slots)", f.shader(), g0.len());
                    g0[i] = Some(slot);
                }
                1 => {
                    assert!(f.uses_step() && b.binding == 0 && slot == Slot::Uniform, "{}: unexpected group 1 binding", f.shader());
                    g1 = true;
                }
                g => panic!("{}: group {g}", f.shader()),
            }
        }
        for (i, (got, want)) in g0.iter().zip(f.slots()).enumerate() {
            assert_eq!(got.as_ref(), Some(want), "{}: binding {i}", f.shader());
        }
        assert_eq!(g1, f.uses_step(), "{}: step table binding", f.shader());
    }
}

#[test]
fn render_shader_has_its_entry_points() {
    let module = parse("render.wgsl", &shaders::source("render.wgsl").unwrap());
    let stages: Vec<(String, naga::ShaderStage)> = module.entry_points.iter().map(|e| (e.name.clone(), e.stage)).collect();
    for (name, stage) in [("vs_main", naga::ShaderStage::Vertex), ("vs_label", naga::ShaderStage::Vertex), ("fs_rgb", naga::ShaderStage::Fragment), ("fs_label", naga::ShaderStage::Fragment)] {
        assert!(stages.contains(&(name.to_string(), stage)), "render.wgsl: no {stage:?} entry point {name:?} in {stages:?}");
    }
}
