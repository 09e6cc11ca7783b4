//! The GPU joint-angle network against candle's AngleNet::forward on the shipped Panda
//! weights (robokeygen::gpu::selftest::angles, which `robokeygen selftest gpu` runs too),
//! with plans reused across row counts, and bad input. Skips when no adapter exists unless
//! ROBOKEYGEN_REQUIRE_GPU=1.

use rand::{rngs::StdRng, SeedableRng};
use robokeygen::gpu::selftest::angles::{self, candle_net, rand_input, reference};
use robokeygen::gpu::selftest::rel_to_scale;
use robokeygen::gpu::{GpuAngleNet, GpuContext};
use robokeygen::lift::builtin_weights_dir;
use robokeygen::weights::paths;
use std::sync::{Arc, OnceLock};

fn ctx() -> Option<Arc<GpuContext>> {
    static CTX: OnceLock<Option<Arc<GpuContext>>> = OnceLock::new();
    CTX.get_or_init(|| robokeygen::gpu::context_or_skip("gpu_angles").unwrap().map(Arc::new)).clone()
}

#[test]
fn angle_forward_matches_candle_at_awkward_row_counts() {
    let Some(ctx) = ctx() else { return };
    let c = angles::forward(&ctx).unwrap();
    eprintln!("{}", c.line());
    c.assert_passed();
}

#[test]
fn plans_are_reused_across_row_counts() {
    let Some(ctx) = ctx() else { return };
    let (net, n3) = candle_net().unwrap();
    let gpu = GpuAngleNet::load(ctx, &builtin_weights_dir()).unwrap();
    let mut rng = StdRng::seed_from_u64(2);
    let (xa, xl, xb) = (rand_input(&mut rng, 7, n3), rand_input(&mut rng, 33, n3), rand_input(&mut rng, 7, n3));
    let first = gpu.forward(&xa, 7).unwrap();
    let large = gpu.forward(&xl, 33).unwrap();
    // the 7-row plan again with new input: its buffers are rewritten, not stale
    let other = gpu.forward(&xb, 7).unwrap();
    let again = gpu.forward(&xa, 7).unwrap();
    assert_eq!(first, again, "same rows, same input, same plan: answers differ");
    assert_ne!(first, other, "a new input at the same row count gave the old answer");
    for (rows, x, got) in [(7, &xa, &first), (33, &xl, &large), (7, &xb, &other)] {
        let e = rel_to_scale(got, &reference(&net, x, rows, n3).unwrap(), 0.1).unwrap();
        assert!(e <= 1e-4, "rows {rows}: max rel diff {e}");
    }
    // a row's answer does not depend on the batch around it
    let one = gpu.forward(&xl[..n3], 1).unwrap();
    let e = rel_to_scale(&one, &large[..net.cfg.dof], 0.1).unwrap();
    assert!(e <= 1e-5, "row 0 alone vs in a batch of 33: rel diff {e}");
    assert!(gpu.forward(&[], 0).unwrap().is_empty());
}

#[test]
fn bad_input_and_weights_are_errors() {
    let Some(ctx) = ctx() else { return };
    let gpu = GpuAngleNet::load(ctx.clone(), &builtin_weights_dir()).unwrap();
    let n3 = 3 * gpu.cfg.points;
    let e = gpu.forward(&vec![0.0; 2 * n3 + 1], 2).unwrap_err().to_string();
    assert!(e.contains("expected") && e.contains(&(2 * n3).to_string()), "{e}");

    let missing = std::env::temp_dir().join(format!("robokeygen-gpu-angles-missing-{}", std::process::id()));
    let e = format!("{:#}", GpuAngleNet::load(ctx.clone(), &missing).err().unwrap());
    assert!(e.contains("angles.json"), "{e}");

    // a config whose hidden widths do not match the tensors
    let dir = std::env::temp_dir().join(format!("robokeygen-gpu-angles-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (aj, as_) = paths(&builtin_weights_dir(), "angles");
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&aj).unwrap()).unwrap();
    v["arch"]["hidden"][0] = serde_json::json!(100);
    std::fs::write(dir.join("angles.json"), v.to_string()).unwrap();
    std::fs::copy(&as_, dir.join("angles.safetensors")).unwrap();
    let e = format!("{:#}", GpuAngleNet::load(ctx, &dir).err().unwrap());
    let _ = std::fs::remove_dir_all(&dir);
    assert!(e.contains("fc0.weight") && e.contains("angles.safetensors"), "{e}");
}
