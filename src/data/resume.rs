//! A batch run's output: one JSON line per frame ([`PredictionWriter`]), streamed into
//! `OUT.partial` and flushed as it goes, moved to `OUT` when the run completes; and
//! resuming a run that was killed: the lines it left are kept, a last line cut short is
//! dropped, and the run goes on appending from there.
//!
//! Every batch command (`lift`, `detect`, `estimate`) writes this way. A run started with
//! `resume` reads the lines already there ([`Done`]), skips their frames, and takes
//! whatever an online tracker carries from the last of them, so that a resumed run writes
//! the same lines as one that was never stopped.

use super::preds::Prediction;
use anyhow::{bail, Context, Result};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// How a batch run writes its lines.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct OutputOptions {
    /// Keep the lines of a killed (or finished) run and go on from there.
    pub resume: bool,
    /// Write each frame's time per stage (`ms`); off, lines are byte-identical between runs.
    pub timings: bool,
    /// One file per sequence folder under the output folder instead of one file
    /// ([`super::batch_output`]).
    pub per_sequence: bool,
    /// The share of the input's sequences this run takes ([`super::shard`]).
    pub shard: super::shard::Shard,
}

/// The lines of an earlier run of the same command, by frame name.
#[derive(Debug, Default)]
pub struct Done {
    /// Where they were read from (for messages).
    path: PathBuf,
    lines: HashMap<String, String>,
}

#[derive(Deserialize)]
struct FrameName {
    frame: String,
}

impl Done {
    /// The raw JSON line of `frame`, when the earlier run wrote it.
    pub fn raw(&self, frame: &str) -> Option<&str> {
        self.lines.get(frame).map(String::as_str)
    }

    /// The line of `frame` as `T`, when the earlier run wrote it.
    pub fn get<T: DeserializeOwned>(&self, frame: &str) -> Result<Option<T>> {
        match self.raw(frame) {
            None => Ok(None),
            Some(line) => super::fields::from_json(line).map(Some).with_context(|| format!("{}: frame {frame:?}: not a line this command writes", self.path.display())),
        }
    }

    pub fn contains(&self, frame: &str) -> bool {
        self.lines.contains_key(frame)
    }

    pub fn len(&self) -> usize {
        self.lines.len()
    }

    pub fn is_empty(&self) -> bool {
        self.lines.is_empty()
    }

    /// Every frame of the earlier run must be a frame of this one (the same input).
    pub fn check_frames<'a>(&self, frames: impl IntoIterator<Item = &'a str>) -> Result<()> {
        let known: std::collections::HashSet<&str> = frames.into_iter().collect();
        if let Some(f) = self.lines.keys().find(|f| !known.contains(f.as_str())) {
            bail!("{}: has a line for frame {f:?}, which this input does not have: not a run of the same input (remove the file to start again)", self.path.display());
        }
        Ok(())
    }
}

/// Appends prediction lines, one write and one flush per line, so that a killed run keeps
/// every line it finished.
#[derive(Debug)]
pub struct PredictionWriter {
    path: PathBuf,
    file: std::fs::File,
    /// Where [`PredictionWriter::finish`] moves the file (for [`PredictionWriter::staged`]).
    dest: Option<PathBuf>,
}

impl PredictionWriter {
    /// Writes to `OUT.partial` (lines flushed as they come, so a killed run keeps them);
    /// [`PredictionWriter::finish`] moves it to `out` when the run completes.
    pub fn staged(out: &Path) -> Result<PredictionWriter> {
        let mut w = Self::create(&partial_path(out))?;
        w.dest = Some(out.to_path_buf());
        Ok(w)
    }

    /// As [`PredictionWriter::staged`], appending to an `OUT.partial` a killed run left
    /// (see [`open_output`]).
    pub fn staged_append(out: &Path) -> Result<PredictionWriter> {
        let mut w = Self::append(&partial_path(out))?;
        w.dest = Some(out.to_path_buf());
        Ok(w)
    }

    /// Closes the file and, when staged, moves it into place. The lines reach the disk
    /// before the rename, as in [`crate::util::write_atomic`], so that after a crash a file
    /// under its final name is whole (a shared folder's readers take its presence to mean
    /// the sequence is done).
    pub fn finish(self) -> Result<()> {
        let PredictionWriter { path, file, dest } = self;
        if dest.is_some() {
            file.sync_all().with_context(|| format!("{}: cannot write", path.display()))?;
        }
        drop(file);
        match dest {
            Some(d) => std::fs::rename(&path, &d).with_context(|| format!("{}: cannot move into place", d.display())),
            None => Ok(()),
        }
    }

    /// Starts a new file (an existing one is emptied).
    pub fn create(path: &Path) -> Result<PredictionWriter> {
        Self::open(path, false)
    }

    /// Appends to a file (created when absent), e.g. to resume a killed run.
    pub fn append(path: &Path) -> Result<PredictionWriter> {
        Self::open(path, true)
    }

