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
    let rig = CameraRig::from_camera_arg("xbox62")?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let scenes: Vec<Scene> = (0..frames.max(1)).map(|_| sample_view(robot, &rig, &mut rng).map(|v| Scene::new(v.intrinsics, v.t_cam_base, v.q))).collect::<Result<_>>()?;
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
