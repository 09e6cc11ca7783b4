//! Finding the sequences and frames of a DREAM folder.

use super::read_camera_settings;
use crate::camera::Intrinsics;
use anyhow::{bail, Context, Result};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

// ---------------------------------------------------------------------------------------
// Dataset scanning.

/// One frame file of a dataset.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameRef {
    /// Path relative to the dataset root, no extension, '/' separators, e.g. "seq00/000012".
    pub name: String,
    pub path: PathBuf,
}

/// A folder that holds frames, with the intrinsics that apply to it.
#[derive(Debug, Clone)]
pub struct Sequence {
    pub dir: PathBuf,
    pub intrinsics: Intrinsics,
    /// Sorted by name.
    pub frames: Vec<FrameRef>,
}

#[derive(Debug, Clone)]
pub struct Dataset {
    pub root: PathBuf,
    /// Sorted by folder.
    pub sequences: Vec<Sequence>,
}

impl Dataset {
    /// Every frame in order, with its sequence.
    pub fn frames(&self) -> impl Iterator<Item = (&Sequence, &FrameRef)> {
        self.sequences.iter().flat_map(|s| s.frames.iter().map(move |f| (s, f)))
    }

    pub fn len(&self) -> usize {
        self.sequences.iter().map(|s| s.frames.len()).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Sequence `s`'s folder relative to the root, '/' separators ("" for the root itself):
    /// the prefix of its frames' names, and the name of its file in a per-sequence output.
    pub fn sequence_name(&self, s: usize) -> String {
        let rel = self.sequences[s].dir.strip_prefix(&self.root).unwrap_or(Path::new(""));
        rel.components().map(|c| c.as_os_str().to_string_lossy().into_owned()).collect::<Vec<_>>().join("/")
    }

    pub fn sequence_names(&self) -> Vec<String> {
        (0..self.sequences.len()).map(|s| self.sequence_name(s)).collect()
    }

    /// How many frames come before each sequence (a frame's number in the whole input, from
    /// which runs seed its sampler noise, is this plus its index plus one).
    pub fn frames_before(&self) -> Vec<usize> {
        self.sequences.iter().scan(0, |n, s| {
            let before = *n;
            *n += s.frames.len();
            Some(before)
        }).collect()
    }
}

pub const CAMERA_SETTINGS: &str = "_camera_settings.json";

/// Folder depth past which scanning stops (a guard against symlink loops).
const MAX_DEPTH: usize = 32;

/// A frame file: `*.json` whose name starts with a digit.
fn is_frame_file(name: &str) -> bool {
    name.ends_with(".json") && name.chars().next().is_some_and(|c| c.is_ascii_digit())
}

/// Finds every folder under `root` (root included) that holds frame files. A sequence's
/// intrinsics come from its own `_camera_settings.json`, else from the nearest ancestor's
/// (up to the root). Hidden entries (names starting with '.') are skipped. Frames and
/// sequences are in byte order of their names, so the order does not depend on the file
/// system.
pub fn scan_dataset(root: &Path) -> Result<Dataset> {
    if !root.is_dir() {
        bail!("{}: not a folder; expected a DREAM dataset folder", root.display());
    }
    let mut found: Vec<(PathBuf, Option<PathBuf>, Vec<FrameRef>)> = Vec::new();
    visit(root, root, None, 0, &mut found)?;
    let mut cache: HashMap<PathBuf, Intrinsics> = HashMap::new();
    let mut sequences = Vec::new();
    for (dir, cam, mut frames) in found {
        let cam = cam.with_context(|| {
            format!(
                "{}: holds frames but neither it nor a parent folder up to {} has a {CAMERA_SETTINGS}",
                dir.display(),
                root.display()
            )
        })?;
        let intrinsics = match cache.get(&cam) {
            Some(k) => *k,
            None => {
                let k = read_camera_settings(&cam)?;
                cache.insert(cam.clone(), k);
                k
            }
        };
        frames.sort_by(|a, b| a.name.cmp(&b.name));
        sequences.push(Sequence { dir, intrinsics, frames });
    }
    sequences.sort_by(|a, b| a.dir.cmp(&b.dir));
    if sequences.is_empty() {
        bail!(
            "{}: no frames found; expected NNNNNN.json frame files (in this folder or below) and a {CAMERA_SETTINGS}",
            root.display()
        );
    }
    Ok(Dataset { root: root.to_path_buf(), sequences })
}

fn visit(
    root: &Path,
    dir: &Path,
    inherited: Option<PathBuf>,
    depth: usize,
    found: &mut Vec<(PathBuf, Option<PathBuf>, Vec<FrameRef>)>,
) -> Result<()> {
    if depth > MAX_DEPTH {
        bail!("{}: folders nested deeper than {MAX_DEPTH} levels (a symlink loop?)", dir.display());
    }
    let mut entries: Vec<(String, PathBuf)> = Vec::new();
    for e in std::fs::read_dir(dir).with_context(|| format!("{}: cannot list the folder", dir.display()))? {
        let e = e.with_context(|| format!("{}: cannot list the folder", dir.display()))?;
        let name = e.file_name().to_string_lossy().into_owned();
        if !name.starts_with('.') {
            entries.push((name, e.path()));
        }
    }
    entries.sort();
    let own = dir.join(CAMERA_SETTINGS);
    let cam = if own.is_file() { Some(own) } else { inherited };
    let rel_dir = dir.strip_prefix(root).unwrap_or(Path::new(""));
    let prefix: Vec<String> = rel_dir.components().map(|c| c.as_os_str().to_string_lossy().into_owned()).collect();
    let mut frames = Vec::new();
    let mut subdirs = Vec::new();
    for (name, path) in entries {
        if path.is_dir() {
            subdirs.push(path);
        } else if is_frame_file(&name) && path.is_file() {
            let stem = &name[..name.len() - ".json".len()];
            let mut parts = prefix.clone();
            parts.push(stem.to_string());
            frames.push(FrameRef { name: parts.join("/"), path });
        }
    }
    if !frames.is_empty() {
        found.push((dir.to_path_buf(), cam.clone(), frames));
    }
    for sub in subdirs {
        visit(root, &sub, cam.clone(), depth + 1, found)?;
    }
    Ok(())
}

/// The frame's image, if one is present: `NNNNNN.rgb.jpg`, `.rgb.png`, `.jpg`, `.png`.
pub fn image_path(frame: &FrameRef) -> Option<PathBuf> {
    let dir = frame.path.parent()?;
    let stem = frame.path.file_stem()?.to_string_lossy().into_owned();
    ["rgb.jpg", "rgb.png", "jpg", "png"]
        .iter()
        .map(|ext| dir.join(format!("{stem}.{ext}")))
        .find(|p| p.is_file())
}

