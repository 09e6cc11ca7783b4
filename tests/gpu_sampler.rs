//! The GPU score network and sampler against the candle reference: a small random-weight
//! network (hidden 64, time 32, one block, 8 groups, 17 points) saved to a safetensors
//! file and read by both. Skips when no adapter exists unless ROBOKEYGEN_REQUIRE_GPU=1.

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use rand::{rngs::StdRng, Rng, SeedableRng};
use robokeygen::diffusion::{ddim_sample, DdimConfig, SampleInit, VpSchedule};
use robokeygen::gpu::{GpuContext, GpuSampler, GpuScoreNet};
use robokeygen::nn::score::{ScoreNet, ScoreNetConfig};
use std::sync::{Arc, OnceLock};

fn ctx() -> Option<Arc<GpuContext>> {
    static CTX: OnceLock<Option<Arc<GpuContext>>> = OnceLock::new();
    CTX.get_or_init(|| robokeygen::gpu::context_or_skip("gpu_sampler").unwrap().map(Arc::new)).clone()
}

const NORM_MEAN: [f64; 3] = [0.05, -0.1, 2.0];
const NORM_STD: [f64; 3] = [0.2, 0.25, 0.6];

fn cfg() -> ScoreNetConfig {
    ScoreNetConfig { points: 17, hidden: 64, time_dim: 32, blocks: 1, groups: 8, dropout: 0.0 }
}

/// A random candle ScoreNet (group-norm affines randomised too), and the same weights
/// read back from a safetensors file onto the device.
fn nets(ctx: &Arc<GpuContext>, seed: u64) -> (ScoreNet, GpuScoreNet) {
    let cfg = cfg();
    let vm = VarMap::new();
    let net = ScoreNet::new(&cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
    let mut rng = StdRng::seed_from_u64(seed);
    for (name, var) in vm.data().lock().unwrap().iter() {
        if name.contains("norm.") {
            let v: Vec<f32> = (0..cfg.hidden).map(|_| rng.random_range(0.5f32..1.5) - if name.ends_with("bias") { 1.0 } else { 0.0 }).collect();
            var.set(&Tensor::from_vec(v, cfg.hidden, &Device::Cpu).unwrap()).unwrap();
        }
    }
    let dir = std::env::temp_dir().join(format!("robokeygen-gpu-sampler-{}-{seed}", std::process::id()));
    let path = dir.join("lift.safetensors");
    robokeygen::nn::weights::save_tensors(&robokeygen::nn::weights::varmap_tensors(&vm), &path).unwrap();
    let gpu = GpuScoreNet::from_safetensors(ctx.clone(), &cfg, &path).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    (net, gpu)
}

fn rand_vec(rng: &mut StdRng, n: usize, scale: f32) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-scale..scale)).collect()
}

#[test]
fn score_forward_matches_candle() {
    let Some(ctx) = ctx() else { return };
    let (net, gpu) = nets(&ctx, 1);
    let mut rng = StdRng::seed_from_u64(2);
    let (b, n3) = (37, 3 * cfg().points);
    let x = rand_vec(&mut rng, b * n3, 2.0);
    let t: Vec<f32> = (0..b).map(|_| rng.random_range(1e-3f32..1.0)).collect();
    let cond: Vec<f32> = (0..b * n3).map(|i| if i % 3 == 2 { (i % 5 != 0) as u8 as f32 } else { rng.random_range(-1.0f32..1.0) }).collect();
    let d = Device::Cpu;
    let want: Vec<f32> = net
        .forward(&Tensor::from_vec(x.clone(), (b, n3), &d).unwrap(), &Tensor::from_vec(t.clone(), b, &d).unwrap(), &Tensor::from_vec(cond.clone(), (b, n3), &d).unwrap(), false)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let got = gpu.forward(&x, &t, &cond).unwrap();
    let scale = want.iter().fold(0f32, |m, v| m.max(v.abs()));
    let err = got.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
    assert!(scale > 0.1, "reference output is degenerate (max |eps| {scale})");
    assert!(err <= 1e-4 * scale, "score forward: max abs err {err} at output scale {scale}");
}

