//! `experiments render`: what a triangle budget for the robot's visuals buys (images/s on
//! this machine's renderer, and `synth`'s frames/s as a whole) and what it costs (mask
//! pixels and keypoint visibility labels that differ from the full meshes' on the same
//! scenes). Writes docs/render.md.

use super::synth_rgb::{synth, SynthArgs};
use super::{command_line, RobotArgs};
use anyhow::Result;
use robokeygen::gpu::GpuContext;
use robokeygen::render::bench::{bench_render, fidelity, sampled_scenes, FidelityRow, RenderBenchRow};
use robokeygen::render::{RobotGeometry, Renderer};
use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::Arc;

#[derive(clap::Args, Debug)]
pub struct RenderExpArgs {
    #[arg(long, default_value = "docs/render.md")]
    pub out: PathBuf,
    /// Triangle budgets to compare with the full meshes.
    #[arg(long, value_delimiter = ',', default_value = "40000,20000,10000,5000")]
    pub budgets: Vec<usize>,
    /// Views (random cameras, seed 11) on which masks and labels are compared.
    #[arg(long, default_value_t = 60)]
    pub frames: usize,
    /// Views timed per renderer setting (xbox62, 640 x 480).
    #[arg(long, default_value_t = 20)]
    pub speed_frames: usize,
    /// Frames of a whole `synth` run (randomised, xbox62, default renderers) timed per budget; 0 skips it.
    #[arg(long, default_value_t = 60)]
    pub synth_frames: usize,
    /// Where the timed `synth` runs write (removed and rewritten each time).
    #[arg(long, default_value = "runs/render-exp")]
    pub work_dir: PathBuf,
    #[command(flatten)]
    pub robot: RobotArgs,
}

struct Budget {
    label: String,
    speed: Vec<RenderBenchRow>,
    fidelity: Option<FidelityRow>,
    synth_fps: Option<f64>,
    triangles: usize,
}

pub fn run(a: RenderExpArgs) -> Result<()> {
    let robot = a.robot.load()?;
    let ctx = Arc::new(GpuContext::new()?);
    let full_geometry = RobotGeometry::load(&robot)?;
    let mut full = Renderer::with_geometry(ctx.clone(), &robot, full_geometry.clone())?;
    let scenes = sampled_scenes(&robot, "random", a.frames, 11)?;
    let mut rows = Vec::new();
    let budgets: Vec<Option<usize>> = std::iter::once(None).chain(a.budgets.iter().map(|&b| Some(b))).collect();
    for b in budgets {
        let t = std::time::Instant::now();
        let (label, fid, speed, triangles) = match b {
            None => ("full meshes".to_string(), None, bench_render(&mut full, &robot, a.speed_frames)?, full.triangles()),
            Some(n) => {
                let mut r = Renderer::with_geometry(ctx.clone(), &robot, full_geometry.simplified(n))?;
                let fid = fidelity(&full, &r, &scenes)?;
                (format!("budget {n}"), Some(fid), bench_render(&mut r, &robot, a.speed_frames)?, r.triangles())
            }
        };
        let synth_fps = if a.synth_frames > 0 { Some(time_synth(&a, b)?) } else { None };
        eprintln!("experiments render: {label}: {triangles} triangles, {:.0} s", t.elapsed().as_secs_f64());
        rows.push(Budget { label, speed, fidelity: fid, synth_fps, triangles });
    }
    let md = report(&a, &rows, &ctx.describe());
    robokeygen::util::write_atomic(&a.out, md.as_bytes())?;
    eprintln!("experiments render: -> {}", a.out.display());
    Ok(())
}

/// Frames per second of a whole `synth` run (render, randomise, encode, write).
fn time_synth(a: &RenderExpArgs, triangles: Option<usize>) -> Result<f64> {
    let out = a.work_dir.join(match triangles {
        Some(n) => format!("synth-{n}"),
        None => "synth-full".into(),
    });
    if out.exists() {
        std::fs::remove_dir_all(&out)?;
    }
    let t = std::time::Instant::now();
    synth(SynthArgs { triangles, ..SynthArgs::new("xbox62", a.synth_frames, 3, 1, out, &a.robot) })?;
    Ok(a.synth_frames as f64 / t.elapsed().as_secs_f64())
}

fn report(a: &RenderExpArgs, rows: &[Budget], device: &str) -> String {
    let mut md = String::new();
    let _ = writeln!(md, "# Rendering at a triangle budget\n");
    let _ = writeln!(md, "Written by `{}` on {device}.\n", command_line());
    let _ = writeln!(
        md,
        "The robot's visuals simplified by meshoptimizer's edge collapse (`synth --triangles N`, `src/render/simplify.rs`) against the full meshes. \
         Speed: the renderer alone at 640 x 480 (xbox62, {} sampled views per setting), and a whole `synth` run of {} randomised frames \
         (render, backgrounds and props, sensor noise, JPEG and mask encoding, writing; default renderers). \
         Fidelity: {} views from random cameras (seed 11), each rendered with both geometries; mask pixels that differ (background or link id) \
         over the full meshes' robot pixels, and keypoints whose visibility label differs.\n",
        a.speed_frames, a.synth_frames, a.frames
    );
    let _ = writeln!(md, "| geometry | triangles | images/s, MSAA | images/s, one pass culled | synth frames/s | mask pixels changed | worst frame | visibility labels changed |");
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|");
    for r in rows {
        let speed = |name: &str| r.speed.iter().find(|s| s.setting == name).map_or("".into(), |s| format!("{:.2}", s.images_per_s));
        let synth = r.synth_fps.map_or("".into(), |f| format!("{f:.2}"));
        let (mask, worst, labels) = match &r.fidelity {
            Some(f) => (format!("{:.3} %", 100.0 * f.mask_changed), format!("{:.3} %", 100.0 * f.mask_changed_max), format!("{} of {}", f.labels_changed, f.labels)),
            None => ("(reference)".into(), "".into(), "".into()),
        };
        let _ = writeln!(md, "| {} | {} | {} | {} | {synth} | {mask} | {worst} | {labels} |", r.label, r.triangles, speed("MSAA"), speed("one pass, culled"));
    }
    md
}
