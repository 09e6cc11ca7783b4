//! The robot's visual geometry on the CPU: every URDF visual element (meshes through
//! `mesh-loader`, boxes, cylinders, spheres) as indexed triangles in its link's frame,
//! with per-vertex colours. Loaded once per robot; posed per frame by FK on the GPU.

use crate::robot::{RobotModel, Visual, VisualGeometry};
use anyhow::{bail, Context, Result};
use glam::{DAffine3, DMat3, DVec3};
use std::collections::HashMap;
use std::path::Path;

/// One vertex as the vertex shader reads it (40 bytes).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Vertex {
    /// Position in the link frame (or the shape frame for props), metres.
    pub pos: [f32; 3],
    /// Unit normal in the same frame.
    pub normal: [f32; 3],
    /// Linear RGB diffuse colour, 0..1.
    pub color: [f32; 3],
    /// Slot whose transform moves the vertex (link index for the robot).
    pub slot: u32,
}

/// Indexed triangles.
#[derive(Debug, Clone, Default)]
pub struct TriMesh {
    pub vertices: Vec<Vertex>,
    pub indices: Vec<u32>,
}

impl TriMesh {
    pub fn triangles(&self) -> usize {
        self.indices.len() / 3
    }

    /// Appends `other` (its indices shifted).
    pub fn append(&mut self, other: &TriMesh) {
        let base = self.vertices.len() as u32;
        self.vertices.extend_from_slice(&other.vertices);
        self.indices.extend(other.indices.iter().map(|i| i + base));
    }

    /// Adds a triangle soup (positions, normals, colours per corner), merging corners that
    /// are bit-identical (COLLADA repeats each corner per face; merging lets the GPU's
    /// vertex cache work).
    fn add_soup(&mut self, corners: impl Iterator<Item = ([f32; 3], [f32; 3], [f32; 3])>, slot: u32) {
        let mut seen: HashMap<[u32; 9], u32> = HashMap::new();
        for (p, n, c) in corners {
            let key = [p[0].to_bits(), p[1].to_bits(), p[2].to_bits(), n[0].to_bits(), n[1].to_bits(), n[2].to_bits(), c[0].to_bits(), c[1].to_bits(), c[2].to_bits()];
            let next = self.vertices.len() as u32;
            let i = *seen.entry(key).or_insert_with(|| next);
            if i == next {
                self.vertices.push(Vertex { pos: p, normal: n, color: c, slot });
            }
            self.indices.push(i);
        }
    }
}

/// Every visual of a robot, in link frames, plus its link adjacency.
#[derive(Debug, Clone)]
pub struct RobotGeometry {
    pub mesh: TriMesh,
    /// For each link: the links it touches (parent and children, looking through links
    /// that have no visual of their own).
    pub neighbours: Vec<Vec<usize>>,
    /// Links that have at least one visual.
    pub has_visual: Vec<bool>,
}

/// Grey for visuals with no colour in the mesh file or the URDF.
pub const DEFAULT_COLOR: [f32; 3] = [0.7, 0.7, 0.7];

impl RobotGeometry {
    /// Loads every visual of `robot` (mesh files are read once each).
    pub fn load(robot: &RobotModel) -> Result<RobotGeometry> {
        let chain = &robot.chain;
        let mut mesh = TriMesh::default();
        let mut files: HashMap<std::path::PathBuf, Vec<MeshPart>> = HashMap::new();
        let mut has_visual = vec![false; chain.links.len()];
        for (vi, v) in chain.visuals.iter().enumerate() {
            let what = format!("robot {}: link {:?} visual {vi}", robot.dir.display(), chain.links[v.link]);
            let part = visual_mesh(v, &mut files).with_context(|| what.clone())?;
            if part.triangles() == 0 {
                bail!("{what}: the geometry has no triangles");
            }
            has_visual[v.link] = true;
            mesh.append(&part);
        }
        let neighbours = neighbours(robot, &has_visual);
        Ok(RobotGeometry { mesh, neighbours, has_visual })
    }
}

/// Links adjacent to each link through joints, skipping links without visuals.
fn neighbours(robot: &RobotModel, has_visual: &[bool]) -> Vec<Vec<usize>> {
    let chain = &robot.chain;
    let n = chain.links.len();
    let mut direct = vec![Vec::new(); n];
    for j in &chain.joints {
        direct[j.parent].push(j.child);
        direct[j.child].push(j.parent);
    }
    (0..n)
        .map(|l| {
            // breadth-first through visual-less links
            let mut out = Vec::new();
            let mut seen = vec![false; n];
            seen[l] = true;
            let mut stack = direct[l].clone();
            while let Some(m) = stack.pop() {
                if seen[m] {
                    continue;
                }
                seen[m] = true;
                if has_visual[m] {
                    out.push(m);
                } else {
                    stack.extend(direct[m].iter().copied());
                }
            }
            out.sort();
            out
        })
        .collect()
}

