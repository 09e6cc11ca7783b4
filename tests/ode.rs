//! The probability-flow ODE sampler on a tiny random score network: shapes, cost against
//! tolerance, batch independence, agreement across tolerances and with many-step DDIM,
//! determinism and clear errors.

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use robokeygen::diffusion::{ddim_sample, ode_sample, stream_id, DdimConfig, NoiseStream, OdeConfig, OdeStats, SampleInit, VpSchedule};
use robokeygen::nn::score::{ScoreNet, ScoreNetConfig};
use std::collections::HashMap;

const POINTS: usize = 5;

fn arch() -> ScoreNetConfig {
    ScoreNetConfig { points: POINTS, hidden: 32, time_dim: 16, blocks: 1, groups: 8, dropout: 0.0 }
}

/// The net on plain tensors copied from `vm` (ops on Vars record a graph, and dropping
/// many-step DDIM's graph recursively overflows the stack).
fn detached(vm: &VarMap) -> ScoreNet {
    let ts: HashMap<String, Tensor> = vm.data().lock().unwrap().iter().map(|(k, v)| (k.clone(), v.as_tensor().detach())).collect();
    ScoreNet::new(&arch(), VarBuilder::from_tensors(ts, DType::F32, &Device::Cpu)).unwrap()
}

/// A tiny net's variables with reproducible pseudo-random weights (VarMap's own init is
/// unseeded): normals / sqrt(fan_in) for matrices, 0.1 normals for biases, GroupNorm as
/// initialised (weight 1, bias 0).
fn seeded_vars() -> VarMap {
    let vm = VarMap::new();
    ScoreNet::new(&arch(), VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
    {
        let vars = vm.data().lock().unwrap();
        let mut names: Vec<&String> = vars.keys().filter(|k| !k.contains("norm.")).collect();
        names.sort();
        for (i, name) in names.into_iter().enumerate() {
            let v = &vars[name];
            let dims = v.as_tensor().dims().to_vec();
            let scale = if dims.len() == 2 { 1.0 / (dims[1] as f32).sqrt() } else { 0.1 };
            let z: Vec<f32> = NoiseStream::new(99, i as u64).fill(v.as_tensor().elem_count()).iter().map(|z| z * scale).collect();
            v.set(&Tensor::from_vec(z, dims, &Device::Cpu).unwrap()).unwrap();
        }
    }
    vm
}

/// A tiny net with fixed pseudo-random weights.
fn net() -> ScoreNet {
    detached(&seeded_vars())
}

/// A fixed condition row per frame id (so frame 7's row is the same in any batch).
fn cond(frames: &[u64]) -> Tensor {
    let v: Vec<f32> = frames.iter().flat_map(|&f| (0..3 * POINTS).map(move |j| ((f as f32 + 1.0) * 0.37 + j as f32 * 0.91).sin())).collect();
    Tensor::from_vec(v, (frames.len(), 3 * POINTS), &Device::Cpu).unwrap()
}

fn run(net: &ScoreNet, frames: &[u64], cfg: &OdeConfig) -> (Vec<f32>, OdeStats) {
    let (x, st) = ode_sample(net, &VpSchedule::default(), &cond(frames), SampleInit::Noise, cfg, frames).unwrap();
    assert_eq!(x.dims2().unwrap(), (frames.len() * cfg.k, 3 * POINTS));
    (x.flatten_all().unwrap().to_vec1().unwrap(), st)
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max)
}

fn cfg(tol: f64) -> OdeConfig {
    OdeConfig { rtol: tol, atol: tol, k: 4, max_steps: 20_000, ..Default::default() }
}

#[test]
fn output_is_finite_and_stats_count_every_evaluation() {
    let net = net();
    let (x, st) = run(&net, &[0, 1, 2], &cfg(1e-3));
    assert!(x.iter().all(|v| v.is_finite()));
    assert!(x.iter().any(|&v| v != 0.0));
    assert_eq!((st.nfe_per_frame.len(), st.accepted.len(), st.rejected.len()), (3, 3, 3));
    for f in 0..3 {
        // start + 6 per attempted step (FSAL) + the final denoising evaluation
        assert_eq!(st.nfe_per_frame[f], 2 + 6 * (st.accepted[f] + st.rejected[f]), "{st:?}");
        assert!(st.accepted[f] >= 1);
    }
}