fn cpu_sample(net: &ScoreNet, cond: &[f32], frames: &[u64], init: Option<&[f32]>, cfg: &DdimConfig) -> Vec<f32> {
    let d = Device::Cpu;
    let n3 = 3 * net.cfg.points;
    let c = Tensor::from_vec(cond.to_vec(), (frames.len(), n3), &d).unwrap();
    let it = init.map(|p| Tensor::from_vec(p.to_vec(), (frames.len() * cfg.k, n3), &d).unwrap());
    let si = match &it {
        Some(t) => SampleInit::From(t),
        None => SampleInit::Noise,
    };
    ddim_sample(net, &VpSchedule::default(), &c, si, cfg, frames).unwrap().flatten_all().unwrap().to_vec1().unwrap()
}

/// Largest difference in metres after de-normalisation.
fn max_err_m(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).enumerate().map(|(i, (x, y))| ((x - y).abs() as f64) * NORM_STD[i % 3]).fold(0.0, f64::max)
}

#[test]
fn sampler_matches_ddim_sample() {
    let Some(ctx) = ctx() else { return };
    let (net, gpu) = nets(&ctx, 3);
    let sampler = GpuSampler::new(gpu, NORM_MEAN, NORM_STD);
    let sched = VpSchedule::default();
    let mut rng = StdRng::seed_from_u64(4);
    let n = cfg().points;
    let frames = [5u64, 0, 1 << 35];
    let cond = rand_vec(&mut rng, frames.len() * 3 * n, 1.0);
    // from noise, then online from a previous estimate
    let single = DdimConfig { steps: 6, eta: 1.0, k: 4, t_start: 1.0, seed: 9 };
    let prev = rand_vec(&mut rng, frames.len() * 4 * 3 * n, 1.5);
    let online = DdimConfig { steps: 3, eta: 1.0, k: 4, t_start: 0.3, seed: 10 };
    let ddim_eta0 = DdimConfig { steps: 5, eta: 0.0, k: 3, t_start: 1.0, seed: 11 };
    for (cfg, init) in [(single, None), (online, Some(&prev[..])), (ddim_eta0, None)] {
        let want = cpu_sample(&net, &cond, &frames, init, &cfg);
        let got = sampler.sample_reduced(&cond, &frames, init, &cfg, &sched).unwrap();
        // An untrained network's x0 estimate at t = 1 is (x - sqrt(1 - ab) eps) / sqrt(ab)
        // with 1 / sqrt(ab) = 152: its candidates are hundreds of metres wide, where f32
        // alone leaves 1e-4 m. So: 1e-4 m, or 1e-4 m per metre of output beyond a metre.
        let err = max_err_m(&got.candidates, &want);
        let scale = want.iter().enumerate().map(|(i, v)| (v.abs() as f64) * NORM_STD[i % 3]).fold(0.0, f64::max);
        eprintln!("{cfg:?}: max diff {err:.2e} m, output scale {scale:.1} m");
        assert!(err < 1e-4 * scale.max(1.0), "{cfg:?}: candidates differ by {err} m (output scale {scale} m)");
        // the reduction against the same figures from the CPU candidates
        for f in 0..frames.len() {
            let pt = |k: usize, p: usize, a: usize| want[((f * cfg.k + k) * n + p) * 3 + a] as f64 * NORM_STD[a] + NORM_MEAN[a];
            let mut spread = 0.0;
            for k in 0..cfg.k {
                let mut s = 0.0;
                for p in 0..n {
                    let d2: f64 = (0..3).map(|a| (pt(k, p, a) - (0..cfg.k).map(|kk| pt(kk, p, a)).sum::<f64>() / cfg.k as f64).powi(2)).sum();
                    s += d2.sqrt();
                }
                spread += s / n as f64;
            }
            spread /= cfg.k as f64;
            let tol = 1e-4 * scale.max(1.0);
            assert!((got.spread_m[f] as f64 - spread).abs() < tol, "frame {f}: spread {} vs {spread}", got.spread_m[f]);
            for p in 0..n {
                for a in 0..3 {
                    let m = (0..cfg.k).map(|k| pt(k, p, a)).sum::<f64>() / cfg.k as f64;
                    assert!((got.mean_m[(f * n + p) * 3 + a] as f64 - m).abs() < tol, "frame {f} point {p}: mean off");
                }
            }
        }
    }
}

