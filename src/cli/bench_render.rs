//! `bench render`: the renderer's images/s at 640 x 480 with the full robot.

use super::RobotArgs;
use anyhow::Result;
use robokeygen::render::bench::{bench_render, bench_table};
use robokeygen::render::Renderer;

#[derive(clap::Args, Debug)]
pub struct BenchRenderArgs {
    /// Sampled views timed per setting (after one warm-up render).
    #[arg(long, default_value_t = 40)]
    pub frames: usize,
    /// Simplify the robot's visuals to about N triangles first (as `synth --triangles N`).
    #[arg(long, value_name = "N")]
    pub triangles: Option<usize>,
    #[command(flatten)]
    pub robot: RobotArgs,
}

pub fn run(a: BenchRenderArgs) -> Result<()> {
    let robot = a.robot.load()?;
    let mut geometry = robokeygen::render::RobotGeometry::load(&robot)?;
    if let Some(n) = a.triangles {
        geometry = geometry.simplified(n.max(1));
    }
    let mut r = Renderer::with_geometry(std::sync::Arc::new(robokeygen::gpu::GpuContext::new()?), &robot, geometry)?;
    outln!("bench render: {} triangles, 640x480 (xbox62), on {}", r.triangles(), r.context().describe());
    let rows = bench_render(&mut r, &robot, a.frames)?;
    outln!("{}", bench_table(&rows));
    Ok(())
}
