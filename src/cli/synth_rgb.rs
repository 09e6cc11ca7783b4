//! `synth`: rendered RGB datasets (DREAM folders) with domain randomisation, and
//! `synth contact-sheet` to look at them.

use super::RobotArgs;
use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use robokeygen::camera::Intrinsics;
use robokeygen::data::synth::{CameraRig, IntrinsicsSource, Motion};
use robokeygen::data::shard::Shard;
use robokeygen::render::dataset::{sequence_count, sequence_len, write_rgb_sequences, CropSpec, RgbSetSpec};
use robokeygen::render::randomise::{RandomConfig, Randomiser, SceneMode};
use robokeygen::render::sheet::contact_sheet;
use robokeygen::render::Renderer;
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
#[command(args_conflicts_with_subcommands = true)]
pub struct SynthArgs {
    #[command(subcommand)]
    pub sub: Option<SynthSub>,
    /// Camera: a preset (train65, xbox62, rs70, azure93), `random`, or FILE.json with
    /// fx, fy, cx, cy, width, height.
    #[arg(long, default_value = "xbox62")]
    pub camera: String,
    #[arg(long, default_value_t = 100)]
    pub frames: usize,
    /// Frames per sequence (one DREAM folder each); the paper used 3-frame clips.
    #[arg(long, default_value_t = 3)]
    pub seq_len: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder; its `synth.json` records the settings it was rendered with.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Complete a set a killed run left: frames already written (their JSON is written
    /// last) are kept, and every frame draws from its own seed, so the set equals an
    /// unbroken run. The settings must be the ones in OUT/synth.json.
    #[arg(long)]
    pub resume: bool,
    /// Folder of images (png, jpg) to crop backgrounds from, besides procedural ones.
    #[arg(long)]
    pub backgrounds: Option<PathBuf>,
    /// Most distractor shapes per frame.
    #[arg(long, default_value_t = 3)]
    pub props: usize,
    /// Camera distance to the arm, metres, MIN,MAX (default 0.8,3.0: the envelope the
    /// lifting networks were trained on).
    #[arg(long, value_delimiter = ',', value_name = "MIN,MAX")]
    pub distance: Option<Vec<f64>>,
    /// Chance of a floor or table under the base (0-1).
    #[arg(long, default_value_t = 0.0, value_name = "P")]
    pub floor: f64,
    /// Chance of an object held past the last joint: a board (half of them checkered), a
    /// block or a rod (0-1).
    #[arg(long, default_value_t = 0.0, value_name = "P")]
    pub held_objects: f64,
    /// Chance of a low-resolution take: the image scaled down 1.5-3x and back up (0-1).
    #[arg(long, default_value_t = 0.0, value_name = "P")]
    pub low_res: f64,
    /// Chance of a linear motion blur of 2-8 px (0-1).
    #[arg(long, default_value_t = 0.0, value_name = "P")]
    pub motion_blur: f64,
    /// Chance of a lab-like background instead of a photo or a pattern: a pale wall, lit
    /// ceiling panels, a desk, shelves of boxes and screens (textured from --backgrounds'
    /// photographs when given), poles and cables (0-1).
    #[arg(long, default_value_t = 0.0, value_name = "P")]
    pub clutter: f64,
    /// Chance that a clip looks past one of the arm's keypoints so that part of the arm
    /// lies outside the image (at least half of the keypoints stay in it; whole images
    /// only, not with --crop) (0-1).
    #[arg(long, default_value_t = 0.0, value_name = "P")]
    pub cut: f64,
    /// Chance that a clip's camera sits on the hand's side of the arm (within 45 degrees of
    /// the direction from the arm's centre to its hand), so the hand is nearer than the
    /// base, as a camera in front of a working arm sees it; with a near --distance, the
    /// strong perspective of the real lab video (0-1).
    #[arg(long, default_value_t = 0.0, value_name = "P")]
    pub hand_side: f64,
    /// Draw the objects of --held-objects into the mask (value 255), so that a segmenter
    /// trained on the set learns them with the arm and its crop holds the hand that holds
    /// them; keypoint labels do not change.
    #[arg(long)]
    pub mask_held: bool,
    /// Chance of a cylinder at the flange, where the hand is mounted: a force-torque
    /// sensor, a tool changer or an adapter, bare metal or black (in the mask with
    /// --mask-held) (0-1).
    #[arg(long, default_value_t = 0.0, value_name = "P")]
    pub flange_adapters: f64,
    /// Chance that the arm is painted random colours (per link, or one for the whole arm),
    /// over 50-100 % of its surface, so a network learns its shape, not its colours (0-1).
    #[arg(long, default_value_t = 0.0, value_name = "P")]
    pub paint: f64,
    /// Chance of a spacer between the last link and the hand: the hand and what it holds
    /// moved 3-10 cm out along the flange's axis, the gap a metal or black cylinder drawn
    /// as part of the last link, as a force-torque sensor or tool changer sits on real
    /// arms; keypoint labels stay at the URDF's places (0-1).
    #[arg(long, default_value_t = 0.0, value_name = "P")]
    pub spacers: f64,
    /// Chance of a lab's light: a bright ambient and lights from the ceiling, the arm's
    /// shell a satin white (`render::randomise::lab_light`), as real labs light a Panda (0-1).
    #[arg(long, default_value_t = 0.0, value_name = "P")]
    pub lab_light: f64,
    /// No domain randomisation: fixed lights, grey background, no sensor effects.
    #[arg(long)]
    pub plain: bool,
    /// One colour sample per pixel instead of MSAA 4x (hard edges; one geometry pass instead
    /// of two: about 2x faster on lavapipe).
    #[arg(long)]
    pub no_msaa: bool,
    /// Skip back faces: only for meshes that are closed and consistently wound, as the
    /// Panda's are (about 7% faster on lavapipe).
    #[arg(long)]
    pub cull_back_faces: bool,
    /// Renderers (GPU devices) working at once; 0 = one per CPU core (at most 4) on a
    /// software adapter such as lavapipe, whose vertex stage runs on one core per device,
    /// and 1 on a hardware GPU. The files do not depend on it.
    #[arg(long, default_value_t = 0)]
    pub renderers: usize,
    /// Render SIZE x SIZE crops around the arm instead of whole images (detector training
    /// data: one box per sequence, margin 1.35-1.8 or, one time in five, 1.8-3.5).
    #[arg(long, value_name = "SIZE")]
    pub crop: Option<u32>,
    /// Draw the robot with its visuals simplified to about N triangles (meshoptimizer), for
    /// training sets: lavapipe's cost is per triangle. Test sets keep the full meshes
    /// (the default); `experiments render` measures what a budget changes.
    #[arg(long, value_name = "N")]
    pub triangles: Option<usize>,
    /// `sequence`: each sequence keeps one background, lighting, material and distractor
    /// set, as a video does (per-frame sensor noise and a small lighting drift);
    /// `frame`: every frame draws its own (more variety per frame, for training sets).
    #[arg(long, value_enum, default_value = "sequence")]
    pub scene: SceneMode,
    /// Render only shard I of N (from 0): a contiguous block of whole sequences, with the
    /// files the whole set has; every shard may write into the same --out
    /// (docs/scale-out.md).
    #[arg(long, value_name = "I/N")]
    pub shard: Option<Shard>,
    #[command(flatten)]
    pub robot: RobotArgs,
}

#[derive(clap::Subcommand, Debug)]
pub enum SynthSub {
    /// Tile frames of a DREAM folder, keypoints drawn (green visible, red occluded), into a PNG.
    ContactSheet(ContactSheetArgs),
}

#[derive(clap::Args, Debug)]
pub struct ContactSheetArgs {
    /// DREAM folder.
    pub dir: PathBuf,
    #[arg(long)]
    pub out: PathBuf,
    /// Frames on the sheet (spread evenly over the folder).
    #[arg(long, default_value_t = 16)]
    pub n: usize,
    #[arg(long, default_value_t = 4)]
    pub cols: u32,
    /// Tile width in pixels.
    #[arg(long, default_value_t = 320)]
    pub tile_width: u32,
}

/// `--renderers` renderers, each on its own device, sharing the loaded meshes.
impl SynthArgs {
    /// A whole-image set as the commands that render their own test sets and clips ask for
    /// it: the randomiser's defaults (3 props, MSAA, full meshes, sequence scenes), not
    /// resumed, not sharded.
    pub fn new(camera: &str, frames: usize, seq_len: usize, seed: u64, out: PathBuf, robot: &RobotArgs) -> SynthArgs {
        SynthArgs {
            sub: None,
            camera: camera.into(),
            frames,
            seq_len,
            seed,
            out: Some(out),
            resume: false,
            backgrounds: None,
            props: 3,
            distance: None,
            floor: 0.0,
            held_objects: 0.0,
            low_res: 0.0,
            motion_blur: 0.0,
            clutter: 0.0,
            cut: 0.0,
            hand_side: 0.0,
            mask_held: false,
            flange_adapters: 0.0,
            paint: 0.0,
            spacers: 0.0,
            lab_light: 0.0,
            plain: false,
            no_msaa: false,
            cull_back_faces: false,
            renderers: 0,
            crop: None,
            shard: None,
            triangles: None,
            scene: robokeygen::render::randomise::SceneMode::Sequence,
            robot: robot.clone(),
        }
    }
}

fn make_renderers(robot: &robokeygen::robot::RobotModel, a: &SynthArgs) -> Result<Vec<Renderer>> {
    let mut geometry = robokeygen::render::RobotGeometry::load(robot)?;
    match a.triangles {
        Some(0) => bail!("synth --triangles 0: expected a triangle budget of at least 1"),
        Some(n) => geometry = geometry.simplified(n),
        None => {}
    }
    let first = Renderer::with_geometry(std::sync::Arc::new(robokeygen::gpu::GpuContext::new()?), robot, geometry)?;
    let n = match a.renderers {
        0 if first.context().info.device_type == wgpu::DeviceType::Cpu => std::thread::available_parallelism().map_or(1, |n| n.get()).min(4),
        0 => 1,
        n => n,
    };
    let mut all = vec![first];
    for _ in 1..n {
        let ctx = std::sync::Arc::new(robokeygen::gpu::GpuContext::new()?);
        all.push(Renderer::with_geometry(ctx, robot, all[0].geometry().clone())?);
    }
    for r in &mut all {
        r.msaa = !a.no_msaa;
        r.cull_back_faces = a.cull_back_faces;
    }
    Ok(all)
}

/// The settings that decide a rendered set's content (OUT/synth.json).
fn set_settings(a: &SynthArgs) -> serde_json::Value {
    let mut v = serde_json::json!({"camera": a.camera, "frames": a.frames, "seq_len": a.seq_len, "seed": a.seed, "backgrounds": a.backgrounds, "props": a.props, "plain": a.plain, "no_msaa": a.no_msaa, "crop": a.crop, "robot": a.robot.robot});
    // Recorded only when on, so that sets rendered before the option existed still resume.
    if a.cull_back_faces {
        v["cull_back_faces"] = serde_json::Value::Bool(true);
    }
    if a.mask_held {
        v["mask_held"] = serde_json::Value::Bool(true);
    }
    if let Some(n) = a.triangles {
        v["triangles"] = serde_json::json!(n);
    }
    if let Some(d) = &a.distance {
        v["distance"] = serde_json::json!(d);
    }
    for (k, p) in [("floor", a.floor), ("held_objects", a.held_objects), ("low_res", a.low_res), ("motion_blur", a.motion_blur), ("clutter", a.clutter), ("cut", a.cut), ("hand_side", a.hand_side), ("flange_adapters", a.flange_adapters), ("paint", a.paint), ("spacers", a.spacers), ("lab_light", a.lab_light)] {
        if p > 0.0 {
            v[k] = serde_json::json!(p);
        }
    }
    // Sets rendered before `--scene` existed drew every frame anew: no key means `frame`.
    if a.scene == SceneMode::Sequence && !a.plain {
        v["scene"] = serde_json::json!("sequence");
    }
    v
}

/// A new set needs an empty folder; `--resume` needs the same settings as the set there.
/// A shard (`sequences` a part of the set) shares its folder with the other shards: it
/// needs its own sequences' folders empty and, when another shard has written
/// `synth.json`, the same settings.
fn claim_output(out: &Path, a: &SynthArgs, sequences: std::ops::Range<usize>) -> Result<()> {
    use robokeygen::render::dataset::sequence_dir;
    let file = out.join("synth.json");
    let ours = set_settings(a);
    let shard = a.shard.filter(|s| !s.is_all());
    let taken = match shard {
        Some(_) => sequences.clone().any(|s| sequence_dir(out, s).exists()),
        None => file.is_file() || sequence_dir(out, 0).exists(),
    };
    if taken && !a.resume {
        let what = shard.map_or_else(|| "a rendered set".to_string(), |s| format!("sequences of shard {s}"));
        bail!("{}: already holds {what}; pass --resume to complete it, or choose a new folder", out.display());
    }
    if file.is_file() && (a.resume || shard.is_some()) {
        let text = std::fs::read_to_string(&file).with_context(|| format!("{}: cannot read", file.display()))?;
        let theirs: serde_json::Value = serde_json::from_str(&text).with_context(|| format!("{}: not valid JSON", file.display()))?;
        let keys = ours.as_object().into_iter().chain(theirs.as_object()).flat_map(|o| o.keys());
        for k in keys {
            let null = serde_json::Value::Null;
            let (mine, set) = (ours.get(k).unwrap_or(&null), theirs.get(k).unwrap_or(&null));
            if mine != set {
                let why = if shard.is_some() { "the shards of one set need the same settings" } else { "--resume completes a set with the settings it was started with" };
                bail!("{}: {k} is {set}; this run asks for {mine}: {why}", file.display());
            }
        }
    }
    // every shard writes the same bytes here (the shard is not a setting of the set)
    robokeygen::util::write_atomic(&file, serde_json::to_string_pretty(&ours)?.as_bytes())
}

/// FILE.json with fx, fy, cx, cy, width, height (or a ROS camera_info YAML).
pub fn read_intrinsics(path: &Path) -> Result<Intrinsics> {
    robokeygen::camera_file::read_camera_file(path)
}

fn rig_for(camera: &str) -> Result<CameraRig> {
    // A name with a file extension is a file, so that a mistyped path says "cannot read"
    // rather than "not a preset".
    if [".json", ".yaml", ".yml"].iter().any(|e| camera.ends_with(e)) || Path::new(camera).is_file() {
        let mut rig = CameraRig::default();
        rig.intrinsics = IntrinsicsSource::Fixed(read_intrinsics(Path::new(camera))?);
        return Ok(rig);
    }
    CameraRig::from_camera_arg(camera)
}

pub fn synth(a: SynthArgs) -> Result<()> {
    if let Some(SynthSub::ContactSheet(c)) = a.sub {
        return sheet(c);
    }
    let Some(out) = a.out.clone() else { bail!("synth: --out DIR is required") };
    let robot = a.robot.load()?;
    let mut rig = rig_for(&a.camera)?;
    if let Some(d) = &a.distance {
        match d[..] {
            [lo, hi] if lo > 0.0 && lo <= hi && hi.is_finite() => rig.distance = (lo, hi),
            _ => bail!("synth --distance {d:?}: expected MIN,MAX metres with 0 < MIN <= MAX"),
        }
    }
    if !(0.0..=1.0).contains(&a.cut) {
        bail!("synth --cut {}: expected a chance in [0, 1]", a.cut);
    }
    if a.cut > 0.0 && a.crop.is_some() {
        bail!("synth --cut with --crop: a crop is placed around the whole arm; --cut is for whole images");
    }
    rig.cut_prob = a.cut;
    if !(0.0..=1.0).contains(&a.hand_side) {
        bail!("synth --hand-side {}: expected a chance in [0, 1]", a.hand_side);
    }
    rig.hand_side_prob = a.hand_side;
    let randomiser = if a.plain {
        None
    } else {
        let cfg = RandomConfig { props: (0, a.props), floor_prob: a.floor, flange_prob: a.held_objects, low_res_prob: a.low_res, motion_blur_prob: a.motion_blur, clutter_prob: a.clutter, held_in_mask: a.mask_held, adapter_prob: a.flange_adapters, paint_prob: a.paint, spacer_prob: a.spacers, lab_light_prob: a.lab_light, ..RandomConfig::default() };
        Some(Randomiser::new(cfg, a.backgrounds.as_deref())?)
    };
    let camera_name = Path::new(&a.camera).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| a.camera.clone());
    let crop = match a.crop {
        Some(0) => bail!("synth --crop 0: expected a crop size of at least 1 pixel"),
        Some(size) => Some(CropSpec { size, ..CropSpec::detector_default() }),
        None => None,
    };
    let spec = RgbSetSpec { rig: &rig, motion: Motion::default(), camera_name: &camera_name, frames: a.frames, seq_len: a.seq_len, seed: a.seed, randomiser: randomiser.as_ref(), scene: a.scene, crop };
    if a.seq_len == 0 || a.frames == 0 {
        bail!("--frames and --seq-len must be at least 1");
    }
    let sequences = a.shard.unwrap_or_default().range(sequence_count(&spec));
    let shard_frames: usize = sequences.clone().map(|s| sequence_len(&spec, s)).sum();
    claim_output(&out, &a, sequences.clone())?;
    let renderers = make_renderers(&robot, &a)?;
    let renderer = &renderers[0];
    eprintln!("synth: {} triangles on {} ({} renderers)", renderer.triangles(), renderer.context().describe(), renderers.len());
    let bar = ProgressBar::new(shard_frames as u64);
    if let Ok(style) = ProgressStyle::with_template("{bar:40} {pos}/{len} frames, {per_sec}, eta {eta}") {
        bar.set_style(style);
    }
    let t = std::time::Instant::now();
    let report = write_rgb_sequences(&renderers, &robot, &spec, &out, sequences, || bar.inc(1))?;
    bar.finish_and_clear();
    let dt = t.elapsed().as_secs_f64();
    eprintln!(
        "synth: {} frames rendered, {} already there, in {} sequences -> {} ({:.2} rendered frames/s)",
        report.rendered,
        report.skipped,
        report.sequences,
        out.display(),
        report.rendered as f64 / dt.max(1e-9)
    );
    Ok(())
}

pub fn sheet(c: ContactSheetArgs) -> Result<()> {
    let img = contact_sheet(&c.dir, c.n, c.cols, c.tile_width)?;
    robokeygen::util::write_png_small(&c.out, &img)?;
    eprintln!("contact-sheet: {}x{} -> {}", img.width(), img.height(), c.out.display());
    Ok(())
}
