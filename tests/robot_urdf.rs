//! FK of every joint kind against hand-computed poses, and clear errors for broken URDFs.

use glam::DVec3;
use robokeygen::robot::{Chain, PackageMap};
use std::path::PathBuf;

fn write(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("robokeygen-urdf-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

const KINDS: &str = r#"<robot name="kinds">
  <link name="base"/><link name="a"/><link name="b"/><link name="c"/><link name="d"/><link name="e"/>
  <joint name="rev" type="revolute"><parent link="base"/><child link="a"/>
    <origin xyz="0 0 1" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="cont" type="continuous"><parent link="a"/><child link="b"/>
    <origin xyz="1 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/></joint>
  <joint name="pri" type="prismatic"><parent link="b"/><child link="c"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/><limit lower="0" upper="0.5" effort="1" velocity="1"/></joint>
  <joint name="fix" type="fixed"><parent link="c"/><child link="d"/><origin xyz="0 0 0.25" rpy="0 0 1.5707963267948966"/></joint>
  <joint name="mim" type="prismatic"><parent link="d"/><child link="e"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/><mimic joint="pri" multiplier="2" offset="0.1"/></joint>
</robot>"#;

#[test]
fn fk_of_every_joint_kind() {
    let chain = Chain::from_urdf_file(&write("kinds.urdf", KINDS), &PackageMap::default()).unwrap();
    assert_eq!(chain.dof_names(), ["rev", "cont", "pri"]);
    let (rev, cont, pri) = (0.5f64, 0.3f64, 0.2f64);
    let links = chain.fk(&[rev, cont, pri]);
    let at = |n: &str| links[chain.link_index(n).unwrap()];
    // rev turns about z at height 1; cont sits 1 m along the turned x axis.
    let b = DVec3::new(rev.cos(), rev.sin(), 1.0);
    assert!((at("b").translation - b).length() < 1e-12);
    // cont turns about its y axis, pri slides along the turned x axis.
    let x_c = at("b").matrix3 * DVec3::X;
    assert!((x_c - glam::DMat3::from_rotation_z(rev) * glam::DMat3::from_rotation_y(cont) * DVec3::X).length() < 1e-12);
    assert!((at("c").translation - (b + pri * x_c)).length() < 1e-12);
    // fixed: 0.25 up along c's z; the mimic slides 2 * pri + 0.1 along d's z.
    let z_c = at("c").matrix3 * DVec3::Z;
    let d = at("c").translation + 0.25 * z_c;
    assert!((at("d").translation - d).length() < 1e-12);
    assert!((at("e").translation - (d + (2.0 * pri + 0.1) * z_c)).length() < 1e-12);
}

#[test]
fn broken_urdfs_name_the_file_and_the_problem() {
    let cases = [
        ("missing_link.urdf", KINDS.replace(r#"<child link="e"/>"#, r#"<child link="nowhere"/>"#), "nowhere"),
        ("cycle.urdf", KINDS.replace(r#"<parent link="base"/><child link="a"/>"#, r#"<parent link="e"/><child link="a"/>"#), "cycle"),
        ("mesh.urdf", KINDS.replace(r#"<link name="base"/>"#, r#"<link name="base"><visual><geometry><mesh filename="meshes/none.dae"/></geometry></visual></link>"#), "does not exist"),
        ("not_xml.urdf", "<robot".to_string(), "not a valid URDF"),
    ];
    for (name, text, want) in cases {
        let err = format!("{:#}", Chain::from_urdf_file(&write(name, &text), &PackageMap::default()).unwrap_err());
        assert!(err.contains(name) && err.contains(want), "{name}: {err}");
    }
}
