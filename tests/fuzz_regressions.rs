//! Inputs that the fuzz targets in `fuzz/` found (each fed to the same public function as
//! its target), plus a check that the committed seeds reach the success path, so that the
//! fuzzers start from valid files.

use robokeygen::nn::check::check_weights;
use std::path::{Path, PathBuf};

fn fuzz_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fuzz")
}

fn err_of<T: std::fmt::Debug>(r: anyhow::Result<T>) -> String {
    format!("{:#}", r.expect_err("expected an error"))
}

/// The weights target's input layout: u16 LE config length, config text, safetensors bytes.
fn split_weights(data: &[u8]) -> (&str, &[u8]) {
    let n = (u16::from_le_bytes([data[0], data[1]]) as usize).min(data.len() - 2);
    (std::str::from_utf8(&data[2..2 + n]).unwrap(), &data[2 + n..])
}

// ---------------------------------------------------------------------------------------
// Seeds.

/// Writes the weights seeds: each network kind at a tiny size, with the Panda's point and
/// joint names from `weights/panda/*.json`. Run once by hand:
/// `cargo test --release --test fuzz_regressions -- --ignored write_weight_seeds`.
#[test]
#[ignore]
fn write_weight_seeds() {
    use candle_core::{DType, Device};
    use candle_nn::{VarBuilder, VarMap};
    use robokeygen::nn::angles::AngleConfig;
    use robokeygen::nn::detector::DetectorConfig;
    use robokeygen::nn::regress::RegressConfig;
    use robokeygen::nn::score::LiftConfig;
    use robokeygen::weights::*;
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let out = fuzz_dir().join("seeds/weights");
    std::fs::create_dir_all(&out).unwrap();
    let save = |name: &str, cfg: String, vm: &VarMap| {
        let tmp = std::env::temp_dir().join(format!("robokeygen-seed-{}-{name}.safetensors", std::process::id()));
        save_tensors(&varmap_tensors(vm), &tmp).unwrap();
        let st = std::fs::read(&tmp).unwrap();
        let mut data = (cfg.len() as u16).to_le_bytes().to_vec();
        data.extend(cfg.as_bytes());
        data.extend(st);
        std::fs::write(out.join(name), data).unwrap();
    };
    let dev = Device::Cpu;
    let mut lift: LiftConfig = read_config(&root.join("weights/panda/lift.json")).unwrap();
    lift.arch.hidden = 4;
    lift.arch.time_dim = 4;
    lift.arch.blocks = 1;
    lift.arch.groups = 2;
    lift.training = Default::default();
    let vm = VarMap::new();
    robokeygen::nn::score::ScoreNet::new(&lift.arch, VarBuilder::from_varmap(&vm, DType::F32, &dev)).unwrap();
    save("lift", serde_json::to_string(&lift).unwrap(), &vm);

    let mut ang: AngleConfig = read_config(&root.join("weights/panda/angles.json")).unwrap();
    ang.arch.hidden = vec![3];
    ang.training = Default::default();
    let vm = VarMap::new();
    robokeygen::nn::angles::AngleNet::new(&ang.arch, VarBuilder::from_varmap(&vm, DType::F32, &dev)).unwrap();
    save("angles", serde_json::to_string(&ang).unwrap(), &vm);

    let mut det: DetectorConfig = read_config(&root.join("weights/panda-compact/detector.json")).unwrap();
    det.arch.input = 16;
    det.arch.stem = 2;
    det.arch.widths = [2, 2, 2];
    det.arch.head = 2;
    det.training = Default::default();
    let vm = VarMap::new();
    robokeygen::nn::detector::DetectorNet::new(&det.arch, VarBuilder::from_varmap(&vm, DType::F32, &dev)).unwrap();
    save("detector", serde_json::to_string(&det).unwrap(), &vm);

    let reg = RegressConfig {
        kind: "regress".into(),
        points: lift.points.clone(),
        arch: robokeygen::nn::regress::RegressNetConfig { points: lift.arch.points, hidden: 4, blocks: 1, dropout: 0.5 },
        norm_mean: lift.norm_mean,
        norm_std: lift.norm_std,
        cond: Default::default(),
        training: Default::default(),
    };
    let vm = VarMap::new();
    robokeygen::nn::regress::RegressNet::new(&reg.arch, VarBuilder::from_varmap(&vm, DType::F32, &dev)).unwrap();
    save("regress", serde_json::to_string(&reg).unwrap(), &vm);
}

