//! Headless wgpu renderer of URDF robots: RGB (MSAA 4x), link-id mask and depth at a
//! camera's exact intrinsics, with keypoint visibility labels, for synthetic datasets.
//!
//! - [`geometry`]: URDF visuals (meshes via `mesh-loader`, boxes, cylinders, spheres) as
//!   indexed triangles in link frames, loaded once per robot.
//! - [`raster`]: the GPU side (`shaders/render.wgsl`): buffers, pipelines, read-back.
//! - [`simplify`]: the visuals at a triangle budget (meshoptimizer), for training renders.
//! - [`labels`]: in-image and occlusion flags per keypoint from the mask and depth.
//!
//! Conventions: camera frame with OpenCV axes (x right, y down, z forward); a camera point
//! projects to pixel (fx x/z + cx, fy y/z + cy) as `Intrinsics::project` says, pixel i's
//! centre at coordinate i. Mask: 0 background (and props), [`HELD_MASK_ID`] a prop the arm
//! holds when it is drawn into the mask ([`Prop::in_mask`]), else link index + 1. Depth:
//! camera z in metres, 0 where nothing was drawn.

pub mod bench;
pub mod clutter;
pub mod dataset;
pub mod geometry;
pub mod keypoint_choice;
pub mod labels;
pub mod randomise;
pub mod raster;
pub mod sheet;
pub mod simplify;

pub use geometry::RobotGeometry;
pub use labels::{pixel_of, KeypointLabel, VisibilityRule};
pub use raster::{MAX_LIGHTS, MAX_PROPS};

use crate::camera::Intrinsics;
use crate::gpu::GpuContext;
use crate::robot::RobotModel;
use anyhow::{bail, Result};
use glam::{DAffine3, DMat3, DVec3};
use raster::{CameraUniform, Draw, Raster, SlotData, UnitShape};
use std::sync::Arc;

/// A directional light, camera frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Light {
    /// Direction from the scene towards the light (need not be unit).
    pub direction: DVec3,
    /// Colour times intensity, linear RGB (1 = full white).
    pub color: [f64; 3],
}

/// How one link looks on top of its mesh colours.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Look {
    /// Multiplies the diffuse colour.
    pub tint: [f64; 3],
    /// Specular strength (0 = matte).
    pub specular: f64,
    /// Blinn-Phong exponent (>= 1).
    pub shininess: f64,
    /// Share of the surface painted `tint` instead of tinted by it: 0 keeps the mesh's
    /// colours (times `tint`), 1 paints the whole link `tint` (its white shell and black
    /// caps alike), for renders whose arm is any colour (`synth --paint`).
    pub paint: f64,
}

impl Default for Look {
    fn default() -> Self {
        Look { tint: [1.0; 3], specular: 0.3, shininess: 32.0, paint: 0.0 }
    }
}

/// A distractor shape's geometry (metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PropShape {
    Box { size: DVec3 },
    /// Along the shape frame's z axis, centred.
    Cylinder { radius: f64, length: f64 },
    Sphere { radius: f64 },
}

/// A distractor: occludes the robot, drawn in colour, in the mask only as a thing held.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prop {
    pub shape: PropShape,
    /// Shape frame -> camera frame.
    pub pose: DAffine3,
    pub color: [f64; 3],
    pub look: Look,
    /// Drawn into the mask as [`HELD_MASK_ID`]: a thing the arm holds, which moves with it
    /// and which the segmentation stage's crop must hold too. Keypoints behind it are
    /// occluded as behind any prop.
    pub in_mask: bool,
}

/// The mask value of a held prop drawn into the mask ([`Prop::in_mask`]); robots have fewer
/// links than this.
pub const HELD_MASK_ID: u16 = 255;

/// The link a mask value shows: None for the background, a prop or a held prop.
pub fn mask_link(m: u16) -> Option<usize> {
    match m {
        0 | HELD_MASK_ID => None,
        m => Some(m as usize - 1),
    }
}