/// One sub-mesh of a file, in the file's frame, with its colour (None: the file has none).
#[derive(Debug, Clone)]
struct MeshPart {
    positions: Vec<[f32; 3]>,
    normals: Vec<[f32; 3]>,
    colors: Vec<[f32; 4]>,
    faces: Vec<[u32; 3]>,
    diffuse: Option<[f32; 4]>,
}

fn load_file(path: &Path) -> Result<Vec<MeshPart>> {
    // a mesh may be stored gzip-compressed beside where the URDF names it (NAME.dae.gz)
    let bytes = crate::util::read_maybe_gz(path).with_context(|| format!("{}: cannot read the mesh", path.display()))?;
    parse_mesh(&bytes, path)
}

/// The parts of one mesh file from its bytes; the format comes from `path`'s extension
/// (`.dae`, `.stl`, `.obj`; an OBJ's material files are read beside `path`).
fn parse_mesh(bytes: &[u8], path: &Path) -> Result<Vec<MeshPart>> {
    let loader = mesh_loader::Loader::default();
    // mesh-loader panics on some malformed files; a bad mesh must be an error, not a crash.
    let scene = std::panic::catch_unwind(|| loader.load_from_slice(bytes, path))
        .map_err(|_| anyhow::anyhow!("{}: the mesh loader crashed on this file (malformed mesh?)", path.display()))?
        .with_context(|| format!("{}: cannot load the mesh (expected COLLADA .dae, STL or OBJ)", path.display()))?;
    let mut parts = Vec::new();
    for (i, m) in scene.meshes.iter().enumerate() {
        let diffuse = scene.materials.get(i).and_then(|mat| mat.color.diffuse);
        let nv = m.vertices.len();
        for f in &m.faces {
            if f.iter().any(|&k| k as usize >= nv) {
                bail!("{}: mesh {i} ({:?}): face {f:?} indexes past its {nv} vertices", path.display(), m.name);
            }
        }
        parts.push(MeshPart {
            positions: m.vertices.clone(),
            normals: if m.normals.len() == nv { m.normals.clone() } else { Vec::new() },
            colors: if m.colors[0].len() == nv { m.colors[0].clone() } else { Vec::new() },
            faces: m.faces.clone(),
            diffuse,
        });
    }
    Ok(parts)
}

/// One mesh file's triangles in the file's frame (no origin, unit scale, slot 0), converted
/// as [`RobotGeometry::load`] converts a visual's mesh; `path` picks the format by its
/// extension (`.dae`, `.stl`, `.obj`) and names the file in errors.
pub fn mesh_from_bytes(bytes: &[u8], path: &Path) -> Result<TriMesh> {
    let parts = parse_mesh(bytes, path)?;
    let mesh = transform_parts(&parts, &DAffine3::IDENTITY, None, 0);
    if mesh.triangles() == 0 {
        bail!("{}: the mesh has no triangles", path.display());
    }
    Ok(mesh)
}

fn to_f32(v: DVec3) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

fn rgb(c: [f64; 4]) -> [f32; 3] {
    [c[0] as f32, c[1] as f32, c[2] as f32]
}

/// Geometry of one visual element in its link's frame (origin and scale applied).
fn visual_mesh(v: &Visual, files: &mut HashMap<std::path::PathBuf, Vec<MeshPart>>) -> Result<TriMesh> {
    let urdf_color = v.rgba.map(rgb);
    let slot = v.link as u32;
    match &v.geometry {
        VisualGeometry::Mesh { path, scale } => {
            if !(scale.is_finite() && scale.x != 0.0 && scale.y != 0.0 && scale.z != 0.0) {
                bail!("mesh {}: scale {scale:?}: expected finite non-zero factors", path.display());
            }
            if !files.contains_key(path) {
                files.insert(path.clone(), load_file(path)?);
            }
            let t = v.origin * DAffine3::from_scale(*scale);
            Ok(transform_parts(&files[path], &t, urdf_color, slot))
        }
        VisualGeometry::Box { size } => {
            check_positive(&[size.x, size.y, size.z], "box size")?;
            Ok(shape_mesh(&unit_box(), &(v.origin * DAffine3::from_scale(*size)), urdf_color.unwrap_or(DEFAULT_COLOR), slot))
        }
        VisualGeometry::Cylinder { radius, length } => {
            check_positive(&[*radius, *length], "cylinder radius and length")?;
            let s = DVec3::new(*radius, *radius, *length);
            Ok(shape_mesh(&unit_cylinder(32), &(v.origin * DAffine3::from_scale(s)), urdf_color.unwrap_or(DEFAULT_COLOR), slot))
        }
        VisualGeometry::Sphere { radius } => {
            check_positive(&[*radius], "sphere radius")?;
            Ok(shape_mesh(&unit_sphere(16, 32), &(v.origin * DAffine3::from_scale(DVec3::splat(*radius))), urdf_color.unwrap_or(DEFAULT_COLOR), slot))
        }
    }
}

fn check_positive(v: &[f64], what: &str) -> Result<()> {
    if v.iter().any(|x| !(x.is_finite() && *x > 0.0)) {
        bail!("{what} {v:?}: expected finite numbers > 0");
    }
    Ok(())
}