#[test]
fn tighter_tolerance_costs_more_and_converges() {
    let net = net();
    let frames = [0, 1];
    let (x3, s3) = run(&net, &frames, &cfg(1e-3));
    let (x5, s5) = run(&net, &frames, &cfg(1e-5));
    let (x6, s6) = run(&net, &frames, &cfg(1e-6));
    eprintln!("NFE per frame: tol 1e-3 {:?}, 1e-5 {:?}, 1e-6 {:?}", s3.nfe_per_frame, s5.nfe_per_frame, s6.nfe_per_frame);
    eprintln!("rejected: tol 1e-3 {:?}, 1e-5 {:?}, 1e-6 {:?}", s3.rejected, s5.rejected, s6.rejected);
    for f in 0..frames.len() {
        assert!(s5.nfe_per_frame[f] > s3.nfe_per_frame[f], "{s3:?} {s5:?}");
        assert!(s6.nfe_per_frame[f] > s5.nfe_per_frame[f], "{s5:?} {s6:?}");
    }
    // A random net's flow amplifies local errors (its eps does not match x, so eps / sigma
    // drives x to hundreds near t_end): bounds are relative to the solution's size.
    let scale = x6.iter().map(|v| v.abs()).fold(0.0, f32::max).max(1.0);
    let (d3, d5) = (max_diff(&x3, &x6) / scale, max_diff(&x5, &x6) / scale);
    eprintln!("max |x - x(tol 1e-6)| / max |x|: tol 1e-3 {d3:e}, tol 1e-5 {d5:e} (max |x| {scale})");
    assert!(d3 < 0.1, "default tolerance far from the tight solution: {d3}");
    assert!(d5 < 0.01 && d5 < d3, "tol 1e-5 not closer to the tight solution: {d5} vs {d3}");
}

#[test]
fn constant_eps_matches_the_exact_flow() {
    // With eps(x, t) = b the flow is exact in xbar = x / alpha against s = sigma / alpha
    // (dxbar/ds = b), so the denoised result equals the x0 estimate at t_start:
    // (z - sigma(1) b) / alpha(1), with z the start noise.
    let vm = seeded_vars();
    let b: Vec<f32> = (0..3 * POINTS).map(|j| 0.5 * (j as f32 * 1.3).cos()).collect();
    {
        let vars = vm.data().lock().unwrap();
        let w = &vars["out.weight"];
        w.set(&w.zeros_like().unwrap()).unwrap();
        vars["out.bias"].set(&Tensor::from_vec(b.clone(), 3 * POINTS, &Device::Cpu).unwrap()).unwrap();
    }
    let net = detached(&vm);
    let frames = [1, 6];
    let sched = VpSchedule::default();
    let c = cfg(1e-3);
    let (x, st) = run(&net, &frames, &c);
    // The start noise, read back from the sampler: eta = 0 DDIM with one step returns
    // the x0 estimate at t = 1 from the same noise, exactly the reference.
    let dcfg = DdimConfig { steps: 1, eta: 0.0, k: c.k, t_start: 1.0, seed: c.seed };
    let d = ddim_sample(&net, &sched, &cond(&frames), SampleInit::Noise, &dcfg, &frames).unwrap();
    let d: Vec<f32> = d.flatten_all().unwrap().to_vec1().unwrap();
    let z = NoiseStream::new(c.seed, stream_id(1, 0)).fill(c.k * 3 * POINTS);
    let (s1, a1) = ((1.0 - sched.alpha_bar(1.0)).sqrt() as f32, sched.alpha_bar(1.0).sqrt() as f32);
    let exact: Vec<f32> = z.iter().enumerate().map(|(i, z)| (z - s1 * b[i % (3 * POINTS)]) / a1).collect();
    let scale = exact.iter().map(|v| v.abs()).fold(0.0, f32::max);
    assert!(max_diff(&d[..exact.len()], &exact) < 1e-5 * scale, "reference and one-step DDIM disagree");
    let err = max_diff(&x, &d) / scale;
    eprintln!("constant eps: max relative error {err:e}, NFE {:?}", st.nfe_per_frame);
    assert!(err < 1e-3, "ode result off the exact flow by {err} (relative)");
}

