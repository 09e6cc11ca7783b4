//! The GPU joint-angle network against candle's AngleNet::forward on the shipped Panda
//! weights, at awkward row counts, with plans reused across row counts. Skips when no
//! adapter exists unless ROBOKEYGEN_REQUIRE_GPU=1.

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use rand::{rngs::StdRng, Rng, SeedableRng};
use robokeygen::gpu::{GpuAngleNet, GpuContext};
use robokeygen::lift::builtin_weights_dir;
use robokeygen::nn::angles::AngleNet;
use robokeygen::nn::weights::{load_into, paths, read_config, AngleConfig};
use robokeygen::robot::{PackageMap, RobotModel};
use std::sync::{Arc, OnceLock};

fn ctx() -> Option<Arc<GpuContext>> {
    static CTX: OnceLock<Option<Arc<GpuContext>>> = OnceLock::new();
    CTX.get_or_init(|| robokeygen::gpu::context_or_skip("gpu_angles").unwrap().map(Arc::new)).clone()
}

/// The shipped angle network in candle, and 3N for the built-in Panda.
fn candle_net() -> (AngleNet, usize) {
    let robot = RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default()).unwrap();
    let (aj, as_) = paths(&builtin_weights_dir(), "angles");
    let cfg: AngleConfig = read_config(&aj).unwrap();
    assert_eq!(cfg.arch.points, robot.keypoints.len(), "shipped angles.json does not match the Panda's keypoints");
    let vm = VarMap::new();
    let net = AngleNet::new(&cfg.arch, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
    load_into(&vm, &as_).unwrap();
    (net, 3 * robot.keypoints.len())
}

fn reference(net: &AngleNet, x: &[f32], rows: usize, n3: usize) -> Vec<f32> {
    let t = Tensor::from_vec(x.to_vec(), (rows, n3), &Device::Cpu).unwrap();
    net.forward(&t).unwrap().flatten_all().unwrap().to_vec1().unwrap()
}

/// Base-frame points in metres, as AngleFrame::input makes them (the Panda reaches ~1 m).
fn rand_input(rng: &mut StdRng, rows: usize, n3: usize) -> Vec<f32> {
    (0..rows * n3).map(|_| rng.random_range(-1.0f32..1.0)).collect()
}

/// max |a - b| / max |b|
fn rel_diff(got: &[f32], want: &[f32]) -> f32 {
    assert_eq!(got.len(), want.len());
    let scale = want.iter().fold(0f32, |m, v| m.max(v.abs()));
    assert!(scale > 0.1, "reference output is degenerate (max |out| {scale})");
    got.iter().zip(want).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max) / scale
}

#[test]
fn angle_forward_matches_candle_at_awkward_row_counts() {
    let Some(ctx) = ctx() else { return };
    let (net, n3) = candle_net();
    let gpu = GpuAngleNet::load(ctx, &builtin_weights_dir()).unwrap();
    assert_eq!(gpu.cfg, net.cfg);
    let dof = net.cfg.dof;
    let mut rng = StdRng::seed_from_u64(1);
    let mut worst = 0f32;
    for rows in [1, 7, 33, 70] {
        let x = rand_input(&mut rng, rows, n3);
        let want = reference(&net, &x, rows, n3);
        let got = gpu.forward(&x, rows).unwrap();
        assert_eq!(got.len(), rows * dof);
        let e = rel_diff(&got, &want);
        eprintln!("rows {rows}: max rel diff {e:.2e}");
        assert!(e <= 1e-4, "rows {rows}: max abs diff / max |out| = {e}");
        worst = worst.max(e);
    }
    eprintln!("worst max rel diff {worst:.2e}");
}

#[test]
fn plans_are_reused_across_row_counts() {
    let Some(ctx) = ctx() else { return };
    let (net, n3) = candle_net();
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
        let e = rel_diff(got, &reference(&net, x, rows, n3));
        assert!(e <= 1e-4, "rows {rows}: max rel diff {e}");
    }
    // a row's answer does not depend on the batch around it
    let one = gpu.forward(&xl[..n3], 1).unwrap();
    let e = rel_diff(&one, &large[..net.cfg.dof]);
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
