//! Rendered RGB datasets in DREAM format: one folder per sampled sequence with
//! `NNNNNN.rgb.jpg`, `NNNNNN.mask.png`, `NNNNNN.json` and `_camera_settings.json`.
//! Runs resume: a frame whose JSON exists (written last) is complete and skipped; every
//! frame draws from its own seed, so skipping changes no other frame.

use super::randomise::{apply_sensor, encode_jpeg, Randomiser, SceneMode, Sensor};
use super::{Frame, Renderer, Scene};
use crate::data::dream::{write_camera_settings, write_frame, DreamFrame, CAMERA_SETTINGS};
use crate::data::synth_dream::view_frame;
use crate::data::synth::{sample_sequence, CameraRig, Motion, View};
use crate::detect::crop::CropBox;
use crate::robot::RobotModel;
use crate::util::write_atomic;
use anyhow::{bail, Context, Result};
use rand::SeedableRng;
use std::path::{Path, PathBuf};

/// What to render.
pub struct RgbSetSpec<'a> {
    pub rig: &'a CameraRig,
    pub motion: Motion,
    /// Camera name for `_camera_settings.json`.
    pub camera_name: &'a str,
    pub frames: usize,
    pub seq_len: usize,
    pub seed: u64,
    /// None: plain scenes (default lights, grey background, no sensor effects, quality 95).
    pub randomiser: Option<&'a Randomiser>,
    /// Whether a sequence keeps one scene (the default) or every frame draws its own.
    pub scene: SceneMode,
    /// Some: render square crops around the arm (detector training data) instead of whole images.
    pub crop: Option<CropSpec>,
}

/// Crops rendered directly: each sequence gets one square box around all its frames'
/// keypoints, and the box's own intrinsics ([`CropBox::intrinsics`]) become the folder's
/// camera. That equals cropping a full render and resizing it, without resampling.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CropSpec {
    /// Crop side, pixels.
    pub size: u32,
    /// Box side over the keypoints' extent, uniform in this range...
    pub margin: (f64, f64),
    /// ...or, with this probability, in `wide_margin` (the arm small in a wide view).
    pub wide_prob: f64,
    pub wide_margin: (f64, f64),
    /// Centre shift, uniform in +- this fraction of the side, per axis.
    pub shift: f64,
}

impl CropSpec {
    /// For detector training: 160 px renders with room for 128 px sub-crops.
    pub fn detector_default() -> CropSpec {
        CropSpec { size: 160, margin: (1.35, 1.8), wide_prob: 0.2, wide_margin: (1.8, 3.5), shift: 0.08 }
    }

    /// One random box around all the points (margin and shift drawn as the spec says).
    pub fn draw_box<R: rand::Rng>(&self, points: &[glam::DVec2], rng: &mut R) -> Result<CropBox> {
        let pick = |r: (f64, f64), rng: &mut R| if r.1 > r.0 { rng.random_range(r.0..r.1) } else { r.0 };
        let margin = if rng.random_bool(self.wide_prob.clamp(0.0, 1.0)) { pick(self.wide_margin, rng) } else { pick(self.margin, rng) };
        let Some(mut bx) = CropBox::around(points, margin) else { bail!("crop: the views have no finite keypoint") };
        bx.left += pick((-self.shift, self.shift), rng) * bx.side;
        bx.top += pick((-self.shift, self.shift), rng) * bx.side;
        Ok(bx)
    }

    /// The views re-targeted at one box around all of them.
    pub fn apply<R: rand::Rng>(&self, views: Vec<View>, rng: &mut R) -> Result<Vec<View>> {
        let all: Vec<glam::DVec2> = views.iter().flat_map(|v| v.uv.iter().copied()).collect();
        let bx = self.draw_box(&all, rng)?;
        Ok(views.into_iter().map(|v| crop_view(&bx, v, self.size)).collect())
    }
}

