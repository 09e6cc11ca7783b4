//! Kinematic chain from a URDF, and forward kinematics in f64.

use super::PackageMap;
use anyhow::{bail, Context, Result};
use glam::{DAffine3, DMat3, DVec3};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum JointKind {
    Revolute,
    Continuous,
    Prismatic,
    Fixed,
}

#[derive(Debug, Clone)]
pub struct Joint {
    pub name: String,
    pub kind: JointKind,
    pub parent: usize,
    pub child: usize,
    /// Parent link frame -> joint frame at zero position.
    pub origin: DAffine3,
    /// Unit axis in the joint frame.
    pub axis: DVec3,
    pub lower: f64,
    pub upper: f64,
    /// Index into the estimated joint vector, when this joint is estimated.
    pub dof: Option<usize>,
    /// `(master joint index, multiplier, offset)` for URDF mimic joints.
    pub mimic: Option<(usize, f64, f64)>,
}

impl Joint {
    pub fn is_movable(&self) -> bool {
        self.kind != JointKind::Fixed
    }
    /// The position a joint holds when it is not estimated: 0 clamped into its limits.
    pub fn rest(&self) -> f64 {
        if self.kind == JointKind::Continuous { 0.0 } else { 0.0f64.clamp(self.lower, self.upper) }
    }
}

#[derive(Debug, Clone)]
pub enum VisualGeometry {
    Mesh { path: PathBuf, scale: DVec3 },
    Box { size: DVec3 },
    Cylinder { radius: f64, length: f64 },
    Sphere { radius: f64 },
}

/// One visual element of a link, for rendering.
#[derive(Debug, Clone)]
pub struct Visual {
    pub link: usize,
    pub origin: DAffine3,
    pub geometry: VisualGeometry,
    pub rgba: Option<[f64; 4]>,
}

/// Links and joints of a tree-shaped robot, joints in parent-before-child order.
#[derive(Debug, Clone)]
pub struct Chain {
    pub name: String,
    pub links: Vec<String>,
    pub root: usize,
    pub joints: Vec<Joint>,
    /// Joint index of each estimated DOF, in URDF order.
    pub dofs: Vec<usize>,
    /// For each link, the joint that has it as child (None for the root).
    pub parent_joint: Vec<Option<usize>>,
    pub visuals: Vec<Visual>,
}

/// URDF roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll).
pub fn rpy_to_mat(rpy: [f64; 3]) -> DMat3 {
    DMat3::from_rotation_z(rpy[2]) * DMat3::from_rotation_y(rpy[1]) * DMat3::from_rotation_x(rpy[0])
}

fn pose_to_affine(p: &urdf_rs::Pose) -> DAffine3 {
    DAffine3::from_mat3_translation(rpy_to_mat(p.rpy.0), DVec3::from_array(p.xyz.0))
}

fn check_finite(vals: &[f64], file: &Path, what: &str) -> Result<()> {
    if vals.iter().any(|v| !v.is_finite()) {
        bail!("{}: {what}: expected finite numbers, got {vals:?}", file.display());
    }
    Ok(())
}