/// A spacer between a link and what is mounted on it, as real arms carry a force-torque
/// sensor, a tool changer or an adapter plate between flange and hand: the links below
/// `link` are drawn `length` further out along the mount's axis (the z axis of `link`'s
/// child joint), and a cylinder of `radius` fills the gap, drawn, masked and judged for
/// occlusion as part of `link`. Keypoints stay where the URDF puts them, as a real arm's
/// labels, computed from its encoders, do: a detector trained on such frames learns to
/// answer the URDF's points with the hand moved out.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spacer {
    pub link: usize,
    pub length: f64,
    pub radius: f64,
    pub color: [f64; 3],
    pub look: Look,
}

/// What lies behind the robot.
#[derive(Debug, Clone, PartialEq)]
pub enum Background {
    Solid([u8; 3]),
    /// Must have the image's size.
    Image(image::RgbImage),
}

/// Everything one frame depends on.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    pub intrinsics: Intrinsics,
    /// Robot base -> camera.
    pub t_cam_base: DAffine3,
    /// Estimated joints (the robot's DOF vector).
    pub q: Vec<f64>,
    /// At most [`MAX_LIGHTS`].
    pub lights: Vec<Light>,
    pub ambient: [f64; 3],
    /// One per link, or empty for [`Look::default`] everywhere.
    pub looks: Vec<Look>,
    /// At most [`MAX_PROPS`], one fewer with a spacer.
    pub props: Vec<Prop>,
    pub background: Background,
    pub spacer: Option<Spacer>,
}

impl Scene {
    /// A plain scene: a key light above-left of the camera, a fill light, grey background.
    pub fn new(intrinsics: Intrinsics, t_cam_base: DAffine3, q: Vec<f64>) -> Scene {
        Scene {
            intrinsics,
            t_cam_base,
            q,
            lights: vec![
                Light { direction: DVec3::new(-0.4, -0.8, -0.6), color: [0.8; 3] },
                Light { direction: DVec3::new(0.6, 0.2, -0.8), color: [0.3; 3] },
            ],
            ambient: [0.25; 3],
            looks: Vec::new(),
            props: Vec::new(),
            background: Background::Solid([96, 96, 96]),
            spacer: None,
        }
    }
}

/// A rendered frame: images row-major, `width` x `height`.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub width: u32,
    pub height: u32,
    /// Composited over the background (anti-aliased edges).
    pub rgb: image::RgbImage,
    /// 0 = background or prop, else link index + 1 (sampled at pixel centres).
    pub mask: Vec<u16>,
    /// Camera z of the nearest surface, metres; 0 where nothing was drawn.
    pub depth: Vec<f32>,
    /// One per model point (`robot.keypoints.points` order).
    pub keypoints: Vec<KeypointLabel>,
}

impl Frame {
    /// Link shown at pixel (x, y), None for background or props or outside.
    pub fn link_at(&self, x: u32, y: u32) -> Option<usize> {
        if x >= self.width || y >= self.height {
            return None;
        }
        mask_link(self.mask[(y * self.width + x) as usize])
    }

    pub fn depth_at(&self, x: u32, y: u32) -> Option<f32> {
        (x < self.width && y < self.height).then(|| self.depth[(y * self.width + x) as usize])
    }
}

/// One robot's geometry on one device; renders [`Scene`]s to [`Frame`]s.
pub struct Renderer {
    robot: RobotModel,
    geometry: RobotGeometry,
    raster: Raster,
    pub rule: VisibilityRule,
    /// MSAA 4x on the colour image (default); off: one sample per pixel, faster.
    pub msaa: bool,
    /// Skip back faces (off by default: a URDF's meshes need not be closed or consistently
    /// wound). The Panda's are: on 10 views its masks change by at most 5 of ~20k pixels,
    /// and a single-pass frame renders about 7% faster on lavapipe (6.02 -> 6.46 images/s,
    /// the throughput test in tests/render.rs).
    pub cull_back_faces: bool,
}