#[test]
fn a_frames_samples_do_not_depend_on_its_batch() {
    let Some(ctx) = ctx() else { return };
    let (_net, gpu) = nets(&ctx, 5);
    let sampler = GpuSampler::new(gpu, NORM_MEAN, NORM_STD);
    let sched = VpSchedule::default();
    let mut rng = StdRng::seed_from_u64(6);
    let n3 = 3 * cfg().points;
    let cfg = DdimConfig { steps: 4, eta: 1.0, k: 3, t_start: 1.0, seed: 1 };
    let cond = rand_vec(&mut rng, 2 * n3, 1.0);
    let both = sampler.sample(&cond, &[40, 41], None, &cfg, &sched).unwrap();
    let second = sampler.sample(&cond[n3..], &[41], None, &cfg, &sched).unwrap();
    assert_eq!(&both[3 * n3..], &second[..], "frame 41 alone differs from frame 41 in a batch");
    // the reused plan gives the same answer again
    assert_eq!(sampler.sample(&cond, &[40, 41], None, &cfg, &sched).unwrap(), both);
}

#[test]
fn bad_shapes_are_errors() {
    let Some(ctx) = ctx() else { return };
    let (_net, gpu) = nets(&ctx, 7);
    let sampler = GpuSampler::new(gpu, NORM_MEAN, NORM_STD);
    let cfg = DdimConfig { steps: 2, eta: 1.0, k: 2, t_start: 1.0, seed: 1 };
    let sched = VpSchedule::default();
    let e = sampler.sample(&[0.0; 10], &[1], None, &cfg, &sched).unwrap_err().to_string();
    assert!(e.contains("cond has 10 values"), "{e}");
    let n3 = 3 * self::cfg().points;
    let e = sampler.sample(&vec![0.0; n3], &[1], Some(&[0.0; 3]), &cfg, &sched).unwrap_err().to_string();
    assert!(e.contains("init has 3 values"), "{e}");
    assert!(sampler.sample(&[], &[], None, &cfg, &sched).unwrap().is_empty());
}


/// With trained weights x0 stays near the data: the sampler from pure noise, 20 steps,
/// K = 10, must land within 1e-4 m of the candle sampler. Uses weights/panda/lift.* (or
/// the folder in ROBOKEYGEN_LIFT_DIR); skipped while no trained lifting weights exist.
#[test]
fn sampler_matches_ddim_sample_with_trained_weights() {
    use robokeygen::nn::weights::{load_into, paths, read_config, LiftConfig};
    let Some(ctx) = ctx() else { return };
    let dir = std::env::var("ROBOKEYGEN_LIFT_DIR").map(std::path::PathBuf::from).unwrap_or_else(|_| robokeygen::lift::builtin_weights_dir());
    let (lj, ls) = paths(&dir, "lift");
    if !lj.exists() {
        eprintln!("sampler_matches_ddim_sample_with_trained_weights: skipped, no {}", lj.display());
        return;
    }
    let lc: LiftConfig = read_config(&lj).unwrap();
    let vm = VarMap::new();
    let net = ScoreNet::new(&lc.arch, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
    load_into(&vm, &ls).unwrap();
    let (sampler, _) = GpuSampler::load(ctx, &dir).unwrap();
    let n = lc.arch.points;
    let mut rng = StdRng::seed_from_u64(8);
    // plausible conditions: NCCS points inside the image, all visible
    let frames = [3u64, 17];
    let cond: Vec<f32> = (0..frames.len() * 3 * n).map(|i| if i % 3 == 2 { 1.0 } else { rng.random_range(-0.3f32..0.3) }).collect();
    for cfg in [DdimConfig { steps: 20, eta: 1.0, k: 10, t_start: 1.0, seed: 0 }] {
        let d = Device::Cpu;
        let c = Tensor::from_vec(cond.clone(), (frames.len(), 3 * n), &d).unwrap();
        let want: Vec<f32> = ddim_sample(&net, &lc.schedule, &c, SampleInit::Noise, &cfg, &frames).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        let got = sampler.sample(&cond, &frames, None, &cfg, &lc.schedule).unwrap();
        let err = got.iter().zip(&want).enumerate().map(|(i, (a, b))| ((a - b).abs() as f64) * lc.norm_std[i % 3]).fold(0.0, f64::max);
        eprintln!("trained weights, {cfg:?}: max diff {err:.2e} m");
        assert!(err < 1e-4, "{cfg:?}: candidates differ by {err} m");
    }
}
