//! The per-robot keypoint file: lifting keypoints (name, link, offset) and metric
//! keypoints (link origins), merged into the distinct "model points" that the networks lift.

use super::Chain;
use anyhow::{bail, Context, Result};
use glam::DVec3;
use serde::Deserialize;
use std::path::Path;

/// `robot.json` as written on disk.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotFile {
    /// URDF path relative to the robot directory.
    pub urdf: String,
    pub lifting: Vec<KeypointDef>,
    pub metric: Vec<KeypointDef>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeypointDef {
    pub name: String,
    pub link: String,
    /// Offset in the link frame, metres (zero when absent: the link origin).
    #[serde(default)]
    pub offset: [f64; 3],
    /// Name of an earlier keypoint that is the same point in space; it counts once.
    #[serde(default)]
    pub same_as: Option<String>,
    /// Offset on the same link of the point's look-alike, one an image cannot tell from it
    /// (the two ends of a joint's axis, a flange's opposite corners): `eval-2d` counts the
    /// far-off detections of the point that sit there (the fits do not use it;
    /// docs/design-detect.md, "Twins").
    #[serde(default)]
    pub twin: Option<[f64; 3]>,
}

/// One distinct point the lifting model predicts; `names[0]` is its own name, the others
/// are aliases under which datasets may carry it (e.g. `kp00` = `panda_link0`).
#[derive(Debug, Clone)]
pub struct ModelPoint {
    pub names: Vec<String>,
    pub link: usize,
    pub offset: DVec3,
    /// The look-alike's offset on `link` ([`KeypointDef::twin`]).
    pub twin: Option<DVec3>,
}

#[derive(Debug, Clone)]
pub struct KeypointSet {
    pub points: Vec<ModelPoint>,
    /// Model-point index of each lifting keypoint, in file order.
    pub lifting: Vec<usize>,
    /// Model-point index of each metric keypoint, in file order.
    pub metric: Vec<usize>,
    /// Metric keypoint names in file order (the names ADD and outputs use).
    pub metric_names: Vec<String>,
}

impl KeypointSet {
    pub fn from_file(file: &RobotFile, chain: &Chain, path: &Path) -> Result<KeypointSet> {
        let f = path.display();
        let mut points: Vec<ModelPoint> = Vec::new();
        let place = |def: &KeypointDef, field: &str, points: &mut Vec<ModelPoint>| -> Result<usize> {
            if points.iter().any(|p| p.names.contains(&def.name)) {
                bail!("{f}: {field} keypoint {:?}: the name is used twice", def.name);
            }
            let link = chain.link_index(&def.link).with_context(|| {
                format!("{f}: {field} keypoint {:?}: link {:?} is not a link of the URDF", def.name, def.link)
            })?;
            if def.offset.iter().any(|v| !v.is_finite()) {
                bail!("{f}: {field} keypoint {:?} offset: expected finite numbers", def.name);
            }
            if def.twin.is_some_and(|t| t.iter().any(|v| !v.is_finite())) {
                bail!("{f}: {field} keypoint {:?} twin: expected finite numbers", def.name);
            }
            if let Some(other) = &def.same_as {
                if def.twin.is_some() {
                    bail!("{f}: {field} keypoint {:?}: a twin belongs to the keypoint it is the same as ({other:?}), not to its alias", def.name);
                }
                let i = points.iter().position(|p| p.names.contains(other)).with_context(|| {
                    format!("{f}: {field} keypoint {:?} same_as: {other:?} is not an earlier keypoint", def.name)
                })?;
                points[i].names.push(def.name.clone());
                return Ok(i);
            }
            points.push(ModelPoint { names: vec![def.name.clone()], link, offset: DVec3::from_array(def.offset), twin: def.twin.map(DVec3::from_array) });
            Ok(points.len() - 1)
        };
        let mut lifting = Vec::new();
        for d in &file.lifting {
            lifting.push(place(d, "lifting", &mut points)?);
        }
        let mut metric = Vec::new();
        for d in &file.metric {
            metric.push(place(d, "metric", &mut points)?);
        }
        if points.is_empty() || metric.is_empty() {
            bail!("{f}: expected at least one lifting and one metric keypoint");
        }
        let set = KeypointSet {
            points,
            lifting,
            metric,
            metric_names: file.metric.iter().map(|d| d.name.clone()).collect(),
        };
        set.check_aliases(file, chain, path)?;
        Ok(set)
    }

    /// A `same_as` claim must hold in space, at every joint configuration.
    fn check_aliases(&self, file: &RobotFile, chain: &Chain, path: &Path) -> Result<()> {
        let mut probe = chain.clone();
        probe.estimate_joints_moving(&(0..chain.links.len()).collect::<Vec<_>>());
        for q in probe.probe_configurations(4) {
            let links = probe.fk(&q);
            for d in file.lifting.iter().chain(&file.metric) {
                let Some(other) = &d.same_as else { continue };
                let p = self.points.iter().find(|p| p.names.contains(other)).expect("checked");
                let a = links[p.link].transform_point3(p.offset);
                let l = probe.link_index(&d.link).expect("checked");
                let b = links[l].transform_point3(DVec3::from_array(d.offset));
                if (a - b).length() > 1e-9 {
                    bail!(
                        "{}: keypoint {:?} same_as {other:?}: the two points differ by {:.3e} m; expected the same point",
                        path.display(), d.name, (a - b).length()
                    );
                }
            }
        }
        Ok(())
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Model-point index for a keypoint name (own name or alias).
    pub fn find(&self, name: &str) -> Option<usize> {
        self.points.iter().position(|p| p.names.iter().any(|n| n == name))
    }

    /// Links the keypoints sit on.
    pub fn links(&self) -> Vec<usize> {
        self.points.iter().map(|p| p.link).collect()
    }
}
