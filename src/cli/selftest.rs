//! `selftest gpu [--quick]`: the GPU path's parity checks against the CPU reference, from
//! the release binary alone (robokeygen::gpu::selftest; the tests run the same checks).

use anyhow::{bail, Result};
use robokeygen::gpu::selftest::{run_all, Size};
use robokeygen::gpu::GpuContext;
use std::sync::Arc;

#[derive(clap::Subcommand, Debug)]
pub enum Selftest {
    /// Every WGSL kernel against the CPU reference on small inputs, one line per check;
    /// exits 1 on any failure or when no GPU adapter is found.
    Gpu(SelftestGpuArgs),
}

#[derive(clap::Args, Debug)]
pub struct SelftestGpuArgs {
    /// Leave out the largest inputs (the compact detector, shipped-weights sampling at K = 10).
    #[arg(long)]
    pub quick: bool,
}

pub fn run(s: Selftest) -> Result<()> {
    match s {
        Selftest::Gpu(a) => gpu(a),
    }
}

fn gpu(a: SelftestGpuArgs) -> Result<()> {
    let ctx = Arc::new(GpuContext::new()?);
    outln!("adapter: {}", ctx.describe());
    let start = std::time::Instant::now();
    let size = if a.quick { Size::Quick } else { Size::Full };
    let checks = run_all(&ctx, size, |c| outln!("{}", c.line()));
    let failed = checks.iter().filter(|c| !c.passed()).count();
    outln!("selftest gpu{}: {} checks, {failed} failed, {:.1} s", if a.quick { " --quick" } else { "" }, checks.len(), start.elapsed().as_secs_f64());
    if failed > 0 {
        bail!("selftest gpu: {failed} of {} checks failed", checks.len());
    }
    Ok(())
}
