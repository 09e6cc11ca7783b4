//! Where a batch run's lines go: one file (`--out FILE`, the default) or, with
//! `--per-sequence`, one file per sequence folder under `--out DIR` (`DIR/seq0000.jsonl`,
//! ...): the layout that shards (`--shard I/N`, [`super::shard`]) write into one shared
//! folder, each its own sequences' files. [`merge_sequence_outputs`] joins such a folder
//! into the one file the unsharded run writes.
//!
//! Each file streams into `FILE.partial` and moves into place when its last line is
//! written ([`super::resume`]), so a folder shared by many machines never holds a
//! half-written `.jsonl`: a sequence's file is there whole or not at all.

use super::dream::Dataset;
use super::resume::{partial_path, OutputOptions};
use anyhow::{bail, Context, Result};
use serde::Deserialize;
use std::ops::Range;
use std::path::{Path, PathBuf};

/// One output file of a run and the sequences (indexes in input order) whose lines it holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OutputFile {
    pub path: PathBuf,
    pub sequences: Range<usize>,
}

/// The file of sequence `name` (its folder relative to the input, '/' separators) under `dir`.
pub fn sequence_output(dir: &Path, name: &str) -> PathBuf {
    dir.join(format!("{name}.jsonl"))
}

/// The files a run over sequences named `names` (folders relative to the input; "" for
/// frames in the input folder itself) writes: `out` holding this shard's sequences, or,
/// with `per_sequence`, one file per sequence of the shard under the folder `out`. Without
/// `resume`, an unfinished file of an earlier run is never overwritten.
pub fn output_files(out: &Path, names: &[String], opts: &OutputOptions) -> Result<Vec<OutputFile>> {
    let mine = opts.shard.range(names.len());
    if !opts.per_sequence {
        return Ok(vec![OutputFile { path: out.to_path_buf(), sequences: mine }]);
    }
    if out.is_file() {
        bail!("{}: is a file; with --per-sequence, --out names a folder (one file per sequence goes under it)", out.display());
    }
    if names.iter().any(String::is_empty) {
        bail!("--per-sequence: the input folder holds frames itself; expected a folder of sequence folders (as `synth` writes them: seq0000/, seq0001/, ...)");
    }
    let files: Vec<OutputFile> = mine.map(|s| OutputFile { path: sequence_output(out, &names[s]), sequences: s..s + 1 }).collect();
    if !opts.resume {
        if let Some(f) = files.iter().find(|f| partial_path(&f.path).exists()) {
            bail!("{}: lines of an unfinished run are here; pass --resume to go on from them, or remove the file to start again", partial_path(&f.path).display());
        }
    }
    Ok(files)
}

#[derive(Deserialize)]
struct FrameName {
    frame: String,
}

/// What [`merge_sequence_outputs`] joined.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MergeReport {
    pub sequences: usize,
    pub lines: usize,
}

/// Joins the per-sequence files under `dir` (of a `--per-sequence` run over `ds`, sharded or
/// not) into `out`, in input order: the file the unsharded one-file run writes, line for
/// line. Every sequence's file must be there, finished, with one line per frame of its
/// sequence in frame order; `out` is written atomically.
pub fn merge_sequence_outputs(ds: &Dataset, dir: &Path, out: &Path) -> Result<MergeReport> {
    let mut text = String::new();
    let mut lines = 0usize;
    for (s, seq) in ds.sequences.iter().enumerate() {
        let name = ds.sequence_name(s);
        if name.is_empty() {
            bail!("{}: holds frames itself; a per-sequence folder has one file per sequence folder", ds.root.display());
        }
        let file = sequence_output(dir, &name);
        if !file.is_file() {
            if partial_path(&file).is_file() {
                bail!("{}: unfinished (its shard was stopped or is still running): run that shard again with --resume", partial_path(&file).display());
            }
            bail!("{}: missing: no run wrote sequence {name:?} of {} yet (expected one file per sequence)", file.display(), ds.root.display());
        }
        let body = std::fs::read_to_string(&file).with_context(|| format!("{}: cannot read", file.display()))?;
        let got: Vec<&str> = body.lines().collect();
        if got.len() != seq.frames.len() {
            bail!("{}: {} lines; sequence {name:?} has {} frames (expected one line per frame)", file.display(), got.len(), seq.frames.len());
        }
        for (i, (line, fr)) in got.iter().zip(&seq.frames).enumerate() {
            let f: FrameName = serde_json::from_str(line).with_context(|| format!("{}: line {}: expected a JSON line with a \"frame\" name", file.display(), i + 1))?;
            if f.frame != fr.name {
                bail!("{}: line {} is frame {:?}; expected {:?} (not a run over {})", file.display(), i + 1, f.frame, fr.name, ds.root.display());
            }
            text.push_str(line);
            text.push('\n');
        }
        lines += got.len();
    }
    crate::util::write_atomic(out, text.as_bytes())?;
    Ok(MergeReport { sequences: ds.sequences.len(), lines })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::shard::Shard;

    fn names(n: usize) -> Vec<String> {
        (0..n).map(|s| format!("seq{s:04}")).collect()
    }

    #[test]
    fn per_sequence_files_follow_the_shard() {
        let out = Path::new("/nonexistent/out");
        let opts = |shard: Shard, per_sequence: bool| OutputOptions { per_sequence, shard, ..Default::default() };
        assert_eq!(output_files(out, &names(4), &opts(Shard::ALL, false)).unwrap(), vec![OutputFile { path: out.into(), sequences: 0..4 }]);
        assert_eq!(output_files(out, &names(4), &opts(Shard::new(2, 3).unwrap(), false)).unwrap(), vec![OutputFile { path: out.into(), sequences: 2..4 }]);
        let f = output_files(out, &names(4), &opts(Shard::new(2, 3).unwrap(), true)).unwrap();
        assert_eq!(f.iter().map(|f| f.path.clone()).collect::<Vec<_>>(), [out.join("seq0002.jsonl"), out.join("seq0003.jsonl")]);
        assert_eq!(f[1].sequences, 3..4);
        // frames in the input folder itself have no sequence folder to name their file
        let e = output_files(out, &[String::new()], &opts(Shard::ALL, true)).unwrap_err();
        assert!(format!("{e:#}").contains("folder of sequence folders"), "{e:#}");
    }
}