fn mat4(t: &DAffine3) -> [[f32; 4]; 4] {
    let m = glam::DMat4::from(*t);
    m.to_cols_array_2d().map(|c| c.map(|v| v as f32))
}

fn normal4(m: &DMat3) -> [[f32; 4]; 4] {
    mat4(&DAffine3::from_mat3(m.inverse().transpose()))
}

fn check_finite(v: &[f64], what: &str) -> Result<()> {
    if v.iter().any(|x| !x.is_finite()) {
        bail!("scene: {what} {v:?}: expected finite numbers");
    }
    Ok(())
}

impl Renderer {
    /// On the best adapter (see [`GpuContext::new`]).
    pub fn new(robot: &RobotModel) -> Result<Renderer> {
        Self::with_context(Arc::new(GpuContext::new()?), robot)
    }

    /// On `ctx`, loading the robot's visuals.
    pub fn with_context(ctx: Arc<GpuContext>, robot: &RobotModel) -> Result<Renderer> {
        let geometry = RobotGeometry::load(robot)?;
        Self::with_geometry(ctx, robot, geometry)
    }

    /// On `ctx`, with visuals already loaded (for several renderers of one robot).
    pub fn with_geometry(ctx: Arc<GpuContext>, robot: &RobotModel, geometry: RobotGeometry) -> Result<Renderer> {
        if robot.chain.links.len() >= HELD_MASK_ID as usize {
            bail!("robot {:?}: {} links; the renderer's mask holds at most {}", robot.chain.name, robot.chain.links.len(), HELD_MASK_ID - 1);
        }
        let raster = Raster::new(ctx, &geometry.mesh, robot.chain.links.len())?;
        Ok(Renderer { robot: robot.clone(), geometry, raster, rule: VisibilityRule::default(), msaa: true, cull_back_faces: false })
    }

    pub fn geometry(&self) -> &RobotGeometry {
        &self.geometry
    }

    pub fn context(&self) -> &Arc<GpuContext> {
        &self.raster.ctx
    }

    /// Triangles drawn for the robot.
    pub fn triangles(&self) -> usize {
        self.geometry.mesh.triangles()
    }

    fn check(&self, s: &Scene) -> Result<()> {
        s.intrinsics.validate("scene intrinsics")?;
        if s.q.len() != self.robot.dof() {
            bail!("scene: q has {} joints; the robot {:?} has {} DOF", s.q.len(), self.robot.chain.name, self.robot.dof());
        }
        check_finite(&s.q, "q")?;
        check_finite(&s.t_cam_base.to_cols_array(), "t_cam_base")?;
        if s.lights.len() > MAX_LIGHTS {
            bail!("scene: {} lights; at most {MAX_LIGHTS}", s.lights.len());
        }
        let n_shapes = s.props.len() + s.spacer.is_some() as usize;
        if n_shapes > MAX_PROPS {
            bail!("scene: {} props and {} spacer; at most {MAX_PROPS} shapes", s.props.len(), s.spacer.is_some() as usize);
        }
        if let Some(sp) = &s.spacer {
            if sp.link >= self.robot.chain.links.len() {
                bail!("scene: spacer on link {}; the robot has {} links", sp.link, self.robot.chain.links.len());
            }
            if !(sp.length.is_finite() && sp.length >= 0.0 && sp.radius.is_finite() && sp.radius > 0.0) {
                bail!("scene: spacer length {} radius {}: expected length >= 0 and radius > 0, finite", sp.length, sp.radius);
            }
            check_finite(&sp.color, "spacer colour")?;
        }
        if !s.looks.is_empty() && s.looks.len() != self.robot.chain.links.len() {
            bail!("scene: {} looks; expected none or one per link ({})", s.looks.len(), self.robot.chain.links.len());
        }
        if let Background::Image(img) = &s.background {
            if img.width() != s.intrinsics.width || img.height() != s.intrinsics.height {
                bail!("scene: background image is {}x{}; expected the image size {}x{}", img.width(), img.height(), s.intrinsics.width, s.intrinsics.height);
            }
        }
        Ok(())
    }

