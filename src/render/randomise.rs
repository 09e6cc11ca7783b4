//! Domain randomisation, every draw from one seeded RNG: backgrounds (procedural noise,
//! gradients, stripes, checkers, polygons, or random crops from a folder of images),
//! lights, material tint and gloss, distractor shapes that may occlude the arm, a floor
//! under the base and an object held past the last joint, lab-like clutter behind the arm
//! ([`super::clutter`]), and the sensor: motion blur,
//! blur, a lower resolution, noise and JPEG quality.

use super::{Background, Light, Look, Prop, PropShape, Scene};
use anyhow::{bail, Context, Result};
use glam::{DAffine3, DQuat, DVec2, DVec3};
use image::{Rgb, RgbImage};
use rand::Rng;
use rand_distr::{Distribution, Normal};
use std::path::{Path, PathBuf};

/// How the frames of a sequence share their scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SceneMode {
    /// One background, lighting, material set and distractor set per sequence, as a video
    /// keeps its scene; each frame has its own sensor noise and a small drift of the lights.
    Sequence,
    /// Everything drawn anew each frame (more variety per rendered frame, for training).
    Frame,
}

/// Relative size of a sequence frame's lighting drift ([`Randomiser::drift`]).
pub const DRIFT: f64 = 0.03;

/// Ranges the randomiser draws from (inclusive).
#[derive(Debug, Clone)]
pub struct RandomConfig {
    /// Lights per frame (1..=4).
    pub lights: (usize, usize),
    /// Per-light intensity.
    pub intensity: (f64, f64),
    pub ambient: (f64, f64),
    /// Per-channel diffuse tint: 1 +- this.
    pub tint: f64,
    pub specular: (f64, f64),
    pub shininess: (f64, f64),
    /// Distractor shapes per frame (at most `MAX_PROPS`).
    pub props: (usize, usize),
    /// Chance that a distractor is put on the ray to a keypoint (and may occlude it).
    pub occluder_prob: f64,
    /// Sensor noise standard deviation, 8-bit levels.
    pub noise_std: (f64, f64),
    /// Chance of a blur, and its sigma range in pixels.
    pub blur_prob: f64,
    pub blur_sigma: (f64, f64),
    pub jpeg_quality: (u8, u8),
    /// Chance of a background crop from `backgrounds` (when given) instead of a procedural one.
    pub folder_prob: f64,
    // The draws below run only when their chance is above 0, so that sets rendered before
    // they existed render the same.
    /// Chance of a floor or table under the base (a slab whose top is the base's z = 0),
    /// when the camera is above that plane.
    pub floor_prob: f64,
    /// Chance of an object fixed past the last joint, as a real arm holds a tool: a board
    /// (half of them checkered), a block or a rod.
    pub flange_prob: f64,
    /// Chance that the image is taken at a lower resolution: scaled down by a factor in
    /// `low_res_factor` and back up, as a 320 x 240 camera gives.
    pub low_res_prob: f64,
    pub low_res_factor: (f64, f64),
    /// Chance of a linear motion blur, its length in pixels.
    pub motion_blur_prob: f64,
    pub motion_blur_px: (f64, f64),
    /// Chance of a lab-like background ([`super::clutter::lab_clutter`]) instead of a photo
    /// or a pattern, its objects textured from the folder's photographs when given.
    pub clutter_prob: f64,
    /// Held objects are drawn into the mask ([`super::Prop::in_mask`]): the segmentation
    /// stage learns them as part of the arm, so that its crop holds the hand holding them.
    pub held_in_mask: bool,
    /// Chance of a cylinder fixed at the flange, as a force-torque sensor, a tool changer
    /// or an adapter between the arm and its hand looks (metal or black); in the mask with
    /// `held_in_mask`.
    pub adapter_prob: f64,
    /// Chance that the arm is painted: each link (or the whole arm, one colour, in half of
    /// them) takes a random colour over 50-100 % of its surface ([`super::Look::paint`]), so
    /// that a network has to know the arm by its shape rather than its white shell and
    /// black caps (domain randomisation of the object's own texture, as Tobin et al. do).
    pub paint_prob: f64,
    /// Chance of a spacer between the last link and the hand ([`super::Spacer`]): the hand,
    /// and anything it holds, moved 3-10 cm out along the flange's axis, the gap filled by
    /// a metal or black cylinder, as the real arms of labs carry a force-torque sensor or a
    /// tool changer there; keypoints stay at the URDF's places.
    pub spacer_prob: f64,
    /// Chance of a lab's light instead of the drawn one ([`lab_light`]): a bright ambient (a
    /// room of white walls and ceiling panels) and lights from above the base, and the arm's
    /// materials near a real Panda's (a satin white shell, little tint), as the real lab
    /// video shows it; the randomised light gives dim, gloss-streaked arms in most frames.
    pub lab_light_prob: f64,
}

