//! Resolution of `package://NAME/...` URIs, as ROS does it.

use anyhow::{bail, Result};
use std::path::{Path, PathBuf};

/// Maps package names (or name prefixes with slashes, e.g.
/// `example-robot-data/robots/panda_description`) to directories.
#[derive(Debug, Clone, Default)]
pub struct PackageMap {
    entries: Vec<(String, PathBuf)>,
    search_path: Vec<PathBuf>,
}

impl PackageMap {
    /// An empty map that also searches `ROS_PACKAGE_PATH` (each entry a folder that
    /// contains package folders, or is one).
    pub fn from_env() -> PackageMap {
        let search_path = std::env::var_os("ROS_PACKAGE_PATH")
            .map(|v| std::env::split_paths(&v).collect())
            .unwrap_or_default();
        PackageMap { entries: Vec::new(), search_path }
    }

    /// Adds `NAME=DIR` as given on the command line (`--package NAME=DIR`).
    pub fn add_spec(&mut self, spec: &str) -> Result<()> {
        let Some((name, dir)) = spec.split_once('=') else {
            bail!("--package {spec:?}: expected NAME=DIR");
        };
        if name.is_empty() || dir.is_empty() {
            bail!("--package {spec:?}: expected NAME=DIR with both parts non-empty");
        }
        self.add(name.trim_matches('/'), PathBuf::from(dir));
        Ok(())
    }

    pub fn add(&mut self, name: &str, dir: PathBuf) {
        self.entries.push((name.to_string(), dir));
    }

    /// Resolves a mesh filename from a URDF in `urdf_dir`: `package://` through the map
    /// (longest matching prefix wins, then `ROS_PACKAGE_PATH`), `file://` and plain paths
    /// relative to the URDF.
    pub fn resolve(&self, uri: &str, urdf_dir: &Path) -> Result<PathBuf> {
        if let Some(rest) = uri.strip_prefix("package://") {
            let best = self
                .entries
                .iter()
                .filter(|(name, _)| rest == name || rest.starts_with(&format!("{name}/")))
                .max_by_key(|(name, _)| name.len());
            if let Some((name, dir)) = best {
                let tail = rest[name.len()..].trim_start_matches('/');
                return Ok(dir.join(tail));
            }
            let (pkg, tail) = rest.split_once('/').unwrap_or((rest, ""));
            for root in &self.search_path {
                for cand in [root.join(pkg), root.clone()] {
                    let is_pkg = cand.file_name().map(|f| f == pkg).unwrap_or(false);
                    if is_pkg && cand.is_dir() {
                        return Ok(cand.join(tail));
                    }
                }
            }
            bail!(
                "mesh {uri:?}: package {pkg:?} is not known; pass --package {pkg}=DIR \
                 or add its parent folder to ROS_PACKAGE_PATH"
            );
        }
        let plain = uri.strip_prefix("file://").unwrap_or(uri);
        let p = Path::new(plain);
        Ok(if p.is_absolute() { p.to_path_buf() } else { urdf_dir.join(p) })
    }
}