    /// Renders `scene`; same scene, same device: same bytes.
    pub fn render(&self, scene: &Scene) -> Result<Frame> {
        self.check(scene)?;
        let k = &scene.intrinsics;
        let (w, h) = (k.width, k.height);
        let p = raster::proj_coeffs(k);
        let mut cam = CameraUniform {
            proj: p.map(|v| v as f32),
            range: [raster::NEAR as f32, raster::FAR as f32, w as f32, h as f32],
            ambient: [scene.ambient[0] as f32, scene.ambient[1] as f32, scene.ambient[2] as f32, 0.0],
            light_dir: [[0.0; 4]; MAX_LIGHTS],
            light_col: [[0.0; 4]; MAX_LIGHTS],
            counts: [scene.lights.len() as u32, 0, 0, 0],
        };
        for (i, l) in scene.lights.iter().enumerate() {
            check_finite(&l.direction.to_array(), "light direction")?;
            check_finite(&l.color, "light colour")?;
            let d = l.direction.normalize_or(DVec3::NEG_Z);
            cam.light_dir[i] = [d.x as f32, d.y as f32, d.z as f32, 0.0];
            cam.light_col[i] = [l.color[0] as f32, l.color[1] as f32, l.color[2] as f32, 0.0];
        }
        let mut links = self.robot.chain.fk(&scene.q);
        let spacer = match &scene.spacer {
            Some(sp) => Some((sp, spacer_mount(&self.robot.chain, &mut links, sp)?)),
            None => None,
        };
        let n_links = links.len();
        let look_data = |look: &Look, color: [f64; 3]| -> ([f32; 4], [f32; 4]) {
            let t = [look.tint[0] * color[0], look.tint[1] * color[1], look.tint[2] * color[2]];
            ([t[0] as f32, t[1] as f32, t[2] as f32, look.specular as f32], [look.shininess as f32, look.paint.clamp(0.0, 1.0) as f32, 0.0, 0.0])
        };
        let mut slots = vec![SlotData { model: [[0.0; 4]; 4], normal: [[0.0; 4]; 4], tint: [0.0; 4], shade: [0.0; 4], id: [0; 4] }; self.raster.n_slots];
        for (l, pose) in links.iter().enumerate() {
            let t = scene.t_cam_base * *pose;
            let look = scene.looks.get(l).copied().unwrap_or_default();
            let (tint, shade) = look_data(&look, [1.0; 3]);
            slots[l] = SlotData { model: mat4(&t), normal: normal4(&t.matrix3), tint, shade, id: [l as u32 + 1, 0, 0, 0] };
        }
        let mut draws = Vec::with_capacity(scene.props.len());
        for (i, prop) in scene.props.iter().enumerate() {
            let (shape, scale) = match prop.shape {
                PropShape::Box { size } => (UnitShape::Box, size),
                PropShape::Cylinder { radius, length } => (UnitShape::Cylinder, DVec3::new(radius, radius, length)),
                PropShape::Sphere { radius } => (UnitShape::Sphere, DVec3::splat(radius)),
            };
            if !(scale.is_finite() && scale.min_element() > 0.0) {
                bail!("scene: prop {i}: size {scale:?}: expected finite sizes > 0");
            }
            check_finite(&prop.pose.to_cols_array(), &format!("prop {i} pose"))?;
            let t = prop.pose * DAffine3::from_scale(scale);
            let (tint, shade) = look_data(&prop.look, prop.color);
            let slot = n_links + i;
            let id = if prop.in_mask { HELD_MASK_ID as u32 } else { 0 };
            slots[slot] = SlotData { model: mat4(&t), normal: normal4(&t.matrix3), tint, shade, id: [id, 0, 0, 0] };
            draws.push(Draw { shape, slot: slot as u32 });
        }
        if let Some((sp, mount)) = spacer {
            // the cylinder from the mount to the moved-out links, centred on the gap
            let t = scene.t_cam_base * mount * DAffine3::from_translation(DVec3::new(0.0, 0.0, sp.length / 2.0)) * DAffine3::from_scale(DVec3::new(sp.radius, sp.radius, sp.length.max(1e-4)));
            let (tint, shade) = look_data(&sp.look, sp.color);
            let slot = n_links + scene.props.len();
            slots[slot] = SlotData { model: mat4(&t), normal: normal4(&t.matrix3), tint, shade, id: [sp.link as u32 + 1, 0, 0, 0] };
            draws.push(Draw { shape: UnitShape::Cylinder, slot: slot as u32 });
        }
        let raw = self.raster.render(w, h, &cam, &slots, &draws, self.msaa, self.cull_back_faces)?;
        let rgb = composite(&raw.rgba, &scene.background, w, h);
        let points = self.robot.model_points_cam(&scene.t_cam_base, &scene.q);
        let keypoints = points
            .iter()
            .zip(&self.robot.keypoints.points)
            .map(|(p, mp)| labels::label_point(*p, k.project(*p), mp.link, &self.geometry.neighbours[mp.link], &raw.id, &raw.zcam, w, h, &self.rule))
            .collect();
        Ok(Frame { width: w, height: h, rgb, mask: raw.id, depth: raw.zcam, keypoints })
    }
}