/// Where the robot's last joint ends: the link it moves and that link's camera-frame pose
/// (its z axis out of the arm), where held objects go; and the camera-frame pose of the
/// mount on it ([`super::spacer_mount_frame`]), along whose axis a spacer moves the hand
/// and what it holds, None when nothing is mounted on the link (then no spacer is drawn).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Flange {
    pub link: usize,
    pub pose: DAffine3,
    pub mount: Option<DAffine3>,
}

impl Default for RandomConfig {
    fn default() -> Self {
        RandomConfig {
            lights: (1, 4),
            intensity: (0.3, 1.0),
            ambient: (0.05, 0.35),
            tint: 0.1,
            specular: (0.0, 0.6),
            shininess: (8.0, 96.0),
            props: (0, 3),
            occluder_prob: 0.5,
            noise_std: (0.0, 6.0),
            blur_prob: 0.3,
            blur_sigma: (0.3, 1.2),
            jpeg_quality: (70, 98),
            folder_prob: 0.7,
            floor_prob: 0.0,
            flange_prob: 0.0,
            low_res_prob: 0.0,
            low_res_factor: (1.5, 3.0),
            motion_blur_prob: 0.0,
            motion_blur_px: (2.0, 8.0),
            clutter_prob: 0.0,
            held_in_mask: false,
            adapter_prob: 0.0,
            paint_prob: 0.0,
            spacer_prob: 0.0,
            lab_light_prob: 0.0,
        }
    }
}

/// What happens to a rendered image before it is written.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sensor {
    pub noise_std: f64,
    /// 0: no blur.
    pub blur_sigma: f64,
    pub jpeg_quality: u8,
    /// Seeds the noise, so that applying it twice gives the same bytes.
    pub noise_seed: u64,
    /// Downscale factor of a low-resolution take (1: none).
    pub low_res: f64,
    /// Linear motion blur: length in pixels (0: none) and direction in radians.
    pub motion_blur: (f64, f64),
}

impl Sensor {
    /// No effect at all, at `jpeg_quality`.
    pub fn clean(jpeg_quality: u8) -> Sensor {
        Sensor { noise_std: 0.0, blur_sigma: 0.0, jpeg_quality, noise_seed: 0, low_res: 1.0, motion_blur: (0.0, 0.0) }
    }
}

/// A randomiser over an optional folder of background images.
#[derive(Debug, Clone)]
pub struct Randomiser {
    pub cfg: RandomConfig,
    backgrounds: Vec<PathBuf>,
}

fn range<R: Rng>(rng: &mut R, r: (f64, f64)) -> f64 {
    if r.1 > r.0 { rng.random_range(r.0..=r.1) } else { r.0 }
}