/// The view as an S x S crop `bx` of its image sees it: the crop's intrinsics and keypoints.
pub fn crop_view(bx: &CropBox, v: View, s: u32) -> View {
    View { intrinsics: bx.intrinsics(&v.intrinsics, s), uv: v.uv.iter().map(|p| bx.to_crop(*p, s)).collect(), ..v }
}

/// Counts of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RgbSetReport {
    pub sequences: usize,
    pub rendered: usize,
    /// Frames found complete and skipped.
    pub skipped: usize,
}

/// Keeps the crop boxes' draws apart from the scenes' (both seed from `frame_seed`).
const CROP_SALT: u64 = 0xC409_5EED;
/// Keeps a sequence's look apart from its first frame's own draws.
const SEQUENCE_SALT: u64 = 0x5E0_5CE4E;

/// splitmix64: independent seeds from (seed, sequence, frame).
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seed of frame `f` of sequence `s` (domain randomisation and sensor noise).
pub fn frame_seed(seed: u64, s: usize, f: usize) -> u64 {
    mix(mix(mix(seed) ^ s as u64) ^ f as u64)
}

/// The folder of sequence `s`.
pub fn sequence_dir(out: &Path, s: usize) -> PathBuf {
    out.join(format!("seq{s:04}"))
}

/// The three files of frame `f` (rgb, mask, json).
pub fn frame_files(dir: &Path, f: usize) -> [PathBuf; 3] {
    [dir.join(format!("{f:06}.rgb.jpg")), dir.join(format!("{f:06}.mask.png")), dir.join(format!("{f:06}.json"))]
}

/// The views of sequence `s` (same draw as `synth-keypoints` with the same seed).
pub fn sequence_views(robot: &RobotModel, spec: &RgbSetSpec, s: usize, len: usize) -> Result<Vec<View>> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(spec.seed.wrapping_mul(1_000_003).wrapping_add(s as u64));
    sample_sequence(robot, spec.rig, &spec.motion, len, &mut rng)
}

/// The scene and sensor of frame `f` of sequence `s`, whose views are `views`. A
/// sequence-mode scene is dressed from the sequence's seed with distractors aimed at its
/// first view's keypoints, so every frame redraws the same look, then drifts it a little
/// from the frame's own seed; a frame-mode scene draws everything from the frame's seed.
pub fn frame_scene(robot: &RobotModel, spec: &RgbSetSpec, views: &[View], s: usize, f: usize) -> Result<(Scene, Sensor)> {
    let v = &views[f];
    let mut scene = Scene::new(v.intrinsics, v.t_cam_base, v.q.clone());
    let n_links = robot.chain.links.len();
    let flange = flange_pose(robot, v);
    let sensor = match spec.randomiser {
        Some(r) => {
            let mut rng = rand::rngs::StdRng::seed_from_u64(frame_seed(spec.seed, s, f));
            match spec.scene {
                SceneMode::Frame => r.randomise(&mut scene, n_links, &v.points_cam, flange, &mut rng)?,
                SceneMode::Sequence => {
                    let mut seq_rng = rand::rngs::StdRng::seed_from_u64(frame_seed(spec.seed ^ SEQUENCE_SALT, s, 0));
                    r.dress(&mut scene, n_links, &views[0].points_cam, flange, &mut seq_rng)?;
                    r.drift(&mut scene, &mut rng);
                    r.sensor(&mut rng)
                }
            }
        }
        None => Sensor::clean(95),
    };
    Ok((scene, sensor))
}

/// The link the robot's last joint moves and its camera-frame pose (where a held object
/// goes), None for a robot without joints.
fn flange_pose(robot: &RobotModel, v: &View) -> Option<super::randomise::Flange> {
    let joint = *robot.chain.dofs.last()?;
    let link = robot.chain.joints[joint].child;
    let pose = v.t_cam_base * robot.chain.fk(&v.q)[link];
    let mount = super::spacer_mount_frame(&robot.chain, link).map(|at| pose * at);
    Some(super::randomise::Flange { link, pose, mount })
}

