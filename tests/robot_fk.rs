//! The project's own Panda URDF must move exactly like the shared upstream one.

use robokeygen::robot::{Chain, PackageMap, RobotModel};
use std::path::PathBuf;

/// The upstream URDF (vendored in tests/fixtures) laid out as its package expects:
/// `PKG/urdf/panda.urdf` beside `PKG/meshes/visual/*.dae`. One folder per test: tests run
/// in parallel threads, and a copy over a file another test is reading truncates it.
fn upstream_package(test: &str) -> PathBuf {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let pkg = std::env::temp_dir().join(format!("robokeygen-upstream-panda-{}-{test}", std::process::id()));
    std::fs::create_dir_all(pkg.join("urdf")).unwrap();
    std::fs::copy(root.join("tests/fixtures/upstream-panda/panda.urdf"), pkg.join("urdf/panda.urdf")).unwrap();
    let meshes = pkg.join("meshes");
    if !meshes.exists() {
        std::os::unix::fs::symlink(root.join("assets/robots/panda/meshes"), &meshes).unwrap();
    }
    pkg
}

fn upstream_chain() -> Option<Chain> {
    let dir = upstream_package("chain");
    let mut packages = PackageMap::default();
    packages.add_spec(&format!("example-robot-data/robots/panda_description={}", dir.display())).unwrap();
    Some(Chain::from_urdf_file(&dir.join("urdf/panda.urdf"), &packages).unwrap())
}

#[test]
fn own_urdf_fk_equals_upstream_fk() {
    let Some(mut upstream) = upstream_chain() else { return };
    let own = RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default()).unwrap();
    assert_eq!(own.chain.dof_names(), (1..=7).map(|i| format!("panda_joint{i}")).collect::<Vec<_>>());
    // Estimate the same joints in both (the upstream chain counts the fingers too).
    let links: Vec<usize> = own.keypoints.links();
    upstream.estimate_joints_moving(&links);
    assert_eq!(upstream.dof_names(), own.chain.dof_names());
    let lim = own.chain.limits();
    let mut state = 12345u64;
    let mut uniform = || {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    for _ in 0..200 {
        let q: Vec<f64> = lim.iter().map(|&(lo, hi)| lo + (hi - lo) * uniform()).collect();
        let a = own.chain.fk(&q);
        let b = upstream.fk(&q);
        for (li, name) in own.chain.links.iter().enumerate() {
            let lj = upstream.link_index(name).unwrap();
            let d = (a[li].translation - b[lj].translation).length();
            let r = (a[li].matrix3 - b[lj].matrix3).to_cols_array().iter().map(|v| v.abs()).fold(0.0, f64::max);
            assert!(d < 1e-9 && r < 1e-9, "link {name}: {d} m, {r} rotation");
        }
    }
}

#[test]
fn panda_has_17_distinct_model_points() {
    let own = RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default()).unwrap();
    let kp = &own.keypoints;
    assert_eq!(kp.len(), 17);
    assert_eq!(kp.lifting.len(), 14);
    assert_eq!(kp.metric.len(), 7);
    for (alias, own_name) in [("panda_link0", "kp00"), ("panda_link2", "kp03"), ("panda_link4", "kp06"), ("panda_link7", "kp11")] {
        assert_eq!(kp.find(alias), kp.find(own_name), "{alias}");
    }
    // Panda link4's origin at zero angles: 0.333 + 0.316 up, 0.0825 forward.
    let p = own.model_points_base(&[0.0, 0.0, 0.0, -0.0698, 0.0, 0.0, 0.0]);
    let link3 = p[kp.find("panda_link3").unwrap()];
    assert!((link3 - glam::DVec3::new(0.0, 0.0, 0.649)).length() < 1e-9, "{link3}");
}

#[test]
fn unknown_package_is_a_clear_error() {
    let dir = upstream_package("unknown-package");
    let err = Chain::from_urdf_file(&dir.join("urdf/panda.urdf"), &PackageMap::default()).unwrap_err();
    let msg = format!("{err:#}");
    assert!(msg.contains("example-robot-data") && msg.contains("--package"), "{msg}");
}