impl Randomiser {
    /// `folder`: images (png, jpg) to crop backgrounds from; None for procedural only.
    pub fn new(cfg: RandomConfig, folder: Option<&Path>) -> Result<Randomiser> {
        let mut backgrounds = Vec::new();
        if let Some(dir) = folder {
            let entries = std::fs::read_dir(dir).with_context(|| format!("{}: cannot read the background folder", dir.display()))?;
            for e in entries {
                let p = e.with_context(|| format!("{}: cannot list", dir.display()))?.path();
                let ext = p.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase());
                if matches!(ext.as_deref(), Some("png" | "jpg" | "jpeg")) {
                    backgrounds.push(p);
                }
            }
            if backgrounds.is_empty() {
                bail!("{}: background folder holds no .png, .jpg or .jpeg images", dir.display());
            }
            // read_dir order is not defined: sort so that a seed picks the same files
            backgrounds.sort();
            // a broken image is named now (decoded whole: a cut file has a good header), not
            // when a frame first draws it mid-run
            for p in &backgrounds {
                crate::util::read_rgb(p).context("a background image")?;
            }
        }
        for (what, r) in [("intensity", cfg.intensity), ("ambient", cfg.ambient), ("specular", cfg.specular), ("shininess", cfg.shininess), ("noise", cfg.noise_std), ("blur sigma", cfg.blur_sigma)] {
            if !(r.0.is_finite() && r.1.is_finite() && r.0 >= 0.0 && r.0 <= r.1) {
                bail!("randomiser {what} range {r:?}: expected 0 <= min <= max");
            }
        }
        for (what, p) in [("floor", cfg.floor_prob), ("flange object", cfg.flange_prob), ("low resolution", cfg.low_res_prob), ("motion blur", cfg.motion_blur_prob), ("clutter", cfg.clutter_prob), ("flange adapter", cfg.adapter_prob), ("paint", cfg.paint_prob), ("spacer", cfg.spacer_prob), ("lab light", cfg.lab_light_prob)] {
            if !(0.0..=1.0).contains(&p) {
                bail!("randomiser {what} chance {p}: expected a number in [0, 1]");
            }
        }
        if !(cfg.low_res_factor.0 >= 1.0 && cfg.low_res_factor.0 <= cfg.low_res_factor.1 && cfg.low_res_factor.1.is_finite()) {
            bail!("randomiser low-resolution factor {:?}: expected 1 <= min <= max", cfg.low_res_factor);
        }
        if !(cfg.motion_blur_px.0 >= 0.0 && cfg.motion_blur_px.0 <= cfg.motion_blur_px.1 && cfg.motion_blur_px.1.is_finite()) {
            bail!("randomiser motion blur {:?} px: expected 0 <= min <= max", cfg.motion_blur_px);
        }
        if cfg.lights.0 < 1 || cfg.lights.1 > super::MAX_LIGHTS || cfg.lights.0 > cfg.lights.1 {
            bail!("randomiser lights {:?}: expected 1 <= min <= max <= {}", cfg.lights, super::MAX_LIGHTS);
        }
        if cfg.props.1 > super::MAX_PROPS || cfg.props.0 > cfg.props.1 {
            bail!("randomiser props {:?}: expected min <= max <= {}", cfg.props, super::MAX_PROPS);
        }
        if !(1..=100).contains(&cfg.jpeg_quality.0) || cfg.jpeg_quality.0 > cfg.jpeg_quality.1 || cfg.jpeg_quality.1 > 100 {
            bail!("randomiser JPEG quality {:?}: expected 1 <= min <= max <= 100", cfg.jpeg_quality);
        }
        Ok(Randomiser { cfg, backgrounds })
    }

    /// Randomises `scene` in place (lights, looks, props, background); `points_cam` are the
    /// keypoints distractors aim at, `flange` the link the last joint moves (where a held
    /// object goes). Returns the sensor settings for this frame.
    pub fn randomise<R: Rng>(&self, scene: &mut Scene, n_links: usize, points_cam: &[DVec3], flange: Option<Flange>, rng: &mut R) -> Result<Sensor> {
        self.dress(scene, n_links, points_cam, flange, rng)?;
        Ok(self.sensor(rng))
    }

    /// The scene's look: lights, ambient, per-link materials, distractors, the floor and a
    /// held object, and the background. A sequence draws it once (`SceneMode::Sequence`:
    /// the same draws each frame, so a held object follows `flange`), a frame of a
    /// per-frame set each time.
    pub fn dress<R: Rng>(&self, scene: &mut Scene, n_links: usize, points_cam: &[DVec3], flange: Option<Flange>, rng: &mut R) -> Result<()> {
        let c = &self.cfg;
        let (w, h) = (scene.intrinsics.width, scene.intrinsics.height);
        let n_lights = rng.random_range(c.lights.0..=c.lights.1);
        scene.lights = (0..n_lights)
            .map(|i| {
                let mut d = random_unit(rng);
                // the first light comes from the camera's side, so the arm is never unlit
                if i == 0 && d.z > 0.0 {
                    d.z = -d.z;
                }
                let k = range(rng, c.intensity);
                let warm = rng.random_range(-0.15..=0.15);
                Light { direction: d, color: warmed(k, warm) }
            })
            .collect();
        let a = range(rng, c.ambient);
        scene.ambient = [a; 3];
        let gloss = (range(rng, c.specular), range(rng, c.shininess));
        scene.looks = (0..n_links)
            .map(|_| {
                let tint = [0; 3].map(|_: i32| 1.0 + rng.random_range(-c.tint..=c.tint.max(0.0)));
                // small per-link changes around one gloss for the whole arm
                Look { tint, specular: (gloss.0 * rng.random_range(0.8..=1.2)).max(0.0), shininess: (gloss.1 * rng.random_range(0.8..=1.2)).max(1.0), paint: 0.0 }
            })
            .collect();
        let n_props = rng.random_range(c.props.0..=c.props.1);
        scene.props = (0..n_props).map(|_| random_prop(rng, points_cam, c.occluder_prob)).collect();
        scene.background = Background::Image(self.background(w, h, rng)?);
        // camera above the base's horizontal plane: a slab below it cannot hide the arm
        if c.floor_prob > 0.0 && rng.random_bool(c.floor_prob) && scene.t_cam_base.inverse().translation.z > 0.05 {
            scene.props.push(floor_slab(scene.t_cam_base, rng));
        }
        let mut held_props = 0..0;
        if c.flange_prob > 0.0 && rng.random_bool(c.flange_prob) {
            if let Some(f) = flange {
                let mut held = held_object(f.pose, rng);
                held.iter_mut().for_each(|p| p.in_mask = c.held_in_mask);
                let room = super::MAX_PROPS.saturating_sub(scene.props.len());
                let first = scene.props.len();
                scene.props.extend(held.into_iter().take(room));
                held_props = first..scene.props.len();
            }
        }
        if c.adapter_prob > 0.0 && rng.random_bool(c.adapter_prob) {
            if let (Some(f), true) = (flange, scene.props.len() < super::MAX_PROPS) {
                scene.props.push(Prop { in_mask: c.held_in_mask, ..flange_adapter(f.pose, rng) });
            }
        }
        if c.paint_prob > 0.0 && rng.random_bool(c.paint_prob) {
            let one = rng.random_bool(0.5).then(|| random_color(rng));
            for look in &mut scene.looks {
                look.tint = one.unwrap_or_else(|| random_color(rng));
                look.paint = rng.random_range(0.5..=1.0);
            }
        }
        // drawn last, so that sets rendered before the option render the same
        if c.spacer_prob > 0.0 && rng.random_bool(c.spacer_prob) {
            if let Some((f, mount)) = flange.and_then(|f| Some((f, f.mount?))) {
                // a spacer takes a shape's slot: the last distractor gives way, not a held object
                if scene.props.len() >= super::MAX_PROPS {
                    let last = scene.props.len() - 1;
                    if !held_props.contains(&last) {
                        scene.props.pop();
                    }
                }
                if scene.props.len() < super::MAX_PROPS {
                    let sp = random_spacer(f.link, rng);
                    // what the hand holds moves out with it, as the renderer moves the hand
                    let shift = super::spacer_shift(mount, sp.length);
                    for p in &mut scene.props[held_props] {
                        p.pose = shift * p.pose;
                    }
                    scene.spacer = Some(sp);
                }
            }
        }
        // after every other draw, for the same reason
        if c.lab_light_prob > 0.0 && rng.random_bool(c.lab_light_prob) {
            lab_light(scene, rng);
        }
        Ok(())
    }

    /// One frame's sensor: noise, blur, JPEG quality.
    pub fn sensor<R: Rng>(&self, rng: &mut R) -> Sensor {
        let c = &self.cfg;
        let blur_sigma = if rng.random_bool(c.blur_prob.clamp(0.0, 1.0)) { range(rng, c.blur_sigma) } else { 0.0 };
        Sensor {
            noise_std: range(rng, c.noise_std),
            blur_sigma,
            jpeg_quality: rng.random_range(c.jpeg_quality.0..=c.jpeg_quality.1),
            noise_seed: rng.random(),
            low_res: if c.low_res_prob > 0.0 && rng.random_bool(c.low_res_prob) { range(rng, c.low_res_factor) } else { 1.0 },
            motion_blur: if c.motion_blur_prob > 0.0 && rng.random_bool(c.motion_blur_prob) {
                (range(rng, c.motion_blur_px), rng.random_range(0.0..std::f64::consts::PI))
            } else {
                (0.0, 0.0)
            },
        }
    }

    /// A frame's small departures from its sequence's look, as a video's lighting wavers:
    /// each light's intensity and the ambient by up to `DRIFT` (relative), each light's
    /// direction by up to `DRIFT` radians.
    pub fn drift<R: Rng>(&self, scene: &mut Scene, rng: &mut R) {
        for l in &mut scene.lights {
            let k = 1.0 + rng.random_range(-DRIFT..=DRIFT);
            l.color = l.color.map(|c| c * k);
            l.direction = (l.direction + random_unit(rng) * DRIFT).normalize_or(l.direction);
        }
        let k = 1.0 + rng.random_range(-DRIFT..=DRIFT);
        scene.ambient = scene.ambient.map(|a| a * k);
    }

    /// A `w` x `h` background: a lab-like clutter, a crop from the folder or a procedural
    /// pattern.
    pub fn background<R: Rng>(&self, w: u32, h: u32, rng: &mut R) -> Result<RgbImage> {
        // drawn only when on, so that sets rendered before the option render the same
        if self.cfg.clutter_prob > 0.0 && rng.random_bool(self.cfg.clutter_prob) {
            let photo = match self.backgrounds.is_empty() {
                true => None,
                false => Some(crate::util::read_rgb(&self.backgrounds[rng.random_range(0..self.backgrounds.len())]).context("cannot read the background image")?),
            };
            return Ok(super::clutter::lab_clutter(w, h, photo.as_ref(), rng));
        }
        if !self.backgrounds.is_empty() && rng.random_bool(self.cfg.folder_prob.clamp(0.0, 1.0)) {
            let p = &self.backgrounds[rng.random_range(0..self.backgrounds.len())];
            let img = crate::util::read_rgb(p).context("cannot read the background image")?;
            return Ok(random_crop(&img, w, h, rng));
        }
        Ok(procedural_background(w, h, rng))
    }
}

