//! The GPU score network and sampler against the candle reference
//! (robokeygen::gpu::selftest::sampler, which `robokeygen selftest gpu` runs too), batch
//! independence, plan reuse and bad shapes. Skips when no adapter exists unless
//! ROBOKEYGEN_REQUIRE_GPU=1.

use rand::{rngs::StdRng, SeedableRng};
use robokeygen::diffusion::{DdimConfig, VpSchedule};
use robokeygen::gpu::selftest::sampler::{self, random_nets, small_config, NORM_MEAN, NORM_STD};
use robokeygen::gpu::selftest::{rand_vec, Size};
use robokeygen::gpu::{GpuContext, GpuSampler};
use std::sync::{Arc, OnceLock};

fn ctx() -> Option<Arc<GpuContext>> {
    static CTX: OnceLock<Option<Arc<GpuContext>>> = OnceLock::new();
    CTX.get_or_init(|| robokeygen::gpu::context_or_skip("gpu_sampler").unwrap().map(Arc::new)).clone()
}

#[test]
fn score_forward_matches_candle() {
    let Some(ctx) = ctx() else { return };
    sampler::score_forward(&ctx).unwrap().assert_passed();
}

#[test]
fn sampler_matches_ddim_sample() {
    let Some(ctx) = ctx() else { return };
    let c = sampler::sampler(&ctx).unwrap();
    eprintln!("{}", c.line());
    c.assert_passed();
}

#[test]
fn a_frames_samples_do_not_depend_on_its_batch() {
    let Some(ctx) = ctx() else { return };
    let (_net, gpu) = random_nets(&ctx, 5).unwrap();
    let sampler = GpuSampler::new(gpu, NORM_MEAN, NORM_STD);
    let sched = VpSchedule::default();
    let mut rng = StdRng::seed_from_u64(6);
    let n3 = 3 * small_config().points;
    let cfg = DdimConfig { steps: 4, eta: 1.0, k: 3, t_start: 1.0, seed: 1 };
    let cond = rand_vec(&mut rng, 2 * n3, -1.0, 1.0);
    let both = sampler.sample(&cond, &[40, 41], None, &cfg, &sched).unwrap();
    let second = sampler.sample(&cond[n3..], &[41], None, &cfg, &sched).unwrap();
    assert_eq!(&both[3 * n3..], &second[..], "frame 41 alone differs from frame 41 in a batch");
    // the reused plan gives the same answer again
    assert_eq!(sampler.sample(&cond, &[40, 41], None, &cfg, &sched).unwrap(), both);
}

#[test]
fn bad_shapes_are_errors() {
    let Some(ctx) = ctx() else { return };
    let (_net, gpu) = random_nets(&ctx, 7).unwrap();
    let sampler = GpuSampler::new(gpu, NORM_MEAN, NORM_STD);
    let cfg = DdimConfig { steps: 2, eta: 1.0, k: 2, t_start: 1.0, seed: 1 };
    let sched = VpSchedule::default();
    let e = sampler.sample(&[0.0; 10], &[1], None, &cfg, &sched).unwrap_err().to_string();
    assert!(e.contains("cond has 10 values"), "{e}");
    let n3 = 3 * small_config().points;
    let e = sampler.sample(&vec![0.0; n3], &[1], Some(&[0.0; 3]), &cfg, &sched).unwrap_err().to_string();
    assert!(e.contains("init has 3 values"), "{e}");
    assert!(sampler.sample(&[], &[], None, &cfg, &sched).unwrap().is_empty());
}

/// The shipped weights/panda/lift.* (or ROBOKEYGEN_LIFT_DIR), K = 10, 20 steps.
#[test]
fn sampler_matches_ddim_sample_with_trained_weights() {
    let Some(ctx) = ctx() else { return };
    let c = sampler::sampler_trained(&ctx, Size::Full).unwrap();
    eprintln!("{}", c.line());
    c.assert_passed();
}
