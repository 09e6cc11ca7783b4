//! Every WGSL kernel against its candle (or plain Rust) reference on random inputs of
//! awkward sizes (robokeygen::gpu::selftest::kernels, which `robokeygen selftest gpu` runs
//! too), and device loss. Runs on lavapipe in CI; skips when no adapter exists unless
//! ROBOKEYGEN_REQUIRE_GPU=1.

use robokeygen::gpu::selftest::kernels;
use robokeygen::gpu::{kernels as gpu_kernels, Act, GpuContext};
use std::sync::OnceLock;

fn ctx() -> Option<&'static GpuContext> {
    static CTX: OnceLock<Option<GpuContext>> = OnceLock::new();
    CTX.get_or_init(|| robokeygen::gpu::context_or_skip("gpu_kernels").unwrap()).as_ref()
}

#[test]
fn linear_matches_candle_at_awkward_sizes() {
    let Some(ctx) = ctx() else { return };
    kernels::linear(ctx).unwrap().assert_passed();
}

#[test]
fn groupnorm_matches_groupnorm1d() {
    let Some(ctx) = ctx() else { return };
    kernels::groupnorm(ctx).unwrap().assert_passed();
}

#[test]
fn silu_and_gelu_match_candle() {
    let Some(ctx) = ctx() else { return };
    kernels::activations(ctx).unwrap().assert_passed();
}

#[test]
fn time_embedding_matches_reference() {
    let Some(ctx) = ctx() else { return };
    kernels::time_embedding(ctx).unwrap().assert_passed();
}

#[test]
fn philox_words_are_bit_exact() {
    let Some(ctx) = ctx() else { return };
    kernels::philox(ctx).unwrap().assert_passed();
}

#[test]
fn normals_match_noise_stream() {
    let Some(ctx) = ctx() else { return };
    let c = kernels::normals(ctx).unwrap();
    eprintln!("{}", c.line());
    c.assert_passed();
}

#[test]
fn ddim_update_matches_reference() {
    let Some(ctx) = ctx() else { return };
    kernels::ddim_update(ctx).unwrap().assert_passed();
}

#[test]
fn candidate_mean_and_spread_match_reference() {
    let Some(ctx) = ctx() else { return };
    kernels::reduce_candidates(ctx).unwrap().assert_passed();
}

#[test]
fn device_loss_is_an_error_and_a_new_context_works() {
    if ctx().is_none() {
        return;
    }
    let lost = GpuContext::new().unwrap();
    lost.device.destroy();
    let e = gpu_kernels::linear(&lost, &[1.0], &[1.0], None, 1, 1, 1, Act::None).unwrap_err().to_string();
    assert!(e.contains("lost"), "{e}");
    eprintln!("device loss reads: {e}");
    assert!(lost.is_lost());
    let fresh = GpuContext::new().unwrap();
    assert_eq!(gpu_kernels::linear(&fresh, &[2.0], &[3.0], None, 1, 1, 1, Act::None).unwrap(), vec![6.0]);
}
