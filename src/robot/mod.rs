//! Robot model: URDF loading, kinematic chain, forward kinematics (f64) and keypoints.
//!
//! A robot directory holds `robot.json` (which URDF, which keypoints); see
//! `assets/robots/panda/robot.json`. Everything downstream works on [`RobotModel`].

mod chain;
mod keypoints;
mod packages;

pub use chain::{Chain, Joint, JointKind, Visual, VisualGeometry};
pub use keypoints::{KeypointDef, KeypointSet, ModelPoint};
pub use packages::PackageMap;

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

/// A robot as the pipeline sees it: its chain plus its keypoints.
#[derive(Debug, Clone)]
pub struct RobotModel {
    pub dir: PathBuf,
    pub chain: Chain,
    pub keypoints: KeypointSet,
}

impl RobotModel {
    /// Loads `DIR/robot.json`, the URDF it names and its keypoints.
    pub fn load(dir: &Path, packages: &PackageMap) -> Result<RobotModel> {
        let cfg_path = dir.join("robot.json");
        let text = std::fs::read_to_string(&cfg_path)
            .with_context(|| format!("{}: cannot read the robot file", cfg_path.display()))?;
        let cfg: keypoints::RobotFile = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a valid robot file", cfg_path.display()))?;
        let urdf_path = dir.join(&cfg.urdf);
        let mut chain = Chain::from_urdf_file(&urdf_path, packages)?;
        let keypoints = KeypointSet::from_file(&cfg, &chain, &cfg_path)?;
        chain.estimate_joints_moving(&keypoints.links());
        Ok(RobotModel { dir: dir.to_path_buf(), chain, keypoints })
    }

    /// A robot with no keypoints of its own yet (one at the root's origin, so that the
    /// set is not empty): what `robot init` renders and measures before it chooses.
    pub fn bare(dir: &Path, chain: Chain) -> RobotModel {
        let root = ModelPoint { names: vec![chain.links[chain.root].clone()], link: chain.root, offset: glam::DVec3::ZERO, twin: None };
        let keypoints = KeypointSet { points: vec![root], lifting: vec![0], metric: vec![0], metric_names: vec![chain.links[chain.root].clone()] };
        RobotModel { dir: dir.to_path_buf(), chain, keypoints }
    }

    /// The built-in Panda shipped in `assets/robots/panda`.
    pub fn builtin_panda_dir() -> PathBuf {
        crate::util::data_root().join("assets/robots/panda")
    }

    /// Number of estimated joints (the DOF the angle network predicts).
    pub fn dof(&self) -> usize {
        self.chain.dof()
    }

    /// Camera-frame positions (N model points) for base pose `t_cam_base` and joints `q`.
    pub fn model_points_cam(&self, t_cam_base: &glam::DAffine3, q: &[f64]) -> Vec<glam::DVec3> {
        let links = self.chain.fk(q);
        self.keypoints
            .points
            .iter()
            .map(|p| t_cam_base.transform_point3(links[p.link].transform_point3(p.offset)))
            .collect()
    }

    /// Base-frame positions of the N model points.
    pub fn model_points_base(&self, q: &[f64]) -> Vec<glam::DVec3> {
        self.model_points_cam(&glam::DAffine3::IDENTITY, q)
    }

    /// Base-frame positions of the metric keypoints (the ADD set).
    pub fn metric_points_base(&self, q: &[f64]) -> Vec<glam::DVec3> {
        self.metric_points_cam(&glam::DAffine3::IDENTITY, q)
    }

    /// Pairs of model points `(i, j, metres)` whose distance no joint changes (two points
    /// of one link, or of links joined only through joints whose axis passes through
    /// both), found by forward kinematics at the chain's probe configurations. They fix
    /// the scale of lifted points, and so their depth (see `lift::scale`).
    pub fn rigid_distances(&self) -> Vec<(usize, usize, f64)> {
        let sets: Vec<Vec<glam::DVec3>> = self.chain.probe_configurations(8).iter().map(|q| self.model_points_base(q)).collect();
        let n = self.keypoints.len();
        let mut pairs = Vec::new();
        for i in 0..n {
            for j in i + 1..n {
                let d: Vec<f64> = sets.iter().map(|p| (p[i] - p[j]).length()).collect();
                let (lo, hi) = d.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), &v| (lo.min(v), hi.max(v)));
                // 1 cm: two points at one place say nothing of the scale
                if hi - lo < 1e-6 && lo > 0.01 {
                    pairs.push((i, j, lo));
                }
            }
        }
        pairs
    }

    /// Camera-frame positions of the metric keypoints (the ADD set).
    pub fn metric_points_cam(&self, t_cam_base: &glam::DAffine3, q: &[f64]) -> Vec<glam::DVec3> {
        let all = self.model_points_cam(t_cam_base, q);
        self.keypoints.metric.iter().map(|&i| all[i]).collect()
    }
}
