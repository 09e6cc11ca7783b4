//! Lifting a whole DREAM folder: frames in batches (single-frame) or in order per folder
//! (online), one prediction line per frame, failures recorded and skipped.

use super::{frame_input, frame_joints, FrameInput, Lifted, Lifter, Mode, StageTimes, TrackState};
use crate::data::dream::{read_frame, scan_dataset, FrameRef, LengthUnit, Sequence};
use crate::data::batch_output::output_files;
use crate::data::preds::Prediction;
use crate::data::resume::{open_output, OutputOptions};
use crate::gpu::stop_on_device_loss;
use crate::robot::RobotModel;
use anyhow::{Context, Result};
use std::path::Path;

/// What a dataset run needs besides the lifter.
pub struct DatasetRun<'a> {
    pub dataset: &'a Path,
    pub out: &'a Path,
    pub units: LengthUnit,
    /// Model points this run may use.
    pub mask: &'a [bool],
    /// Frames per batch in single-frame mode.
    pub batch: usize,
    /// Take the joint angles from the dataset (`sim_state.joints`): only the pose is estimated.
    pub known_joints: bool,
    pub output: OutputOptions,
}

#[derive(Debug, Clone, Default)]
pub struct RunStats {
    pub frames: usize,
    pub failed: usize,
    /// Mean milliseconds per frame of each stage, and the whole run's wall time.
    pub mean_ms: Vec<(String, f64)>,
    pub wall_s: f64,
    pub nfe_per_frame: f64,
}

/// The line of one frame; `timings` keeps its time per stage.
pub fn prediction_line(robot: &RobotModel, name: &str, r: &Result<Lifted>, timings: bool) -> Prediction {
    match r {
        Ok(l) => {
            let joints = robot.chain.dof_names().into_iter().zip(l.q.iter().copied()).collect();
            let kps = robot.keypoints.metric_names.iter().cloned().zip(l.metric_cam.iter().copied()).collect();
            let mut p = Prediction::from_pose(name, &l.pose, joints, kps);
            p.spread_m = Some(l.spread_m);
            p.residual_px = Some(l.residual_px);
            p.ms = timings.then(|| l.ms.named());
            // An answer with a non-finite number in it is no answer (e.g. a pose that puts
            // the robot behind the camera): the frame is recorded as failed.
            match p.check_finite() {
                Ok(()) => p,
                Err(e) => Prediction::failed(name, &format!("no finite answer: {e:#}")),
            }
        }
        Err(e) => Prediction::failed(name, &format!("{e:#}")),
    }
}

fn read_input(robot: &RobotModel, seq: &Sequence, fr: &FrameRef, run: &DatasetRun, id: u64) -> Result<FrameInput> {
    let frame = read_frame(&fr.path, run.units)?;
    let mut input = frame_input(robot, &seq.intrinsics, &frame, run.mask, id).with_context(|| fr.path.display().to_string())?;
    if run.known_joints {
        input.joints = Some(frame_joints(robot, &frame, &fr.path)?);
    }
    Ok(input)
}

/// Lifts every frame of the dataset (of the shard's sequences, `output.shard`); lines stream
/// into `OUT.partial` (flushed per line) and move to `OUT` when the run completes (with
/// `output.per_sequence`, one such file per sequence: [`crate::data::batch_output`]). With
/// `output.resume`, frames a killed run already wrote are skipped: single-frame batches keep
/// their bounds (a batch with some lines missing runs whole, only those lines are written),
/// and online mode follows the last written line, so the result equals an unbroken run.
/// `progress` is called once per frame.
pub fn lift_dataset(lifter: &Lifter, run: &DatasetRun, mut progress: impl FnMut()) -> Result<RunStats> {
    let robot = lifter.robot;
    let ds = scan_dataset(run.dataset)?;
    let files = output_files(run.out, &ds.sequence_names(), &run.output)?;
    let before = ds.frames_before();
    let t0 = std::time::Instant::now();
    let mut stats = RunStats { frames: files.iter().flat_map(|f| f.sequences.clone()).map(|s| ds.sequences[s].frames.len()).sum(), ..Default::default() };
    let (mut sums, mut answered, mut nfe) = (StageTimes::default(), 0usize, 0usize);
    for file in &files {
        let (mut w, done) = open_output(&file.path, run.output.resume)?;
        done.check_frames(file.sequences.clone().flat_map(|s| ds.sequences[s].frames.iter().map(|f| f.name.as_str())))?;
        for s in file.sequences.clone() {
            let seq = &ds.sequences[s];
            // the frame's number in the whole input, whichever shard or file it lands in
            let mut id = before[s] as u64;
            let chunk = if lifter.opts.mode == Mode::Online { 1 } else { run.batch.max(1) };
            let mut state: Option<TrackState> = None;
            for frames in seq.frames.chunks(chunk) {
                if frames.iter().all(|fr| done.contains(&fr.name)) {
                    for fr in frames {
                        id += 1;
                        let line: Prediction = done.get(&fr.name)?.expect("checked above");
                        state = TrackState::from_line(robot, &line);
                        stats.failed += !line.ok as usize;
                        progress();
                    }
                    continue;
                }
                let inputs: Vec<(&FrameRef, Result<FrameInput>)> = frames
                    .iter()
                    .map(|fr| {
                        id += 1;
                        (fr, read_input(robot, seq, fr, run, id))
                    })
                    .collect();
                let ok: Vec<FrameInput> = inputs.iter().filter_map(|(_, r)| r.as_ref().ok().cloned()).collect();
                let prev: Vec<Option<TrackState>> = ok.iter().map(|_| state.clone()).collect();
                let mut lifted = lifter.lift(&ok, &prev).into_iter();
                for (fr, r) in inputs {
                    let res = match r {
                        Ok(_) => lifted.next().expect("one result per input"),
                        Err(e) => Err(e),
                    };
                    stop_on_device_loss(&res, &file.path)?;
                    let line = prediction_line(robot, &fr.name, &res, run.output.timings);
                    // online mode follows the written line (not the in-memory answer): a
                    // resumed run starts from exactly what an unbroken one carried
                    state = TrackState::from_line(robot, &line);
                    match (&res, line.ok) {
                        (Ok(l), true) => {
                            answered += 1;
                            nfe += l.nfe;
                            sums += l.ms;
                        }
                        _ => stats.failed += 1,
                    }
                    if !done.contains(&fr.name) {
                        w.write(&line)?;
                    }
                    progress();
                }
            }
        }
        w.finish()?;
    }
    stats.mean_ms = sums.named().into_iter().map(|(n, s)| (n, s / answered.max(1) as f64)).collect();
    stats.wall_s = t0.elapsed().as_secs_f64();
    stats.nfe_per_frame = nfe as f64 / answered.max(1) as f64;
    Ok(stats)
}

