//! Joint readings recorded beside a video (`calibrate` / `adapt --joints FILE`): a time
//! series of joint positions, matched to each frame by its `timestamp` (seconds, in the
//! frame file) and interpolated linearly between the two readings around it.
//!
//! Two spellings:
//! - CSV: a header `time,<joint>,<joint>,...` naming every joint the robot estimates (any
//!   order), then one row of numbers per reading;
//! - JSON lines: `{"time": t, "name": [...], "position": [...]}` (a ROS JointState's
//!   fields) or `{"time": t, "joints": {"<joint>": position, ...}}`.
//!
//! Times must increase. Joints the robot does not have, a robot joint the file lacks, a row
//! of the wrong length, and a frame outside the readings' span are errors naming the file.

use super::dream::DreamFrame;
use crate::robot::RobotModel;
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

/// Where each frame's joints come from.
#[derive(Debug, Clone)]
pub enum JointSource {
    /// Each frame file's own `sim_state.joints`.
    Dataset,
    /// A recorded time series, matched by the frames' timestamps.
    Log(JointLog),
}

impl JointSource {
    /// `dataset`, or a joint file read for `robot`.
    pub fn parse(arg: &str, robot: &RobotModel) -> Result<JointSource> {
        if arg == "dataset" {
            return Ok(JointSource::Dataset);
        }
        if arg == "none" {
            bail!("--joints none: this needs joint readings (`dataset`, or a file of them)");
        }
        Ok(JointSource::Log(JointLog::read(Path::new(arg), robot)?))
    }

    /// The frame's joints in the robot's DOF order.
    pub fn joints(&self, robot: &RobotModel, frame: &DreamFrame, path: &Path) -> Result<Vec<f64>> {
        match self {
            JointSource::Dataset => crate::lift::frame_joints(robot, frame, path),
            JointSource::Log(log) => {
                let t = frame_time(frame).with_context(|| format!("{}: no `timestamp` (seconds); --joints {} matches frames to readings by time", path.display(), log.path.display()))?;
                log.at(t).with_context(|| format!("{}: timestamp {t}", path.display()))
            }
        }
    }
}

/// A frame's `timestamp` field, seconds.
pub fn frame_time(frame: &DreamFrame) -> Option<f64> {
    frame.extra.get("timestamp").and_then(|v| v.as_f64())
}

/// Readings in time order, each in the robot's DOF order.
#[derive(Debug, Clone)]
pub struct JointLog {
    pub path: PathBuf,
    pub times: Vec<f64>,
    pub rows: Vec<Vec<f64>>,
    /// How far outside the readings' span a frame may lie: half their median interval.
    pub slack: f64,
}

impl JointLog {
    pub fn read(path: &Path, robot: &RobotModel) -> Result<JointLog> {
        let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read the joint readings", path.display()))?;
        let dofs = robot.chain.dof_names();
        let json = path.extension().is_some_and(|e| e == "jsonl" || e == "json") || text.trim_start().starts_with('{');
        let (times, rows) = if json { parse_jsonl(&text, path, &dofs)? } else { parse_csv(&text, path, &dofs)? };
        if times.len() < 2 {
            bail!("{}: {} reading(s); expected at least 2 (a time series)", path.display(), times.len());
        }
        if let Some(i) = (1..times.len()).find(|&i| times[i] <= times[i - 1]) {
            bail!("{}: reading {} (time {}) is not after the one before it (time {}); expected increasing times", path.display(), i + 1, times[i], times[i - 1]);
        }
        let mut gaps: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
        gaps.sort_by(f64::total_cmp);
        let slack = 0.5 * gaps[gaps.len() / 2];
        Ok(JointLog { path: path.to_path_buf(), times, rows, slack })
    }

    /// The joints at time `t`, interpolated linearly; a time outside the readings' span by
    /// more than half the median interval between readings is an error.
    pub fn at(&self, t: f64) -> Result<Vec<f64>> {
        let (first, last) = (self.times[0], self.times[self.times.len() - 1]);
        if !t.is_finite() || t < first - self.slack || t > last + self.slack {
            bail!("{}: the readings cover {first} to {last} s; this frame is outside them", self.path.display());
        }
        let i = self.times.partition_point(|&x| x <= t);
        if i == 0 {
            return Ok(self.rows[0].clone());
        }
        if i == self.times.len() {
            return Ok(self.rows[i - 1].clone());
        }
        let w = (t - self.times[i - 1]) / (self.times[i] - self.times[i - 1]);
        Ok(self.rows[i - 1].iter().zip(&self.rows[i]).map(|(a, b)| a + w * (b - a)).collect())
    }
}