#[test]
fn weight_seeds_are_valid() {
    for (name, kind) in [("lift", "Lift"), ("angles", "Angles"), ("detector", "Detector"), ("regress", "Regress")] {
        let data = std::fs::read(fuzz_dir().join("seeds/weights").join(name)).unwrap();
        let (cfg, st) = split_weights(&data);
        let got = check_weights(cfg, Path::new("seed.json"), st, Path::new("seed.safetensors")).unwrap();
        assert!(format!("{got:?}").starts_with(kind), "{name}: {got:?}");
    }
}

/// The seeds of one target, each without its leading format byte when `strip` (and the byte).
fn seeds(target: &str) -> Vec<(String, Vec<u8>)> {
    let mut out: Vec<(String, Vec<u8>)> = std::fs::read_dir(fuzz_dir().join("seeds").join(target))
        .unwrap()
        .map(|e| {
            let p = e.unwrap().path();
            (p.file_name().unwrap().to_string_lossy().into_owned(), std::fs::read(&p).unwrap())
        })
        .collect();
    out.sort();
    assert!(!out.is_empty(), "no seeds for {target}");
    out
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("robokeygen-fuzzreg-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn camera_keypoint_dream_seeds_are_valid() {
    use robokeygen::data::dream::{read_camera_settings, read_frame, LengthUnit};
    for (name, data) in seeds("camera_file") {
        let p = if data[0] % 2 == 0 { "seed.yaml" } else { "seed.json" };
        robokeygen::camera_file::parse_camera_file(std::str::from_utf8(&data[1..]).unwrap(), Path::new(p)).unwrap_or_else(|e| panic!("{name}: {e:#}"));
    }
    let dir = temp_dir("seeds");
    for (name, data) in seeds("keypoints") {
        let text = std::str::from_utf8(&data[1..]).unwrap();
        if data[0] % 2 == 0 {
            assert_eq!(robokeygen::data::keypoints2d::parse_keypoint_lines(text, Path::new("k.jsonl")).unwrap().len(), 2, "{name}");
        } else {
            let p = dir.join("preds.jsonl");
            std::fs::write(&p, text).unwrap();
            assert_eq!(robokeygen::data::preds::read_predictions(&p).unwrap().len(), 2, "{name}");
        }
    }
    for (name, data) in seeds("dream") {
        let p = dir.join(if data[0] % 3 == 2 { "_camera_settings.json" } else { "000000.json" });
        std::fs::write(&p, &data[1..]).unwrap();
        match data[0] % 3 {
            0 => assert!(!read_frame(&p, LengthUnit::M).unwrap().keypoints.is_empty(), "{name}"),
            1 => assert!(!read_frame(&p, LengthUnit::Cm).unwrap().keypoints.is_empty(), "{name}"),
            _ => assert!(read_camera_settings(&p).unwrap().fx > 0.0, "{name}"),
        }
    }
}

#[test]
fn image_and_mesh_seeds_are_valid() {
    for (name, data) in seeds("image") {
        let img = robokeygen::util::decode_rgb(&data, Path::new(&name)).unwrap_or_else(|e| panic!("{e:#}"));
        assert!(img.width() > 0, "{name}");
    }
    let dir = temp_dir("mesh");
    for (name, data) in seeds("mesh") {
        let ext = ["stl", "obj", "dae"][data[0] as usize % 3];
        let m = robokeygen::render::geometry::mesh_from_bytes(&data[1..], &dir.join(format!("m.{ext}"))).unwrap_or_else(|e| panic!("{name}: {e:#}"));
        assert!(m.triangles() >= 1, "{name}");
    }
}

/// The URDF target's folder: its fixed `robot.json` and meshes (see fuzz/fuzz_targets/urdf.rs).
fn urdf_fixture(name: &str) -> (PathBuf, robokeygen::robot::PackageMap) {
    let dir = temp_dir(name);
    let target = std::fs::read_to_string(fuzz_dir().join("fuzz_targets/urdf.rs")).unwrap();
    let konst = |k: &str| -> String {
        let start = target.find(&format!("const {k}: &str = ")).unwrap();
        let rest = &target[start..];
        let (open, close) = if rest.contains(&format!("const {k}: &str = r#\"")) { ("r#\"", "\"#;") } else { ("\"", "\";") };
        let a = rest.find(open).unwrap() + open.len();
        let b = a + rest[a..].find(close).unwrap();
        rest[a..b].replace("\\n", "\n")
    };
    std::fs::write(dir.join("robot.json"), konst("ROBOT_JSON")).unwrap();
    std::fs::write(dir.join("m.stl"), konst("STL")).unwrap();
    std::fs::write(dir.join("m.obj"), konst("OBJ")).unwrap();
    std::fs::copy(fuzz_dir().join("fixtures/m.dae"), dir.join("m.dae")).unwrap();
    let mut packages = robokeygen::robot::PackageMap::default();
    packages.add("pkg", dir.clone());
    (dir, packages)
}

/// Loads `urdf` as the URDF target does: the robot, then its geometry.
fn load_urdf(name: &str, urdf: &[u8]) -> anyhow::Result<(robokeygen::robot::RobotModel, PathBuf)> {
    let (dir, packages) = urdf_fixture(name);
    std::fs::write(dir.join("robot.urdf"), urdf).unwrap();
    let robot = robokeygen::robot::RobotModel::load(&dir, &packages)?;
    robokeygen::render::geometry::RobotGeometry::load(&robot)?;
    Ok((robot, dir))
}

#[test]
fn urdf_seeds_are_valid() {
    for (name, data) in seeds("urdf") {
        let (robot, _) = load_urdf(&format!("seed-{name}"), &data).unwrap_or_else(|e| panic!("{name}: {e:#}"));
        assert!(robot.dof() <= 3, "{name}");
    }
}

// ---------------------------------------------------------------------------------------
// Errors the loaders must give (the issue names these inputs).

const TWO_LINKS: &str = r#"<robot name="r"><link name="base"/><link name="arm"/>
<joint name="j" type="fixed"><parent link="base"/><child link="arm"/></joint>"#;

#[test]
fn urdf_cycle_missing_link_and_missing_mesh_are_errors() {
    let cycle = r#"<robot name="r"><link name="base"/><link name="arm"/><link name="c"/>
<joint name="j0" type="fixed"><parent link="base"/><child link="x"/></joint></robot>"#;
    let e = err_of(load_urdf("missing-link", cycle.as_bytes()));
    assert!(e.contains("robot.urdf") && e.contains("j0") && e.contains("\"x\""), "{e}");
    let cycle = r#"<robot name="r"><link name="base"/><link name="arm"/><link name="c"/>
<joint name="j0" type="fixed"><parent link="base"/><child link="arm"/></joint>
<joint name="j1" type="fixed"><parent link="c"/><child link="c"/></joint></robot>"#;
    let e = err_of(load_urdf("self-cycle", cycle.as_bytes()));
    assert!(e.contains("robot.urdf") && e.contains("cycle"), "{e}");
    let cycle = r#"<robot name="r"><link name="base"/><link name="arm"/><link name="c"/><link name="d"/>
<joint name="j0" type="fixed"><parent link="base"/><child link="arm"/></joint>
<joint name="j1" type="fixed"><parent link="c"/><child link="d"/></joint>
<joint name="j2" type="fixed"><parent link="d"/><child link="c"/></joint></robot>"#;
    let e = err_of(load_urdf("cycle", cycle.as_bytes()));
    assert!(e.contains("robot.urdf") && e.contains("cycle"), "{e}");
    let mesh = format!("{}<link name=\"m\"><visual><geometry><mesh filename=\"nope.stl\"/></geometry></visual></link>\n<joint name=\"k\" type=\"fixed\"><parent link=\"arm\"/><child link=\"m\"/></joint></robot>", TWO_LINKS);
    let e = err_of(load_urdf("no-mesh", mesh.as_bytes()));
    assert!(e.contains("robot.urdf") && e.contains("nope.stl") && e.contains("does not exist"), "{e}");
}

/// The angles seed with its config or tensors changed.
fn angles_seed() -> (String, Vec<u8>) {
    let data = std::fs::read(fuzz_dir().join("seeds/weights/angles")).unwrap();
    let (cfg, st) = split_weights(&data);
    (cfg.to_string(), st.to_vec())
}

#[test]
fn weights_wrong_shape_or_dtype_name_the_tensor() {
    let (cfg, st) = angles_seed();
    let wider = cfg.replace("\"hidden\":[3]", "\"hidden\":[5]");
    assert_ne!(wider, cfg);
    let e = err_of(check_weights(&wider, Path::new("a.json"), &st, Path::new("a.safetensors")));
    assert!(e.contains("a.safetensors") && e.contains("fc0.weight") && e.contains("[3, 51]") && e.contains("[5, 51]"), "{e}");

    let mut tensors = candle_core::safetensors::load_buffer(&st, &candle_core::Device::Cpu).unwrap();
    let t = tensors["fc0.bias"].to_dtype(candle_core::DType::F64).unwrap();
    tensors.insert("fc0.bias".into(), t);
    let p = temp_dir("dtype").join("a.safetensors");
    candle_core::safetensors::save(&tensors, &p).unwrap();
    let e = err_of(check_weights(&cfg, Path::new("a.json"), &std::fs::read(&p).unwrap(), Path::new("a.safetensors")));
    assert!(e.contains("a.safetensors") && e.contains("fc0.bias") && e.contains("F64") && e.contains("F32"), "{e}");

    // A config asking for a huge network fails at its first tensor, allocating nothing.
    let huge = cfg.replace("\"hidden\":[3]", "\"hidden\":[65536,65536,65536]");
    let e = err_of(check_weights(&huge, Path::new("a.json"), &st, Path::new("a.safetensors")));
    assert!(e.contains("a.safetensors") && e.contains("fc0.weight") && e.contains("[65536, 51]"), "{e}");
    let e = err_of(check_weights(&cfg, Path::new("a.json"), b"not safetensors", Path::new("a.safetensors")));
    assert!(e.contains("a.safetensors") && e.contains("not a valid safetensors"), "{e}");
}

// ---------------------------------------------------------------------------------------
// Found by the fuzzers.

/// Mesh inputs (the mesh target's layout: a format byte, then the file) on which
/// mesh-loader 0.1.13 panics (an accessor count past its array, indexes past a list, a
/// missing map key, `todo!()`); the loader turns the panic into an error naming the file.
#[test]
fn mesh_loader_panics_are_errors_naming_the_file() {
    let dir = temp_dir("mesh-panics");
    for name in ["accessor-count", "index-empty", "index-past", "missing-key", "unimplemented"] {
        let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(format!("tests/fuzz_regressions/mesh-dae-{name}.input"));
        let data = std::fs::read(&p).unwrap();
        let ext = ["stl", "obj", "dae"][data[0] as usize % 3];
        let mesh = dir.join(format!("fuzz-mesh.{ext}"));
        let e = err_of(robokeygen::render::geometry::mesh_from_bytes(&data[1..], &mesh));
        assert!(e.contains("fuzz-mesh") && e.contains("crashed"), "{name}: {e}");
    }
}

/// A corrupt JPEG on which the JPEG decoder (zune-jpeg 0.5) panics when overflow checks are
/// on (found by the `image` target): an error naming the file, not a crash.
#[test]
fn a_jpeg_the_decoder_panics_on_is_an_error_naming_the_file() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz_regressions/image-jpeg-bitstream-panic.input");
    let bytes = std::fs::read(&path).unwrap();
    let e = err_of(robokeygen::util::decode_rgb(&bytes, &path));
    assert!(e.contains("image-jpeg-bitstream-panic.input"), "{e}");
}