/// A lab's light on `scene`: ambient 0.35-0.65 (white walls and ceilings send light from
/// everywhere), one to three lights from the ceiling (within 57 degrees of the base's up,
/// 0.3-0.7 each), a dim fill from the camera's side (0.1-0.3), all near white; the arm's
/// links a satin white (tint within 3 %, specular 0.05-0.35, shininess 8-40), except links
/// `--paint` painted (drawn before it), which keep their look.
pub fn lab_light<R: Rng>(scene: &mut Scene, rng: &mut R) {
    let up = scene.t_cam_base.matrix3 * DVec3::Z;
    let n_top = rng.random_range(1..=3usize).min(super::MAX_LIGHTS - 1);
    let mut lights: Vec<Light> = (0..n_top)
        .map(|_| {
            // up plus a vector of length r < 1 turns it by at most asin(r): 57 degrees at 0.84
            let tilt = random_unit(rng) * rng.random_range(0.0..=0.84);
            let k = rng.random_range(0.3..=0.7);
            let warm = rng.random_range(-0.05..=0.05);
            Light { direction: (up + tilt).normalize_or(up), color: warmed(k, warm) }
        })
        .collect();
    let fill = rng.random_range(0.1..=0.3);
    let side = DVec3::new(rng.random_range(-0.5..=0.5), rng.random_range(-0.5..=0.5), -1.0);
    lights.push(Light { direction: side, color: [fill; 3] });
    scene.lights = lights;
    scene.ambient = [rng.random_range(0.35..=0.65); 3];
    let (spec, shine) = (rng.random_range(0.05..=0.35), rng.random_range(8.0..=40.0));
    for look in &mut scene.looks {
        if look.paint > 0.0 {
            continue;
        }
        look.tint = [0; 3].map(|_: i32| 1.0 + rng.random_range(-0.03..=0.03));
        look.specular = spec;
        look.shininess = shine;
    }
}