/// For each robot DOF, its index among `names`; names the robot lacks and DOFs the file
/// lacks are errors.
fn columns(names: &[String], dofs: &[String], path: &Path, what: &str) -> Result<Vec<usize>> {
    if let Some(n) = names.iter().find(|n| !dofs.contains(n)) {
        bail!("{}: {what}: {n:?} is not a joint of the robot; expected the names {dofs:?}", path.display());
    }
    dofs.iter()
        .map(|d| names.iter().position(|n| n == d).with_context(|| format!("{}: {what}: the joint {d:?} is missing; expected the names {dofs:?}", path.display())))
        .collect()
}

fn parse_csv(text: &str, path: &Path, dofs: &[String]) -> Result<(Vec<f64>, Vec<Vec<f64>>)> {
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let (_, header) = lines.next().with_context(|| format!("{}: empty; expected a CSV header `time,<joint>,...`", path.display()))?;
    let names: Vec<String> = header.split(',').map(|s| s.trim().to_string()).collect();
    if names.first().map(String::as_str) != Some("time") {
        bail!("{}: line 1: the first column is {:?}; expected `time` (seconds), then one column per joint", path.display(), names.first().cloned().unwrap_or_default());
    }
    let cols = columns(&names[1..], dofs, path, "header")?;
    let (mut times, mut rows) = (Vec::new(), Vec::new());
    for (i, line) in lines {
        let vals: Vec<&str> = line.split(',').map(str::trim).collect();
        if vals.len() != names.len() {
            bail!("{}: line {}: {} values; the header names {}", path.display(), i + 1, vals.len(), names.len());
        }
        let nums: Vec<f64> = vals
            .iter()
            .enumerate()
            .map(|(c, v)| v.parse::<f64>().ok().filter(|x| x.is_finite()).with_context(|| format!("{}: line {}: column {:?}: {v:?} is not a number", path.display(), i + 1, names[c])))
            .collect::<Result<_>>()?;
        times.push(nums[0]);
        rows.push(cols.iter().map(|&c| nums[1 + c]).collect());
    }
    Ok((times, rows))
}

fn parse_jsonl(text: &str, path: &Path, dofs: &[String]) -> Result<(Vec<f64>, Vec<Vec<f64>>)> {
    let (mut times, mut rows) = (Vec::new(), Vec::new());
    for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let at = format!("line {}", i + 1);
        let v: serde_json::Value = serde_json::from_str(line).with_context(|| format!("{}: {at}: not JSON", path.display()))?;
        let t = v.get("time").and_then(|t| t.as_f64()).with_context(|| format!("{}: {at}: `time`: expected seconds (a number)", path.display()))?;
        let (names, pos): (Vec<String>, Vec<f64>) = if let Some(map) = v.get("joints").and_then(|j| j.as_object()) {
            map.iter().map(|(k, x)| (k.clone(), x.as_f64().unwrap_or(f64::NAN))).unzip()
        } else {
            let names: Vec<String> = v.get("name").and_then(|n| n.as_array()).with_context(|| format!("{}: {at}: expected `name` and `position` arrays or a `joints` object", path.display()))?.iter().map(|n| n.as_str().unwrap_or_default().to_string()).collect();
            let pos: Vec<f64> = v.get("position").and_then(|p| p.as_array()).with_context(|| format!("{}: {at}: `position`: expected an array of numbers", path.display()))?.iter().map(|x| x.as_f64().unwrap_or(f64::NAN)).collect();
            if names.len() != pos.len() {
                bail!("{}: {at}: {} names and {} positions; expected one position per name", path.display(), names.len(), pos.len());
            }
            (names, pos)
        };
        if let Some((n, _)) = names.iter().zip(&pos).find(|(_, x)| !x.is_finite()) {
            bail!("{}: {at}: joint {n:?}: expected a number", path.display());
        }
        let cols = columns(&names, dofs, path, &at)?;
        times.push(t);
        rows.push(cols.iter().map(|&c| pos[c]).collect());
    }
    Ok((times, rows))
}