/// Normal transform of an affine map: inverse transpose of its linear part.
fn normal_matrix(t: &DAffine3) -> DMat3 {
    t.matrix3.inverse().transpose()
}

fn transform_parts(parts: &[MeshPart], t: &DAffine3, urdf_color: Option<[f32; 3]>, slot: u32) -> TriMesh {
    let nm = normal_matrix(t);
    // A mirroring scale flips the winding; normals computed from faces must follow.
    let flip = t.matrix3.determinant() < 0.0;
    let mut out = TriMesh::default();
    for part in parts {
        // The file's diffuse colour first, then the URDF's material (as the issue asks).
        let color = part.diffuse.map(|d| [d[0], d[1], d[2]]).or(urdf_color).unwrap_or(DEFAULT_COLOR);
        let pos = |k: u32| t.transform_point3(DVec3::from_array(part.positions[k as usize].map(f64::from)));
        let mut corners = Vec::with_capacity(part.faces.len() * 3);
        for f in &part.faces {
            let p = [pos(f[0]), pos(f[1]), pos(f[2])];
            let mut face_n = (p[1] - p[0]).cross(p[2] - p[0]);
            if flip {
                face_n = -face_n;
            }
            let face_n = face_n.normalize_or_zero();
            for (c, &k) in f.iter().enumerate() {
                let n = if part.normals.is_empty() {
                    face_n
                } else {
                    (nm * DVec3::from_array(part.normals[k as usize].map(f64::from))).normalize_or(face_n)
                };
                let col = if part.colors.is_empty() {
                    color
                } else {
                    let v = part.colors[k as usize];
                    [v[0], v[1], v[2]]
                };
                corners.push((to_f32(p[c]), to_f32(n), col));
            }
        }
        out.add_soup(corners.into_iter(), slot);
    }
    out
}

/// A shape in its own frame: triangle corners with normals.
pub struct Shape {
    pub corners: Vec<(DVec3, DVec3)>,
}

/// The shape moved by `t` (normals by its inverse transpose), one colour, one slot.
pub fn shape_mesh(shape: &Shape, t: &DAffine3, color: [f32; 3], slot: u32) -> TriMesh {
    let nm = normal_matrix(t);
    let mut out = TriMesh::default();
    out.add_soup(shape.corners.iter().map(|(p, n)| (to_f32(t.transform_point3(*p)), to_f32((nm * *n).normalize_or_zero()), color)), slot);
    out
}

/// Box of side 1 centred at the origin.
pub fn unit_box() -> Shape {
    let mut corners = Vec::new();
    for axis in 0..3 {
        for sign in [-1.0, 1.0] {
            let mut n = DVec3::ZERO;
            n[axis] = sign;
            let u = DVec3::from_array({
                let mut a = [0.0; 3];
                a[(axis + 1) % 3] = 1.0;
                a
            });
            let w = n.cross(u);
            let c = n * 0.5;
            let q = [c - u * 0.5 - w * 0.5, c + u * 0.5 - w * 0.5, c + u * 0.5 + w * 0.5, c - u * 0.5 + w * 0.5];
            for k in [0, 1, 2, 0, 2, 3] {
                corners.push((q[k], n));
            }
        }
    }
    Shape { corners }
}

/// Cylinder of radius 1 and length 1 along z, centred at the origin, `seg` sides.
pub fn unit_cylinder(seg: usize) -> Shape {
    let mut corners = Vec::new();
    let ring = |i: usize| {
        let a = std::f64::consts::TAU * i as f64 / seg as f64;
        DVec3::new(a.cos(), a.sin(), 0.0)
    };
    let (top, bottom) = (DVec3::new(0.0, 0.0, 0.5), DVec3::new(0.0, 0.0, -0.5));
    for i in 0..seg {
        let (a, b) = (ring(i), ring(i + 1));
        corners.extend([(a + bottom, a), (b + bottom, b), (b + top, b), (a + bottom, a), (b + top, b), (a + top, a)]);
        corners.extend([(top, DVec3::Z), (a + top, DVec3::Z), (b + top, DVec3::Z)]);
        corners.extend([(bottom, -DVec3::Z), (b + bottom, -DVec3::Z), (a + bottom, -DVec3::Z)]);
    }
    Shape { corners }
}

/// Sphere of radius 1 at the origin, `rings` x `seg` quads.
pub fn unit_sphere(rings: usize, seg: usize) -> Shape {
    let p = |r: usize, s: usize| {
        let th = std::f64::consts::PI * r as f64 / rings as f64;
        let ph = std::f64::consts::TAU * s as f64 / seg as f64;
        DVec3::new(th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos())
    };
    let mut corners = Vec::new();
    for r in 0..rings {
        for s in 0..seg {
            let (a, b, c, d) = (p(r, s), p(r + 1, s), p(r + 1, s + 1), p(r, s + 1));
            corners.extend([(a, a), (b, b), (c, c), (a, a), (c, c), (d, d)]);
        }
    }
    Shape { corners }
}