/// A light of intensity `k`, warmer (red up, blue down) by `warm`.
fn warmed(k: f64, warm: f64) -> [f64; 3] {
    [k * (1.0 + warm), k, k * (1.0 - warm)]
}

fn random_unit<R: Rng>(rng: &mut R) -> DVec3 {
    let z: f64 = rng.random_range(-1.0..=1.0);
    let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    let r = (1.0 - z * z).max(0.0).sqrt();
    DVec3::new(r * a.cos(), r * a.sin(), z)
}

pub(super) fn random_color<R: Rng>(rng: &mut R) -> [f64; 3] {
    [rng.random_range(0.0..=1.0), rng.random_range(0.0..=1.0), rng.random_range(0.0..=1.0)]
}

/// A shape somewhere on the way to a keypoint (may occlude it) or beside the arm.
fn random_prop<R: Rng>(rng: &mut R, points_cam: &[DVec3], occluder_prob: f64) -> Prop {
    let target = if points_cam.is_empty() { DVec3::new(0.0, 0.0, 1.5) } else { points_cam[rng.random_range(0..points_cam.len())] };
    let centre = if rng.random_bool(occluder_prob.clamp(0.0, 1.0)) {
        target * rng.random_range(0.4..=0.9)
    } else {
        target + DVec3::new(rng.random_range(-0.5..=0.5), rng.random_range(-0.5..=0.5), rng.random_range(-0.3..=0.5))
    };
    let s = |rng: &mut R| rng.random_range(0.02..=0.15);
    let shape = match rng.random_range(0..3) {
        0 => PropShape::Box { size: DVec3::new(s(rng), s(rng), s(rng)) },
        1 => PropShape::Cylinder { radius: s(rng) * 0.5, length: s(rng) * 2.0 },
        _ => PropShape::Sphere { radius: s(rng) * 0.6 },
    };
    let axis = random_unit(rng);
    let rot = DQuat::from_axis_angle(axis, rng.random_range(0.0..std::f64::consts::TAU));
    // keep it in front of the near plane
    let centre = DVec3::new(centre.x, centre.y, centre.z.max(0.15));
    // the colour is drawn before the look, as the sets rendered before have it
    let color = random_color(rng);
    let look = Look { tint: [1.0; 3], specular: rng.random_range(0.0..=0.8), shininess: rng.random_range(4.0..=64.0), paint: 0.0 };
    Prop { shape, pose: DAffine3::from_rotation_translation(rot, centre), color, look, in_mask: false }
}

/// Colours of floors and tables: dark grey, black, wood, light grey, white laminate.
const FLOOR_COLOURS: [[f64; 3]; 5] = [[0.25, 0.25, 0.27], [0.06, 0.06, 0.07], [0.55, 0.38, 0.22], [0.62, 0.62, 0.6], [0.85, 0.85, 0.82]];

/// A 4 x 4 m slab whose top is the base's z = 0, shifted a little, in a floor's colour.
fn floor_slab<R: Rng>(t_cam_base: DAffine3, rng: &mut R) -> Prop {
    let c = FLOOR_COLOURS[rng.random_range(0..FLOOR_COLOURS.len())];
    let k = rng.random_range(0.8..=1.2);
    let centre = DVec3::new(rng.random_range(-0.5..=0.5), rng.random_range(-0.5..=0.5), -0.011);
    let yaw = DQuat::from_rotation_z(rng.random_range(0.0..std::f64::consts::TAU));
    Prop {
        shape: PropShape::Box { size: DVec3::new(4.0, 4.0, 0.02) },
        pose: t_cam_base * DAffine3::from_rotation_translation(yaw, centre),
        color: c.map(|v| (v * k).min(1.0)),
        look: Look { tint: [1.0; 3], specular: rng.random_range(0.0..=0.5), shininess: rng.random_range(4.0..=48.0), paint: 0.0 },
        in_mask: false,
    }
}

