//! The renderer's speed: images/s of the full robot at the xbox62 preset's 640 x 480 with
//! MSAA (two geometry passes), one pass, and one pass with back faces culled; then the same
//! frames with the robot 16x smaller on screen, whose cost is per triangle (vertex and
//! setup), not per pixel. A figure, not a test: nothing here asserts a speed.

use super::{Renderer, Scene};
use crate::camera::Intrinsics;
use crate::data::synth::{sample_view, CameraRig};
use crate::robot::RobotModel;
use anyhow::Result;
use rand::SeedableRng;

#[derive(Debug, Clone)]
pub struct RenderBenchRow {
    pub setting: &'static str,
    pub frames: usize,
    pub images_per_s: f64,
    pub triangles_per_s: f64,
}

/// `frames` sampled views (seed 1) timed per setting after one warm-up render; the
/// renderer's msaa and culling are restored afterwards.
pub fn bench_render(r: &mut Renderer, robot: &RobotModel, frames: usize) -> Result<Vec<RenderBenchRow>> {
    let scenes = sampled_scenes(robot, "xbox62", frames, 1)?;
    let small: Vec<Scene> = scenes.iter().map(|s| Scene::new(Intrinsics { fx: s.intrinsics.fx / 16.0, fy: s.intrinsics.fy / 16.0, ..s.intrinsics }, s.t_cam_base, s.q.clone())).collect();
    let saved = (r.msaa, r.cull_back_faces);
    let mut rows = Vec::new();
    for (setting, msaa, cull, set) in [("MSAA", true, false, &scenes), ("one pass", false, false, &scenes), ("one pass, culled", false, true, &scenes), ("robot 16x smaller, one pass, culled", false, true, &small)] {
        (r.msaa, r.cull_back_faces) = (msaa, cull);
        let dt = time_renders(r, set);
        if dt.is_err() {
            (r.msaa, r.cull_back_faces) = saved;
        }
        let dt = dt?;
        let per_s = set.len() as f64 / dt;
        rows.push(RenderBenchRow { setting, frames: set.len(), images_per_s: per_s, triangles_per_s: per_s * r.triangles() as f64 });
    }
    (r.msaa, r.cull_back_faces) = saved;
    Ok(rows)
}

/// Seconds to render every scene of `set`, after one warm-up render of the first.
fn time_renders(r: &mut Renderer, set: &[Scene]) -> Result<f64> {
    r.render(&set[0])?;
    let t = std::time::Instant::now();
    for s in set {
        r.render(s)?;
    }
    Ok(t.elapsed().as_secs_f64())
}

/// The rows as a Markdown table.
pub fn bench_table(rows: &[RenderBenchRow]) -> String {
    let mut s = String::from("| setting | frames | images/s | ms/frame | M triangles/s |\n|---|---|---|---|---|\n");
    for r in rows {
        s.push_str(&format!("| {} | {} | {:.2} | {:.1} | {:.2} |\n", r.setting, r.frames, r.images_per_s, 1e3 / r.images_per_s, r.triangles_per_s / 1e6));
    }
    s.pop();
    s
}

/// What simplifying the meshes to a budget changes in rendered frames, against the full
/// meshes on the same scenes.
#[derive(Debug, Clone)]
pub struct FidelityRow {
    pub triangles: usize,
    pub frames: usize,
    /// Pixels whose mask value (background or link id) differs, over the full meshes'
    /// robot pixels, all frames together.
    pub mask_changed: f64,
    /// The worst frame's share.
    pub mask_changed_max: f64,
    /// (frame, keypoint) pairs whose `visible` flag differs, and how many there were.
    pub labels_changed: usize,
    pub labels: usize,
}

/// Renders every scene with `full` and with `simple` (same settings) and compares.
pub fn fidelity(full: &Renderer, simple: &Renderer, scenes: &[Scene]) -> Result<FidelityRow> {
    let (mut changed, mut robot_px, mut worst) = (0usize, 0usize, 0.0f64);
    let (mut labels_changed, mut labels) = (0, 0);
    for s in scenes {
        let (a, b) = (full.render(s)?, simple.render(s)?);
        let diff = a.mask.iter().zip(&b.mask).filter(|(x, y)| x != y).count();
        let px = a.mask.iter().filter(|&&m| m != 0).count();
        changed += diff;
        robot_px += px;
        worst = worst.max(diff as f64 / px.max(1) as f64);
        labels += a.keypoints.len();
        labels_changed += a.keypoints.iter().zip(&b.keypoints).filter(|(x, y)| x.visible() != y.visible()).count();
    }
    Ok(FidelityRow { triangles: simple.triangles(), frames: scenes.len(), mask_changed: changed as f64 / robot_px.max(1) as f64, mask_changed_max: worst, labels_changed, labels })
}

/// `frames` views of the robot alone drawn from `camera`'s rig (a preset name or `random`).
pub fn sampled_scenes(robot: &RobotModel, camera: &str, frames: usize, seed: u64) -> Result<Vec<Scene>> {
    let rig = CameraRig::from_camera_arg(camera)?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    (0..frames.max(1)).map(|_| sample_view(robot, &rig, &mut rng).map(|v| Scene::new(v.intrinsics, v.t_cam_base, v.q))).collect()
}