impl Chain {
    pub fn from_urdf_file(path: &Path, packages: &PackageMap) -> Result<Chain> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read URDF", path.display()))?;
        let urdf = urdf_rs::read_from_string(&text)
            .map_err(|e| anyhow::anyhow!("{}: not a valid URDF: {e}", path.display()))?;
        let dir = path.parent().unwrap_or(Path::new("."));
        Chain::from_urdf(&urdf, path, dir, packages)
    }

    pub fn from_urdf(urdf: &urdf_rs::Robot, file: &Path, dir: &Path, packages: &PackageMap) -> Result<Chain> {
        let f = file.display();
        let mut index = HashMap::new();
        for (i, l) in urdf.links.iter().enumerate() {
            if index.insert(l.name.clone(), i).is_some() {
                bail!("{f}: link {:?} is defined twice", l.name);
            }
        }
        if index.is_empty() {
            bail!("{f}: the URDF has no links");
        }
        let link_of = |name: &str, joint: &str, role: &str| -> Result<usize> {
            index.get(name).copied().with_context(|| {
                format!("{f}: joint {joint:?}: {role} link {name:?} is not a link of the URDF")
            })
        };
        let mut parent_joint: Vec<Option<usize>> = vec![None; urdf.links.len()];
        let mut raw = Vec::new();
        for (ji, j) in urdf.joints.iter().enumerate() {
            let parent = link_of(&j.parent.link, &j.name, "parent")?;
            let child = link_of(&j.child.link, &j.name, "child")?;
            if parent_joint[child].is_some() {
                bail!("{f}: link {:?} has two parent joints (the URDF must be a tree)", j.child.link);
            }
            parent_joint[child] = Some(ji);
            check_finite(&j.origin.xyz.0, file, &format!("joint {:?} origin xyz", j.name))?;
            check_finite(&j.origin.rpy.0, file, &format!("joint {:?} origin rpy", j.name))?;
            let kind = match j.joint_type {
                urdf_rs::JointType::Revolute => JointKind::Revolute,
                urdf_rs::JointType::Continuous => JointKind::Continuous,
                urdf_rs::JointType::Prismatic => JointKind::Prismatic,
                urdf_rs::JointType::Fixed => JointKind::Fixed,
                ref other => bail!("{f}: joint {:?}: type {other:?} is not supported (expected revolute, continuous, prismatic or fixed)", j.name),
            };
            let axis = DVec3::from_array(j.axis.xyz.0);
            if kind != JointKind::Fixed && !(axis.length() > 1e-12 && axis.is_finite()) {
                bail!("{f}: joint {:?} axis: expected a non-zero finite vector, got {:?}", j.name, j.axis.xyz.0);
            }
            let (lower, upper) = match kind {
                JointKind::Continuous => (f64::NEG_INFINITY, f64::INFINITY),
                _ => (j.limit.lower, j.limit.upper),
            };
            if kind != JointKind::Continuous && kind != JointKind::Fixed && !(lower <= upper && lower.is_finite() && upper.is_finite()) {
                bail!("{f}: joint {:?} limit: expected finite lower <= upper, got {lower} .. {upper}", j.name);
            }
            raw.push(Joint {
                name: j.name.clone(),
                kind,
                parent,
                child,
                origin: pose_to_affine(&j.origin),
                axis: if kind == JointKind::Fixed { DVec3::Z } else { axis.normalize() },
                lower,
                upper,
                dof: None,
                mimic: None,
            });
        }
        let roots: Vec<usize> = (0..urdf.links.len()).filter(|&l| parent_joint[l].is_none()).collect();
        if roots.len() != 1 {
            let names: Vec<&str> = roots.iter().map(|&r| urdf.links[r].name.as_str()).collect();
            bail!("{f}: expected one root link, found {} ({names:?}); the joints must form one tree", roots.len());
        }
        let root = roots[0];
        // Topological order from the root; links never reached lie on a cycle.
        let mut order = Vec::new();
        let mut stack = vec![root];
        while let Some(l) = stack.pop() {
            for (ji, j) in raw.iter().enumerate() {
                if j.parent == l {
                    order.push(ji);
                    stack.push(j.child);
                }
            }
        }
        if order.len() != raw.len() {
            bail!("{f}: the joints contain a cycle (not every link hangs from root {:?})", urdf.links[root].name);
        }
        let old_to_new: HashMap<usize, usize> = order.iter().enumerate().map(|(n, &o)| (o, n)).collect();
        let mut joints: Vec<Joint> = order.iter().map(|&o| raw[o].clone()).collect();
        for (n, &o) in order.iter().enumerate() {
            if let Some(m) = &urdf.joints[o].mimic {
                let master = urdf.joints.iter().position(|j| j.name == m.joint).with_context(|| {
                    format!("{f}: joint {:?} mimic: joint {:?} does not exist", joints[n].name, m.joint)
                })?;
                joints[n].mimic = Some((old_to_new[&master], m.multiplier.unwrap_or(1.0), m.offset.unwrap_or(0.0)));
            }
        }
        let parent_joint = parent_joint.iter().map(|p| p.map(|o| old_to_new[&o])).collect();
        let mut visuals = Vec::new();
        for (li, l) in urdf.links.iter().enumerate() {
            for v in &l.visual {
                let geometry = match &v.geometry {
                    urdf_rs::Geometry::Mesh { filename, scale } => {
                        let path = packages.resolve(filename, dir).with_context(|| format!("{f}: link {:?} visual", l.name))?;
                        if !crate::util::is_file_or_gz(&path) {
                            bail!("{f}: link {:?} visual mesh {filename:?}: file {} does not exist (nor its .gz)", l.name, path.display());
                        }
                        let s = scale.as_ref().map(|s| DVec3::from_array(s.0)).unwrap_or(DVec3::ONE);
                        VisualGeometry::Mesh { path, scale: s }
                    }
                    urdf_rs::Geometry::Box { size } => VisualGeometry::Box { size: DVec3::from_array(size.0) },
                    urdf_rs::Geometry::Cylinder { radius, length } | urdf_rs::Geometry::Capsule { radius, length } => {
                        VisualGeometry::Cylinder { radius: *radius, length: *length }
                    }
                    urdf_rs::Geometry::Sphere { radius } => VisualGeometry::Sphere { radius: *radius },
                };
                let rgba = v.material.as_ref().and_then(|m| {
                    m.color.as_ref().map(|c| c.rgba.0).or_else(|| {
                        urdf.materials.iter().find(|g| g.name == m.name).and_then(|g| g.color.as_ref().map(|c| c.rgba.0))
                    })
                });
                visuals.push(Visual { link: li, origin: pose_to_affine(&v.origin), geometry, rgba });
            }
        }
        let mut chain = Chain {
            name: urdf.name.clone(),
            links: urdf.links.iter().map(|l| l.name.clone()).collect(),
            root,
            joints,
            dofs: Vec::new(),
            parent_joint,
            visuals,
        };
        let all: Vec<usize> = (0..chain.links.len()).collect();
        chain.estimate_joints_moving(&all);
        Ok(chain)
    }

    pub fn link_index(&self, name: &str) -> Option<usize> {
        self.links.iter().position(|l| l == name)
    }

    pub fn dof(&self) -> usize {
        self.dofs.len()
    }

    pub fn dof_names(&self) -> Vec<String> {
        self.dofs.iter().map(|&j| self.joints[j].name.clone()).collect()
    }

    /// (lower, upper) limits of each estimated DOF.
    pub fn limits(&self) -> Vec<(f64, f64)> {
        self.dofs.iter().map(|&j| (self.joints[j].lower, self.joints[j].upper)).collect()
    }

    /// `n` fixed, spread-out joint vectors inside the limits (continuous joints: -3..3 rad),
    /// for checks that must hold at every configuration; none sits on a limit.
    pub fn probe_configurations(&self, n: usize) -> Vec<Vec<f64>> {
        let lim = self.limits();
        (0..n)
            .map(|s| {
                lim.iter()
                    .enumerate()
                    .map(|(i, &(lo, hi))| {
                        let (lo, hi) = (lo.max(-3.0), hi.min(3.0));
                        lo + (hi - lo) * (0.05 + 0.9 * ((i * 7 + s * 13) % 11) as f64 / 10.0)
                    })
                    .collect()
            })
            .collect()
    }

    /// Joints between the root and `link` (root first).
    pub fn ancestors(&self, link: usize) -> Vec<usize> {
        let mut out = Vec::new();
        let mut l = link;
        while let Some(j) = self.parent_joint[l] {
            out.push(j);
            l = self.joints[j].parent;
        }
        out.reverse();
        out
    }

    /// Estimates exactly the movable, non-mimic joints that move at least one of `links`
    /// (a gripper's fingers move no keypoint, so they are held at rest).
    pub fn estimate_joints_moving(&mut self, links: &[usize]) {
        let mut moving = vec![false; self.joints.len()];
        for &l in links {
            for j in self.ancestors(l) {
                moving[j] = true;
            }
        }
        self.dofs.clear();
        for (ji, j) in self.joints.iter_mut().enumerate() {
            j.dof = None;
            if j.is_movable() && j.mimic.is_none() && moving[ji] {
                j.dof = Some(self.dofs.len());
                self.dofs.push(ji);
            }
        }
    }

    /// Position of every joint given the estimated DOF vector `q`.
    fn joint_positions(&self, q: &[f64]) -> Vec<f64> {
        assert_eq!(q.len(), self.dofs.len(), "joint vector length");
        let mut pos: Vec<f64> = self.joints.iter().map(|j| j.dof.map(|d| q[d]).unwrap_or(j.rest())).collect();
        for (ji, j) in self.joints.iter().enumerate() {
            if let Some((m, mul, off)) = j.mimic {
                pos[ji] = mul * pos[m] + off;
            }
        }
        pos
    }

    /// Root-frame pose of every link.
    pub fn fk(&self, q: &[f64]) -> Vec<DAffine3> {
        self.fk_with_joint_frames(q).0
    }

    /// Root-frame link poses plus, for every joint, its frame (origin and axis in the root frame).
    pub fn fk_with_joint_frames(&self, q: &[f64]) -> (Vec<DAffine3>, Vec<(DVec3, DVec3)>) {
        let pos = self.joint_positions(q);
        let mut links = vec![DAffine3::IDENTITY; self.links.len()];
        let mut frames = vec![(DVec3::ZERO, DVec3::Z); self.joints.len()];
        for (ji, j) in self.joints.iter().enumerate() {
            let at_joint = links[j.parent] * j.origin;
            frames[ji] = (at_joint.translation, at_joint.matrix3 * j.axis);
            let motion = match j.kind {
                JointKind::Revolute | JointKind::Continuous => {
                    DAffine3::from_mat3(DMat3::from_axis_angle(j.axis, pos[ji]))
                }
                JointKind::Prismatic => DAffine3::from_translation(j.axis * pos[ji]),
                JointKind::Fixed => DAffine3::IDENTITY,
            };
            links[j.child] = at_joint * motion;
        }
        (links, frames)
    }

    /// d(point)/d(q_d) in the root frame for a point `p` (root frame) fixed to `link`:
    /// one column per estimated DOF (zero for DOFs that do not move the link).
    pub fn point_jacobian(&self, link: usize, p: DVec3, frames: &[(DVec3, DVec3)], out: &mut [DVec3]) {
        out.iter_mut().for_each(|c| *c = DVec3::ZERO);
        for j in self.ancestors(link) {
            let joint = &self.joints[j];
            // A mimic joint moves with its master at rate `mul`.
            let (d, rate) = match (joint.dof, joint.mimic) {
                (Some(d), _) => (d, 1.0),
                (None, Some((m, mul, _))) => match self.joints[m].dof {
                    Some(d) => (d, mul),
                    None => continue,
                },
                _ => continue,
            };
            let (o, a) = frames[j];
            out[d] += rate * match joint.kind {
                JointKind::Revolute | JointKind::Continuous => a.cross(p - o),
                JointKind::Prismatic => a,
                JointKind::Fixed => DVec3::ZERO,
            };
        }
    }
}