/// A cylinder on the last link's axis (`flange`: its camera-frame pose, z out of the arm)
/// where the hand is mounted, 6-10 cm across and 3-9 cm long, starting 8 cm out: a
/// force-torque sensor, a tool changer or an adapter (bare metal in 70 %, else black).
fn flange_adapter<R: Rng>(flange: DAffine3, rng: &mut R) -> Prop {
    let (radius, length) = (rng.random_range(0.03..=0.05), rng.random_range(0.03..=0.09));
    let pose = flange * DAffine3::from_translation(DVec3::new(0.0, 0.0, 0.08 + length / 2.0));
    let (color, look) = metal_or_black(rng);
    Prop { shape: PropShape::Cylinder { radius, length }, pose, color, look, in_mask: false }
}

/// A spacer on `link` 3-10 cm long, 3-4.5 cm in radius: bare metal in 70 %, else black.
fn random_spacer<R: Rng>(link: usize, rng: &mut R) -> super::Spacer {
    let (length, radius) = (rng.random_range(0.03..=0.10), rng.random_range(0.03..=0.045));
    let (color, look) = metal_or_black(rng);
    super::Spacer { link, length, radius, color, look }
}

/// Bare metal (grey 0.55-0.85, glossy) in 70 %, else black plastic.
fn metal_or_black<R: Rng>(rng: &mut R) -> ([f64; 3], Look) {
    if rng.random_bool(0.7) {
        ([rng.random_range(0.55..=0.85); 3], Look { tint: [1.0; 3], specular: rng.random_range(0.6..=1.0), shininess: rng.random_range(32.0..=128.0), paint: 0.0 })
    } else {
        ([rng.random_range(0.04..=0.15); 3], Look { tint: [1.0; 3], specular: rng.random_range(0.1..=0.5), shininess: rng.random_range(8.0..=48.0), paint: 0.0 })
    }
}

/// An object held past the last joint (`flange`: that link's camera-frame pose, its z axis
/// pointing out of the arm): a board, half of them with a 4 x 3 checker of dark squares on
/// one face; a block; or a rod; 0.12-0.3 m out along z, where a hand's fingers hold it.
fn held_object<R: Rng>(flange: DAffine3, rng: &mut R) -> Vec<Prop> {
    let at = DVec3::new(rng.random_range(-0.04..=0.04), rng.random_range(-0.04..=0.04), rng.random_range(0.12..=0.3));
    let rot = DQuat::from_axis_angle(random_unit(rng), rng.random_range(0.0..std::f64::consts::TAU));
    let pose = flange * DAffine3::from_rotation_translation(rot, at);
    let look = Look { tint: [1.0; 3], specular: rng.random_range(0.0..=0.6), shininess: rng.random_range(8.0..=64.0), paint: 0.0 };
    match rng.random_range(0..3) {
        0 => {
            let (w, h, t) = (rng.random_range(0.12..=0.3), rng.random_range(0.1..=0.25), rng.random_range(0.004..=0.02));
            let light = rng.random_range(0.8..=1.0);
            let mut out = vec![Prop { shape: PropShape::Box { size: DVec3::new(w, h, t) }, pose, color: [light; 3], look, in_mask: false }];
            if rng.random_bool(0.5) {
                // dark squares on alternate cells, a hair proud of the face
                let (cw, ch) = (w / 4.0, h / 3.0);
                for (i, j) in (0..4).flat_map(|i| (0..3).map(move |j| (i, j))).filter(|(i, j)| (i + j) % 2 == 0) {
                    let c = DVec3::new((i as f64 + 0.5) * cw - w / 2.0, (j as f64 + 0.5) * ch - h / 2.0, t / 2.0 + 0.001);
                    out.push(Prop { shape: PropShape::Box { size: DVec3::new(cw, ch, 0.002) }, pose: pose * DAffine3::from_translation(c), color: [0.05; 3], look, in_mask: false });
                }
            }
            out
        }
        1 => {
            let s = |rng: &mut R| rng.random_range(0.04..=0.12);
            vec![Prop { shape: PropShape::Box { size: DVec3::new(s(rng), s(rng), s(rng)) }, pose, color: random_color(rng), look, in_mask: false }]
        }
        _ => vec![Prop { shape: PropShape::Cylinder { radius: rng.random_range(0.01..=0.03), length: rng.random_range(0.1..=0.3) }, pose, color: random_color(rng), look, in_mask: false }],
    }
}

pub(super) fn to_rgb(c: [f64; 3]) -> Rgb<u8> {
    Rgb(c.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8))
}