/// The DREAM frame of a rendered view: every keypoint name (lifting and metric) with
/// `location`, `projected_location` and `visible`; the base pose; the joints.
pub fn dream_frame(robot: &RobotModel, v: &View, frame: &Frame) -> DreamFrame {
    view_frame(robot, v, |i| (v.uv[i], Some(frame.keypoints[i].visible())))
}

/// The mask as a PNG: 8-bit when every id fits, else 16-bit.
pub fn encode_mask(frame: &Frame) -> Result<Vec<u8>> {
    let mut bytes = std::io::Cursor::new(Vec::new());
    if frame.mask.iter().all(|&m| m <= 255) {
        let img = image::GrayImage::from_raw(frame.width, frame.height, frame.mask.iter().map(|&m| m as u8).collect()).context("mask size")?;
        img.write_to(&mut bytes, image::ImageFormat::Png).context("cannot encode the mask PNG")?;
    } else {
        let img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(frame.width, frame.height, frame.mask.clone()).context("mask size")?;
        img.write_to(&mut bytes, image::ImageFormat::Png).context("cannot encode the mask PNG")?;
    }
    Ok(bytes.into_inner())
}

fn complete(files: &[PathBuf; 3]) -> bool {
    files.iter().all(|p| p.is_file())
}

/// One rendered frame's files, encoded off the render thread.
struct Job {
    files: [PathBuf; 3],
    frame: Frame,
    dream: DreamFrame,
    sensor: Sensor,
}

fn write_job(job: Job) -> Result<()> {
    let rgb = apply_sensor(&job.frame.rgb, &job.sensor);
    write_atomic(&job.files[0], &encode_jpeg(&rgb, job.sensor.jpeg_quality)?)?;
    write_atomic(&job.files[1], &encode_mask(&job.frame)?)?;
    // the JSON last: its presence marks the frame complete
    write_frame(&job.files[2], &job.dream)
}

/// What a render worker hands the writer.
enum Done {
    Rendered(Box<Job>),
    Skipped(usize),
    /// The worker stopped on this error: the writer stops too, and so do the other workers.
    Failed(anyhow::Error),
}

/// Renders and writes the set under `out` (`seqNNNN/` folders); `progress` is called once
/// per frame, rendered or skipped. Sequences are dealt out to the `renderers` (sequence s
/// to renderer s mod n), each on its own thread: on lavapipe each device runs its vertex
/// stage on one core, so two devices render nearly twice as fast as one. Every frame draws
/// from its own seed, so the files do not depend on how many renderers there are. The
/// calling thread encodes and writes.
pub fn write_rgb_dataset(renderers: &[Renderer], robot: &RobotModel, spec: &RgbSetSpec, out: &Path, progress: impl FnMut()) -> Result<RgbSetReport> {
    if spec.seq_len == 0 || spec.frames == 0 {
        bail!("frames and seq-len must be at least 1");
    }
    write_rgb_sequences(renderers, robot, spec, out, 0..sequence_count(spec), progress)
}

/// Sequences in the set `spec` describes.
pub fn sequence_count(spec: &RgbSetSpec) -> usize {
    spec.frames.div_ceil(spec.seq_len.max(1))
}

/// Frames of sequence `s` (the last may be short).
pub fn sequence_len(spec: &RgbSetSpec, s: usize) -> usize {
    spec.seq_len.min(spec.frames.saturating_sub(s * spec.seq_len))
}

