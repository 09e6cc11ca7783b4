//! Every file in shaders/ is compiled into the binary as written, and every compiled-in
//! shader validates with naga, comments every binding, declares exactly the bindings of its
//! layout and has its entry points (robokeygen::gpu::selftest::shaders, which `robokeygen
//! selftest gpu` runs too). Needs no GPU.

use robokeygen::gpu::selftest::shaders as checks;
use robokeygen::gpu::shaders;
use std::path::Path;

#[test]
fn every_shader_file_is_compiled_in_and_validates() {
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
        n += 1;
    }
    assert_eq!(n, shaders::FILES.len(), "shaders/ and gpu::shaders::FILES list different files");
    let c = checks::validate_all();
    // one case per file and one per binding line: nothing was left out
    let bindings: usize = shaders::FILES.iter().map(|f| f.1.lines().filter(|l| l.contains("@binding(")).count()).sum();
    assert_eq!(c.cases, n + bindings, "{}", c.line());
    c.assert_passed();
}

#[test]
fn shader_bindings_match_the_layouts() {
    checks::layouts().assert_passed();
}

#[test]
fn render_and_conv_shaders_have_their_entry_points() {
    checks::entry_points().assert_passed();
}

#[test]
fn a_broken_shader_fails_validation_with_its_line() {
    let e = checks::parse("broken.wgsl", "fn f() -> f32 {\n    return 1.0 +;\n}\n").unwrap_err().to_string();
    assert!(e.contains("broken.wgsl") && e.contains(":2:"), "{e}");
}