#[test]
fn agrees_with_many_step_deterministic_ddim() {
    // DDIM with eta = 0 is a first-order solver of the same flow; its last step returns the
    // x0 estimate at t = 1/steps, so set t_end to match.
    let net = net();
    let frames = [4, 5];
    let steps = 1000;
    let ode_cfg = OdeConfig { t_end: 1.0 / steps as f64, ..cfg(1e-6) };
    let (x, _) = run(&net, &frames, &ode_cfg);
    let dcfg = DdimConfig { steps, eta: 0.0, k: ode_cfg.k, t_start: 1.0, seed: ode_cfg.seed };
    let d = ddim_sample(&net, &VpSchedule::default(), &cond(&frames), SampleInit::Noise, &dcfg, &frames).unwrap();
    let d: Vec<f32> = d.flatten_all().unwrap().to_vec1().unwrap();
    let scale = x.iter().map(|v| v.abs()).fold(0.0, f32::max);
    let diff = max_diff(&x, &d);
    eprintln!("max |ode - ddim({steps})| = {diff:e} (max |x| {scale})");
    assert!(diff < 0.02 * scale.max(1.0), "ode and ddim disagree: {diff}");
}

#[test]
fn a_frame_does_not_depend_on_its_batch() {
    let net = net();
    let c = cfg(1e-3);
    let (both, sb) = run(&net, &[3, 7], &c);
    let (alone, sa) = run(&net, &[7], &c);
    let k3n = c.k * 3 * POINTS;
    let d = max_diff(&both[k3n..], &alone);
    eprintln!("frame 7 alone vs with frame 3: max diff {d:e}");
    assert!(d < 1e-4, "frame 7 differs by {d} between batches");
    assert_eq!(sb.nfe_per_frame[1], sa.nfe_per_frame[0]);
}

#[test]
fn same_seed_same_output_other_seed_other_output() {
    let net = net();
    let c = cfg(1e-3);
    let (a, _) = run(&net, &[0, 9], &c);
    let (b, _) = run(&net, &[0, 9], &c);
    assert_eq!(a, b);
    let (o, _) = run(&net, &[0, 9], &OdeConfig { seed: 1, ..c });
    assert!(max_diff(&a, &o) > 1e-2);
}

#[test]
fn starts_from_a_previous_estimate() {
    let net = net();
    let frames = [2, 3];
    let c = OdeConfig { t_start: 0.3, ..cfg(1e-3) };
    let prev = Tensor::ones((frames.len() * c.k, 3 * POINTS), DType::F32, &Device::Cpu).unwrap();
    let sched = VpSchedule::default();
    let (x, st) = ode_sample(&net, &sched, &cond(&frames), SampleInit::From(&prev), &c, &frames).unwrap();
    assert_eq!(x.dims2().unwrap(), (frames.len() * c.k, 3 * POINTS));
    let (full, sf) = run(&net, &frames, &cfg(1e-3));
    // A shorter interval from a different start: a different result for less work.
    assert!(max_diff(&x.flatten_all().unwrap().to_vec1().unwrap(), &full) > 1e-3);
    assert!(st.nfe_per_frame.iter().sum::<usize>() <= sf.nfe_per_frame.iter().sum::<usize>(), "{st:?} {sf:?}");
    let bad = Tensor::ones((3, 3 * POINTS), DType::F32, &Device::Cpu).unwrap();
    let e = ode_sample(&net, &sched, &cond(&frames), SampleInit::From(&bad), &c, &frames).unwrap_err().to_string();
    assert!(e.contains("previous estimate"), "{e}");
}

#[test]
fn bad_settings_are_clear_errors() {
    let net = net();
    let sched = VpSchedule::default();
    let frames = [0u64];
    let err = |c: OdeConfig| ode_sample(&net, &sched, &cond(&frames), SampleInit::Noise, &c, &frames).unwrap_err().to_string();
    let e = err(OdeConfig { max_steps: 2, ..cfg(1e-8) });
    assert!(e.contains("max_steps = 2") && e.contains("frame 0"), "{e}");
    let e = err(OdeConfig { t_end: 0.0, ..cfg(1e-3) });
    assert!(e.contains("t_end"), "{e}");
    let e = ode_sample(&net, &sched, &cond(&frames), SampleInit::Noise, &cfg(1e-3), &[0, 1]).unwrap_err().to_string();
    assert!(e.contains("frame ids"), "{e}");
}

/// Figures for reports: `cargo test --release --test ode figures -- --ignored --nocapture`.
#[test]
#[ignore]
fn figures() {
    let net = net();
    let frames: Vec<u64> = (0..4).collect();
    for tol in [1e-2, 1e-3, 1e-4, 1e-5] {
        let c = OdeConfig { rtol: tol, atol: tol, max_steps: 20_000, ..Default::default() };
        let (_, st) = run(&net, &frames, &c);
        eprintln!("k {} tol {tol:e}: NFE per frame {:?}, accepted {:?}, rejected {:?}", c.k, st.nfe_per_frame, st.accepted, st.rejected);
    }
}