/// Where a spacer on `link` starts, in `link`'s frame: the frame at rest of the joint that
/// mounts the next link on it (its z axis is the mount's axis). None when nothing is
/// mounted on `link`. The renderer moves the links out along this axis and the randomiser
/// moves what the hand holds along the same one, so both take it from here.
pub fn spacer_mount_frame(chain: &crate::robot::Chain, link: usize) -> Option<DAffine3> {
    chain.joints.iter().find(|j| j.parent == link).map(|j| j.origin)
}

/// The motion that carries what sits past a spacer of `length` on the mount `mount` (its
/// pose in any frame; the result is in that frame): a translation along the mount's z axis.
pub fn spacer_shift(mount: DAffine3, length: f64) -> DAffine3 {
    DAffine3::from_translation(mount.matrix3.z_axis * length)
}

/// Moves the links below `sp.link` out by `sp.length` along its mount's axis
/// ([`spacer_mount_frame`]; base-frame poses `links`, from FK) and returns the mount's
/// base-frame pose, where the spacer's cylinder starts.
fn spacer_mount(chain: &crate::robot::Chain, links: &mut [DAffine3], sp: &Spacer) -> Result<DAffine3> {
    let Some(at) = spacer_mount_frame(chain, sp.link) else {
        bail!("scene: spacer on link {:?}: nothing is mounted on it (no child joint)", chain.links[sp.link]);
    };
    let mount = links[sp.link] * at;
    let shift = spacer_shift(mount, sp.length);
    for l in 0..links.len() {
        if chain.ancestors(l).iter().any(|&j| chain.joints[j].parent == sp.link) {
            links[l] = shift * links[l];
        }
    }
    Ok(mount)
}

/// `rgba` is premultiplied by coverage (cleared to 0, MSAA-resolved): out = c + (1 - a) bg.
fn composite(rgba: &[u8], bg: &Background, w: u32, h: u32) -> image::RgbImage {
    let mut out = image::RgbImage::new(w, h);
    for (i, px) in out.pixels_mut().enumerate() {
        let s = &rgba[i * 4..i * 4 + 4];
        let b = match bg {
            Background::Solid(c) => *c,
            Background::Image(img) => img.as_raw()[i * 3..i * 3 + 3].try_into().unwrap_or([0; 3]),
        };
        let a = s[3] as u32;
        for c in 0..3 {
            px.0[c] = (s[c] as u32 + ((255 - a) * b[c] as u32 + 127) / 255).min(255) as u8;
        }
    }
    out
}