/// A random crop of `img` at `w` x `h` (scaled up first when it is smaller).
pub fn random_crop<R: Rng>(img: &RgbImage, w: u32, h: u32, rng: &mut R) -> RgbImage {
    let scale = (w as f64 / img.width().max(1) as f64).max(h as f64 / img.height().max(1) as f64).max(1.0) * rng.random_range(1.0..=1.5);
    let (sw, sh) = (((img.width() as f64 * scale).ceil() as u32).max(w), ((img.height() as f64 * scale).ceil() as u32).max(h));
    let big = if (sw, sh) == img.dimensions() { img.clone() } else { image::imageops::resize(img, sw, sh, image::imageops::FilterType::Triangle) };
    let x = rng.random_range(0..=sw - w);
    let y = rng.random_range(0..=sh - h);
    image::imageops::crop_imm(&big, x, y, w, h).to_image()
}

/// The procedural backgrounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pattern {
    Noise,
    Gradient,
    Stripes,
    Checkers,
    Polygons,
}

pub const PATTERNS: [Pattern; 5] = [Pattern::Noise, Pattern::Gradient, Pattern::Stripes, Pattern::Checkers, Pattern::Polygons];

/// One of the procedural patterns, chosen at random.
pub fn procedural_background<R: Rng>(w: u32, h: u32, rng: &mut R) -> RgbImage {
    let p = PATTERNS[rng.random_range(0..PATTERNS.len())];
    pattern(p, w, h, rng)
}

/// A `w` x `h` image of pattern `p` with random colours and geometry.
pub fn pattern<R: Rng>(p: Pattern, w: u32, h: u32, rng: &mut R) -> RgbImage {
    let (a, b) = (random_color(rng), random_color(rng));
    let mix = |t: f64| -> [f64; 3] { [0, 1, 2].map(|i| a[i] + (b[i] - a[i]) * t) };
    let angle: f64 = rng.random_range(0.0..std::f64::consts::PI);
    let dir = DVec2::new(angle.cos(), angle.sin());
    let diag = ((w * w + h * h) as f64).sqrt().max(1.0);
    match p {
        Pattern::Gradient => RgbImage::from_fn(w, h, |x, y| {
            let t = (DVec2::new(x as f64, y as f64).dot(dir) / diag + 1.0) * 0.5;
            to_rgb(mix(t.clamp(0.0, 1.0)))
        }),
        Pattern::Stripes => {
            let period = rng.random_range(6.0..=diag / 4.0f64.max(1.0)).max(2.0);
            RgbImage::from_fn(w, h, |x, y| {
                let t = DVec2::new(x as f64, y as f64).dot(dir) / period;
                to_rgb(if t.rem_euclid(1.0) < 0.5 { a } else { b })
            })
        }
        Pattern::Checkers => {
            let cell = rng.random_range(8.0..=(w.min(h) as f64 / 3.0).max(9.0));
            let (s, c) = angle.sin_cos();
            RgbImage::from_fn(w, h, |x, y| {
                let (u, v) = (x as f64 * c - y as f64 * s, x as f64 * s + y as f64 * c);
                let k = (u / cell).floor() as i64 + (v / cell).floor() as i64;
                to_rgb(if k.rem_euclid(2) == 0 { a } else { b })
            })
        }
        Pattern::Noise => value_noise(w, h, a, b, rng),
        Pattern::Polygons => {
            let mut img = RgbImage::from_pixel(w, h, to_rgb(a));
            for _ in 0..rng.random_range(3..=12) {
                let n = rng.random_range(3..=6);
                let centre = DVec2::new(rng.random_range(0.0..=w as f64), rng.random_range(0.0..=h as f64));
                let r = rng.random_range(0.05..=0.4) * diag;
                let mut angles: Vec<f64> = (0..n).map(|_| rng.random_range(0.0..std::f64::consts::TAU)).collect();
                angles.sort_by(f64::total_cmp);
                let poly: Vec<DVec2> = angles.iter().map(|t| centre + DVec2::new(t.cos(), t.sin()) * r * rng.random_range(0.5..=1.0)).collect();
                fill_polygon(&mut img, &poly, to_rgb(random_color(rng)));
            }
            img
        }
    }
}

/// Multi-octave value noise between two colours.
fn value_noise<R: Rng>(w: u32, h: u32, a: [f64; 3], b: [f64; 3], rng: &mut R) -> RgbImage {
    let mut acc = vec![0.0f64; (w * h) as usize];
    let mut amp = 1.0;
    let mut total = 0.0;
    let mut cell = rng.random_range(16.0..=96.0f64);
    for _ in 0..4 {
        let (gw, gh) = ((w as f64 / cell).ceil() as usize + 2, (h as f64 / cell).ceil() as usize + 2);
        let grid: Vec<f64> = (0..gw * gh).map(|_| rng.random_range(0.0..=1.0)).collect();
        for y in 0..h {
            for x in 0..w {
                let (fx, fy) = (x as f64 / cell, y as f64 / cell);
                let (ix, iy) = (fx.floor() as usize, fy.floor() as usize);
                let (tx, ty) = (smooth(fx.fract()), smooth(fy.fract()));
                let g = |i: usize, j: usize| grid[j * gw + i];
                let top = g(ix, iy) * (1.0 - tx) + g(ix + 1, iy) * tx;
                let bot = g(ix, iy + 1) * (1.0 - tx) + g(ix + 1, iy + 1) * tx;
                acc[(y * w + x) as usize] += amp * (top * (1.0 - ty) + bot * ty);
            }
        }
        total += amp;
        amp *= 0.5;
        cell = (cell / 2.0).max(1.0);
    }
    RgbImage::from_fn(w, h, |x, y| {
        let t = acc[(y * w + x) as usize] / total;
        to_rgb([0, 1, 2].map(|i| a[i] + (b[i] - a[i]) * t))
    })
}

