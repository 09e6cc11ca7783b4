//! The score network's two training engines learn alike: from the same initial weights
//! and seed, the hand-written pass and candle's autograd draw the same batches and reach
//! the same loss and weights, to float rounding.

mod common;

use candle_core::Device;
use candle_nn::VarMap;
use robokeygen::data::synth::CameraRig;
use robokeygen::nn::score::{ScoreNet, ScoreNetConfig};
use robokeygen::weights::{save_tensors, varmap_tensors};
use robokeygen::robot::{PackageMap, RobotModel};
use robokeygen::train::lift::{train_lift, LiftTraining};
use robokeygen::train::{Engine, TrainOptions};

#[test]
fn backprop_and_candle_engines_reach_the_same_loss() {
    let robot = RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default()).unwrap();
    let dir = common::scratch("train_engines", "same_loss");
    let arch = ScoreNetConfig { points: robot.keypoints.len(), hidden: 64, time_dim: 32, blocks: 2, groups: 8, dropout: 0.0 };
    let varmap = VarMap::new();
    // a seeded start, so the test is the same run on every machine
    ScoreNet::new(&arch, robokeygen::train::init::seeded(&varmap, 1, &Device::Cpu)).unwrap();
    let init = dir.join("init.safetensors");
    save_tensors(&varmap_tensors(&varmap), &init).unwrap();
    let run = |engine: Engine, name: &str| {
        let opts = TrainOptions { command: "test".into(), ..TrainOptions::with_defaults(40, 64, 2e-3, 5, dir.join(name).join("work"), 1000) };
        let t = LiftTraining { arch: arch.clone(), schedule: Default::default(), rig: CameraRig::default(), augment: Default::default(), cond: Default::default(), opts, engine, init: Some(init.clone()), validation: None, loss_weight: Default::default() };
        train_lift(&robot, &t, &dir.join(name)).unwrap().cfg
    };
    let ours = run(Engine::Backprop, "backprop");
    let reference = run(Engine::Candle, "candle");
    let (a, b) = (ours.training.final_loss, reference.training.final_loss);
    assert!((a - b).abs() < 2e-3 * b, "final loss {a} (backprop) against {b} (candle)");
    // the run learned something: its last logged loss is well below its first
    let log = std::fs::read_to_string(dir.join("candle/work/lift.log.jsonl")).unwrap();
    let losses: Vec<f64> = log.lines().map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["loss"].as_f64().unwrap()).collect();
    assert!(losses.len() >= 2 && losses[losses.len() - 1] < 0.8 * losses[0], "losses {losses:?}");
    // and the shipped EMA weights agree
    let wa = candle_core::safetensors::load(dir.join("backprop/lift.safetensors"), &Device::Cpu).unwrap();
    let wb = candle_core::safetensors::load(dir.join("candle/lift.safetensors"), &Device::Cpu).unwrap();
    assert_eq!(wa.len(), wb.len());
    for (k, x) in &wa {
        let d = (x - &wb[k]).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        assert!(d < 1e-3, "{k}: EMA weights differ by {d}");
    }
}

/// `--stop-at` ends a run early with its weights written while the learning rate keeps the
/// schedule of the full `--steps`, and `--resume` then goes on to the end; the record's
/// summary is read from the log, so it covers both processes.
#[test]
fn a_run_stopped_early_keeps_its_schedule_and_resumes_to_the_end() {
    let robot = RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default()).unwrap();
    let dir = common::scratch("train_engines", "stop_at");
    let arch = ScoreNetConfig { points: robot.keypoints.len(), hidden: 32, time_dim: 16, blocks: 1, groups: 8, dropout: 0.0 };
    let (lr, work) = (2e-3, dir.join("work"));
    let run = |stop_at: Option<usize>, resume: bool| {
        let opts = TrainOptions { command: "test".into(), stop_at, resume, ..TrainOptions::with_defaults(200, 16, lr, 5, work.clone(), 50) };
        let t = LiftTraining { arch: arch.clone(), schedule: Default::default(), rig: CameraRig::default(), augment: Default::default(), cond: Default::default(), opts, engine: Engine::Backprop, init: None, validation: None, loss_weight: Default::default() };
        train_lift(&robot, &t, &dir.join("out")).unwrap().cfg
    };
    let stopped = run(Some(100), false);
    assert_eq!(stopped.training.steps, 100);
    assert!(dir.join("out/lift.safetensors").is_file());
    let log: Vec<serde_json::Value> = std::fs::read_to_string(work.join("lift.log.jsonl")).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let last = log.last().unwrap();
    assert_eq!(last["step"].as_u64(), Some(99));
    // half way through a cosine schedule of 200 steps the rate is near lr / 2; a schedule
    // of 100 steps would be at its floor, lr / 100
    let lr_then = last["lr"].as_f64().unwrap();
    assert!(lr_then > 0.3 * lr && lr_then < 0.7 * lr, "lr at step 99: {lr_then}");
    assert!(stopped.training.log_summary.last().unwrap().starts_with("step 100:"), "{:?}", stopped.training.log_summary);
    let done = run(None, true);
    assert_eq!(done.training.steps, 200);
    let summary = &done.training.log_summary;
    // one line a tenth, the first five from the first process
    let tenths: Vec<String> = (1..=10).map(|i| format!("step {}:", 20 * i)).collect();
    assert!(summary.len() == 10 && summary.iter().zip(&tenths).all(|(l, t)| l.starts_with(t.as_str())), "{summary:?}");
    assert!(summary.last().unwrap().starts_with("step 200:"), "{summary:?}");
    // a run continuing those weights (another seed) keeps the normalisation they were
    // trained with, not statistics of its own draw
    let opts = TrainOptions { command: "test".into(), ..TrainOptions::with_defaults(2, 16, lr, 99, dir.join("work-next"), 50) };
    let t = LiftTraining { arch: arch.clone(), schedule: Default::default(), rig: CameraRig::default(), augment: Default::default(), cond: Default::default(), opts, engine: Engine::Backprop, init: Some(dir.join("out/lift.safetensors")), validation: None, loss_weight: Default::default() };
    let next = train_lift(&robot, &t, &dir.join("next")).unwrap().cfg;
    assert_eq!((next.norm_mean, next.norm_std), (done.norm_mean, done.norm_std));
}