    fn open(path: &Path, append: bool) -> Result<PredictionWriter> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create folder", dir.display()))?;
        }
        let mut opts = std::fs::OpenOptions::new();
        if append {
            opts.append(true).create(true);
        } else {
            opts.write(true).create(true).truncate(true);
        }
        let file = opts.open(path).with_context(|| format!("{}: cannot open for writing", path.display()))?;
        Ok(PredictionWriter { path: path.to_path_buf(), file, dest: None })
    }

    pub fn write(&mut self, p: &Prediction) -> Result<()> {
        p.check_finite().with_context(|| format!("{}: not written", self.path.display()))?;
        self.write_line(p)
    }

    /// Any serialisable line (e.g. the detector's keypoint lines), flushed.
    pub fn write_line<T: Serialize>(&mut self, p: &T) -> Result<()> {
        let mut line = serde_json::to_vec(p).context("cannot encode a line")?;
        line.push(b'\n');
        // One write_all of the whole line: a kill leaves at most one partial last line.
        self.file
            .write_all(&line)
            .and_then(|_| self.file.flush())
            .with_context(|| format!("{}: cannot write", self.path.display()))
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}
/// `OUT.partial`, where a run's lines stream before the finished file moves to `OUT`.
pub fn partial_path(out: &Path) -> PathBuf {
    PathBuf::from(format!("{}.partial", out.display()))
}

/// Opens a batch run's output. Without `resume` the run starts afresh; with it, the lines of
/// `OUT.partial` (or of a finished `OUT`) are kept and returned, a last line cut short by a
/// kill is cut off, and new lines are appended.
pub fn open_output(out: &Path, resume: bool) -> Result<(PredictionWriter, Done)> {
    let partial = partial_path(out);
    if !resume {
        return Ok((PredictionWriter::staged(out)?, Done::default()));
    }
    if !partial.exists() && out.exists() {
        // a finished run: every frame is skipped, and the file moves back at the end
        std::fs::rename(out, &partial).with_context(|| format!("{}: cannot reopen to resume", out.display()))?;
    }
    let mut done = Done { path: partial.clone(), lines: HashMap::new() };
    if partial.exists() {
        let bytes = std::fs::read(&partial).with_context(|| format!("{}: cannot read to resume", partial.display()))?;
        let mut keep = 0usize; // bytes of whole lines
        for (i, piece) in bytes.split_inclusive(|&b| b == b'\n').enumerate() {
            if piece.last() != Some(&b'\n') {
                break; // the kill cut this line short
            }
            let text = std::str::from_utf8(piece).with_context(|| format!("{}: line {}: not UTF-8", partial.display(), i + 1))?.trim_end();
            if !text.is_empty() {
                let name: FrameName = serde_json::from_str(text).with_context(|| format!("{}: line {}: expected a JSON line with a \"frame\" name", partial.display(), i + 1))?;
                if done.lines.insert(name.frame.clone(), text.to_string()).is_some() {
                    bail!("{}: line {}: frame {:?} appears twice", partial.display(), i + 1, name.frame);
                }
            }
            keep += piece.len();
        }
        if keep < bytes.len() {
            let f = std::fs::OpenOptions::new().write(true).open(&partial).with_context(|| format!("{}: cannot open to resume", partial.display()))?;
            f.set_len(keep as u64).with_context(|| format!("{}: cannot cut off the unfinished last line", partial.display()))?;
        }
    }
    Ok((PredictionWriter::staged_append(out)?, done))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cut_last_line_is_dropped_and_whole_ones_kept() {
        let dir = std::env::temp_dir().join(format!("robokeygen-resume-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let out = dir.join("preds.jsonl");
        std::fs::write(partial_path(&out), "{\"frame\":\"a\",\"ok\":true}\n\n{\"frame\":\"b\",\"ok\":false}\n{\"frame\":\"c\",\"o").unwrap();
        let (mut w, done) = open_output(&out, true).unwrap();
        assert_eq!(done.len(), 2);
        assert!(done.contains("a") && done.contains("b") && !done.contains("c"));
        assert!(done.check_frames(["a", "b", "c"]).is_ok());
        assert!(done.check_frames(["a", "c"]).unwrap_err().to_string().contains("\"b\""));
        w.write_line(&serde_json::json!({"frame": "c"})).unwrap();
        w.finish().unwrap();
        let text = std::fs::read_to_string(&out).unwrap();
        assert_eq!(text, "{\"frame\":\"a\",\"ok\":true}\n\n{\"frame\":\"b\",\"ok\":false}\n{\"frame\":\"c\"}\n");
        // a finished file resumes too: nothing is lost
        let (w, done) = open_output(&out, true).unwrap();
        assert_eq!(done.len(), 3);
        w.finish().unwrap();
        assert_eq!(std::fs::read_to_string(&out).unwrap(), text);
        // a corrupt whole line is an error naming the file and line
        std::fs::write(partial_path(&out), "{\"frame\":\"a\"}\nnot json\n").unwrap();
        let e = open_output(&out, true).unwrap_err();
        assert!(format!("{e:#}").contains("line 2"), "{e:#}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