fn smooth(t: f64) -> f64 {
    t * t * (3.0 - 2.0 * t)
}

/// Fills a polygon (even-odd rule, pixel centres).
fn fill_polygon(img: &mut RgbImage, poly: &[DVec2], c: Rgb<u8>) {
    let (w, h) = img.dimensions();
    let y0 = poly.iter().map(|p| p.y).fold(f64::INFINITY, f64::min).floor().max(0.0) as u32;
    let y1 = (poly.iter().map(|p| p.y).fold(f64::NEG_INFINITY, f64::max).ceil().max(0.0) as u32).min(h);
    for y in y0..y1 {
        let yc = y as f64 + 0.5;
        let mut xs: Vec<f64> = Vec::new();
        for i in 0..poly.len() {
            let (p, q) = (poly[i], poly[(i + 1) % poly.len()]);
            if (p.y <= yc) != (q.y <= yc) {
                xs.push(p.x + (yc - p.y) / (q.y - p.y) * (q.x - p.x));
            }
        }
        xs.sort_by(f64::total_cmp);
        for pair in xs.chunks(2) {
            if let [l, r] = pair {
                let (l, r) = ((l - 0.5).ceil().max(0.0) as u32, ((r - 0.5).floor() + 1.0).clamp(0.0, w as f64) as u32);
                for x in l..r.min(w) {
                    img.put_pixel(x, y, c);
                }
            }
        }
    }
}

/// Blur, then noise (as a sensor sees a blurred scene with its own noise).
pub fn apply_sensor(img: &RgbImage, s: &Sensor) -> RgbImage {
    let moved = if s.motion_blur.0 > 0.0 { motion_blur(img, s.motion_blur.0, s.motion_blur.1) } else { img.clone() };
    let blurred = if s.blur_sigma > 0.0 { image::imageops::blur(&moved, s.blur_sigma as f32) } else { moved };
    let mut out = if s.low_res > 1.0 { low_resolution(&blurred, s.low_res) } else { blurred };
    if s.noise_std > 0.0 {
        use rand::SeedableRng;
        let mut rng = rand::rngs::StdRng::seed_from_u64(s.noise_seed);
        let n = Normal::new(0.0, s.noise_std).expect("std > 0 checked");
        for v in out.iter_mut() {
            *v = (*v as f64 + n.sample(&mut rng)).round().clamp(0.0, 255.0) as u8;
        }
    }
    out
}

/// `img` as a camera with `factor` times fewer pixels across would take it, at its own size.
fn low_resolution(img: &RgbImage, factor: f64) -> RgbImage {
    use image::imageops::{resize, FilterType};
    let (w, h) = img.dimensions();
    let (sw, sh) = (((w as f64 / factor).round() as u32).max(1), ((h as f64 / factor).round() as u32).max(1));
    resize(&resize(img, sw, sh, FilterType::Triangle), w, h, FilterType::Triangle)
}

/// The mean of `img` over a line `len` pixels long at angle `angle` through each pixel (one
/// tap per pixel of length, nearest pixel, clamped at the borders).
fn motion_blur(img: &RgbImage, len: f64, angle: f64) -> RgbImage {
    let (w, h) = img.dimensions();
    let taps = (len.round() as i64).max(1) + 1;
    let (dx, dy) = (angle.cos() * len / (taps - 1).max(1) as f64, angle.sin() * len / (taps - 1).max(1) as f64);
    let offsets: Vec<(i64, i64)> = (0..taps).map(|t| t as f64 - (taps - 1) as f64 / 2.0).map(|t| ((t * dx).round() as i64, (t * dy).round() as i64)).collect();
    RgbImage::from_fn(w, h, |x, y| {
        let mut acc = [0u32; 3];
        for (ox, oy) in &offsets {
            let p = img.get_pixel((x as i64 + ox).clamp(0, w as i64 - 1) as u32, (y as i64 + oy).clamp(0, h as i64 - 1) as u32);
            (0..3).for_each(|c| acc[c] += p[c] as u32);
        }
        let n = offsets.len() as u32;
        Rgb(acc.map(|a| ((a + n / 2) / n) as u8))
    })
}

/// JPEG bytes of `img` at `quality` (1..=100).
pub fn encode_jpeg(img: &RgbImage, quality: u8) -> Result<Vec<u8>> {
    let mut bytes = Vec::new();
    let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, quality.clamp(1, 100));
    img.write_with_encoder(enc).context("cannot encode JPEG")?;
    Ok(bytes)
}
