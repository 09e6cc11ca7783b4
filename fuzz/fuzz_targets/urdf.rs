//! URDFs through the robot loader (`RobotModel::load`) and the geometry loader
//! (`RobotGeometry::load`, which reads the meshes): the input is written as `robot.urdf` into
//! a per-process folder beside a fixed `robot.json` (keypoints on links `base` and `arm`)
//! and small mesh files `m.stl`, `m.obj`, `m.dae` (also reachable as `package://pkg/...`).
#![no_main]
use libfuzzer_sys::fuzz_target;
use robokeygen::robot::{PackageMap, RobotModel};
use std::path::PathBuf;
use std::sync::OnceLock;

const ROBOT_JSON: &str = r#"{"urdf": "robot.urdf",
 "lifting": [{"name": "a", "link": "base"}, {"name": "b", "link": "arm", "offset": [0, 0, 0.1]}],
 "metric": [{"name": "base", "link": "base", "same_as": "a"}, {"name": "arm", "link": "arm"}]}"#;

const STL: &str = "solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\nendloop\nendfacet\nendsolid t\n";
const OBJ: &str = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\n";
const DAE: &str = include_str!("../fixtures/m.dae");

struct Fixture {
    dir: PathBuf,
    packages: PackageMap,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        // The loader catches mesh-loader's own panics and turns them into errors; a panic
        // anywhere else still aborts (libfuzzer-sys aborts on any panic that reaches it).
        std::panic::set_hook(Box::new(|info| eprintln!("panic: {info}")));
        let dir = scratch().join(format!("robokeygen-fuzz-urdf-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("robot.json"), ROBOT_JSON).unwrap();
        std::fs::write(dir.join("m.stl"), STL).unwrap();
        std::fs::write(dir.join("m.obj"), OBJ).unwrap();
        std::fs::write(dir.join("m.dae"), DAE).unwrap();
        let mut packages = PackageMap::default();
        packages.add("pkg", dir.clone());
        Fixture { dir, packages }
    })
}

fuzz_target!(|data: &[u8]| {
    let f = fixture();
    std::fs::write(f.dir.join("robot.urdf"), data).unwrap();
    let dir = f.dir.display().to_string();
    match RobotModel::load(&f.dir, &f.packages) {
        Ok(robot) => {
            for q in robot.chain.probe_configurations(2) {
                let _ = robot.model_points_base(&q);
            }
            if let Err(e) = robokeygen::render::geometry::RobotGeometry::load(&robot) {
                let m = format!("{e:#}");
                assert!(m.contains(&dir), "geometry error does not name the robot: {m}");
            }
        }
        Err(e) => {
            let m = format!("{e:#}");
            assert!(m.contains(&dir), "error does not name the file: {m}");
        }
    }
});

/// A RAM-backed folder when there is one (the target writes a file per input).
fn scratch() -> PathBuf {
    let shm = PathBuf::from("/dev/shm");
    if shm.is_dir() { shm } else { std::env::temp_dir() }
}