/// As [`write_rgb_dataset`], for the sequences in `sequences` only (a shard of the set,
/// `synth --shard`): each sequence's files are the ones the whole set has, since every
/// frame draws from its own seed.
pub fn write_rgb_sequences(renderers: &[Renderer], robot: &RobotModel, spec: &RgbSetSpec, out: &Path, sequences: std::ops::Range<usize>, mut progress: impl FnMut()) -> Result<RgbSetReport> {
    if spec.seq_len == 0 || spec.frames == 0 {
        bail!("frames and seq-len must be at least 1");
    }
    if renderers.is_empty() {
        bail!("write_rgb_dataset: no renderer");
    }
    if sequences.end > sequence_count(spec) {
        bail!("sequences {sequences:?}: the set has {}", sequence_count(spec));
    }
    let mut report = RgbSetReport { sequences: sequences.len(), ..Default::default() };
    let (tx, rx) = std::sync::mpsc::sync_channel::<Done>(2 * renderers.len());
    std::thread::scope(|scope| -> Result<()> {
        let workers: Vec<_> = renderers
            .iter()
            .enumerate()
            .map(|(w, renderer)| {
                let tx = tx.clone();
                let sequences = sequences.clone();
                scope.spawn(move || {
                    if let Err(e) = render_sequences(renderer, robot, spec, out, sequences, (w, renderers.len()), &tx) {
                        let _ = tx.send(Done::Failed(e));
                    }
                })
            })
            .collect();
        drop(tx);
        // On an error the receiver is dropped: the workers' next send fails and they stop.
        let written = (|| -> Result<()> {
            for done in rx {
                match done {
                    Done::Rendered(job) => {
                        write_job(*job)?;
                        report.rendered += 1;
                        progress();
                    }
                    Done::Skipped(n) => {
                        report.skipped += n;
                        (0..n).for_each(|_| progress());
                    }
                    Done::Failed(e) => return Err(e),
                }
            }
            Ok(())
        })();
        // every worker joined (a scope re-raises the panic of one left unjoined)
        let panicked = workers.into_iter().map(|w| w.join()).filter(Result::is_err).count() > 0;
        written?;
        if panicked {
            bail!("a render worker thread panicked");
        }
        Ok(())
    })?;
    Ok(report)
}

/// Worker `w` of `n`: renders the w-th, (w + n)-th, ... of `sequences` and sends their
/// frames to the writer; returns early, with no error, once the writer has stopped.
fn render_sequences(renderer: &Renderer, robot: &RobotModel, spec: &RgbSetSpec, out: &Path, sequences: std::ops::Range<usize>, (w, n): (usize, usize), tx: &std::sync::mpsc::SyncSender<Done>) -> Result<()> {
    for s in sequences.skip(w).step_by(n) {
        let len = sequence_len(spec, s);
        let dir = sequence_dir(out, s);
        crate::util::remove_stale_temps(&dir); // what a killed run was writing
        let files: Vec<[PathBuf; 3]> = (0..len).map(|f| frame_files(&dir, f)).collect();
        if files.iter().all(complete) && dir.join(CAMERA_SETTINGS).is_file() {
            if tx.send(Done::Skipped(len)).is_err() {
                return Ok(());
            }
            continue;
        }
        let mut views = sequence_views(robot, spec, s, len)?;
        if let Some(c) = &spec.crop {
            let mut rng = rand::rngs::StdRng::seed_from_u64(frame_seed(spec.seed ^ CROP_SALT, s, 0));
            views = c.apply(views, &mut rng)?;
        }
        write_camera_settings(&dir.join(CAMERA_SETTINGS), &views[0].intrinsics, spec.camera_name)?;
        for (f, v) in views.iter().enumerate() {
            let done = if complete(&files[f]) {
                Done::Skipped(1)
            } else {
                let (scene, sensor) = frame_scene(robot, spec, &views, s, f)?;
                let frame = renderer.render(&scene).with_context(|| format!("rendering {}", files[f][2].display()))?;
                let dream = dream_frame(robot, v, &frame);
                Done::Rendered(Box::new(Job { files: files[f].clone(), frame, dream, sensor }))
            };
            if tx.send(done).is_err() {
                return Ok(());
            }
        }
    }
    Ok(())
}
