//! The lifting pipeline: tiny training runs through every code path, the shipped weights
//! on small fixed inputs, and clear errors for weights that do not match their config.

mod common;

use glam::{DVec2, DVec3};
use rand::SeedableRng;
use robokeygen::data::synth::{sample_sequence, sample_view, CameraRig, Motion};
use robokeygen::data::synth_dream::{write_keypoint_dataset, KeypointSetSpec};
use robokeygen::data::dream::LengthUnit;
use robokeygen::lift::run::{lift_dataset, DatasetRun};
use robokeygen::lift::{builtin_weights_dir, point_mask, FrameInput, LiftModels, LiftOptions, Lifter, Mode, TrackState, Unrefined};
use robokeygen::nn::angles::AngleNetConfig;
use robokeygen::nn::score::ScoreNetConfig;
use robokeygen::robot::{PackageMap, RobotModel};
use robokeygen::train::angles::{train_angles, AngleTraining};
use robokeygen::train::lift::{train_lift, LiftTraining};
use robokeygen::train::TrainOptions;
use std::path::PathBuf;

fn panda() -> RobotModel {
    RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default()).unwrap()
}

fn tmp(name: &str) -> PathBuf {
    common::scratch("lift", name)
}

fn opts(work: &PathBuf, steps: usize) -> TrainOptions {
    TrainOptions {
        steps,
        batch: 16,
        lr: 1e-3,
        lr_min: 1e-5,
        warmup: 1,
        weight_decay: 0.0,
        clip: 1.0,
        ema_decay: 0.99,
        seed: 3,
        work_dir: work.clone(),
        ckpt_every: 2,
        resume: true,
        stop_at: None,
        command: "test".into(),
        started_from: Vec::new(),
    }
}

/// Tiny models trained for a few steps into `dir`.
fn tiny_weights(robot: &RobotModel, dir: &PathBuf) {
    let arch = ScoreNetConfig { points: robot.keypoints.len(), hidden: 32, time_dim: 16, blocks: 1, groups: 8, dropout: 0.1 };
    let t = LiftTraining { arch, schedule: Default::default(), rig: CameraRig::default(), augment: Default::default(), cond: Default::default(), opts: opts(&dir.join("work"), 3), engine: Default::default(), init: None, validation: None, loss_weight: Default::default() };
    let cfg = train_lift(robot, &t, dir).unwrap().cfg;
    assert!(cfg.training.final_loss.is_finite());
    let arch = AngleNetConfig { points: robot.keypoints.len(), dof: robot.dof(), hidden: vec![16] };
    let t = AngleTraining { arch, rig: CameraRig::default(), noise_m_max: 0.01, opts: opts(&dir.join("work"), 3) };
    train_angles(robot, &t, dir).unwrap();
}

fn frames(robot: &RobotModel, n: usize, seed: u64) -> Vec<FrameInput> {
    let rig = CameraRig::from_camera_arg("xbox62").unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    (0..n)
        .map(|i| {
            let v = sample_view(robot, &rig, &mut rng).unwrap();
            FrameInput { alt: Vec::new(), confidence: Vec::new(), intrinsics: v.intrinsics, uv: v.uv.iter().map(|p| Some(*p)).collect(), id: i as u64, joints: None }
        })
        .collect()
}

#[test]
fn tiny_training_runs_resumes_and_lifts_deterministically() {
    let robot = panda();
    let dir = tmp("tiny");
    tiny_weights(&robot, &dir);
    // A second call resumes from the finished checkpoint and does no further steps.
    tiny_weights(&robot, &dir);
    let models = LiftModels::load(&dir, &robot).unwrap();
    let input = frames(&robot, 3, 1);
    for mode in [Mode::Single, Mode::Online] {
        let lifter = Lifter::new(&robot, &models, LiftOptions { mode, k: 3, steps: 4, ..Default::default() }).unwrap();
        let prev: Vec<Option<TrackState>> = vec![None; 3];
        let a = lifter.lift(&input, &prev);
        let b = lifter.lift(&input, &prev);
        for (x, y) in a.iter().zip(&b) {
            // Tiny untrained models may fail a frame; then both runs fail it the same way.
            match (x, y) {
                (Ok(x), Ok(y)) => {
                    assert_eq!(x.q, y.q, "same seed, same answer");
                    assert!(x.residual_px.is_finite());
                }
                (Err(x), Err(y)) => assert_eq!(format!("{x:#}"), format!("{y:#}")),
                _ => panic!("one run answered, the other failed"),
            }
        }
    }
}

#[test]
fn weights_that_do_not_match_their_config_are_named() {
    let robot = panda();
    let dir = tmp("mismatch");
    tiny_weights(&robot, &dir);
    let cfg_path = dir.join("lift.json");
    let text = std::fs::read_to_string(&cfg_path).unwrap().replace("\"hidden\": 32", "\"hidden\": 64");
    std::fs::write(&cfg_path, text).unwrap();
    let err = format!("{:#}", LiftModels::load(&dir, &robot).err().expect("must fail"));
    assert!(err.contains("lift.safetensors") && err.contains("shape"), "{err}");
}

#[test]
fn bad_frames_get_their_own_error_and_the_rest_go_on() {
    let robot = panda();
    let dir = tmp("badframe");
    tiny_weights(&robot, &dir);
    let models = LiftModels::load(&dir, &robot).unwrap();
    let mut input = frames(&robot, 3, 2);
    input[1].uv[0] = Some(glam::DVec2::new(f64::NAN, 1.0));
    input[2].intrinsics.fx = -1.0;
    let lifter = Lifter::new(&robot, &models, LiftOptions { k: 2, steps: 2, ..Default::default() }).unwrap();
    let out = lifter.lift(&input, &vec![None; 3]);
    // The good frame is judged on its own (a tiny untrained model may still fail it, but
    // never with the other frames' input errors).
    if let Err(e) = &out[0] {
        let msg = format!("{e:#}");
        assert!(!msg.contains("finite pixel") && !msg.contains("fx"), "{msg}");
    }
    assert!(format!("{:#}", out[1].as_ref().err().unwrap()).contains("finite"));
    assert!(format!("{:#}", out[2].as_ref().err().unwrap()).contains("fx"));
}

/// `seqs` sequences of 6 frames at rs70 with exact 2D: the lifter's inputs and the true 3D
/// of the 7 DREAM keypoints.
fn exact_rs70_sequences(robot: &RobotModel, seqs: usize, seed: u64) -> (Vec<FrameInput>, Vec<Vec<DVec3>>) {
    let rig = CameraRig::from_camera_arg("rs70").unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let (mut frames, mut truth) = (Vec::new(), Vec::new());
    for _ in 0..seqs {
        for v in sample_sequence(robot, &rig, &Motion::default(), 6, &mut rng).unwrap() {
            frames.push(FrameInput { alt: Vec::new(), confidence: Vec::new(), intrinsics: v.intrinsics, uv: v.uv.iter().map(|p| Some(*p)).collect(), id: frames.len() as u64, joints: None });
            truth.push(robot.keypoints.metric.iter().map(|&m| v.points_cam[m]).collect());
        }
    }
    (frames, truth)
}

/// The shipped weights on small fixed inputs: exact 2D gives millimetre answers.
#[test]
fn shipped_weights_lift_exact_keypoints_to_millimetres() {
    let robot = panda();
    let models = LiftModels::load(&builtin_weights_dir(), &robot).unwrap();
    let (frames, truth) = exact_rs70_sequences(&robot, 1, 424242);
    for mode in [Mode::Single, Mode::Online] {
        let lifter = Lifter::new(&robot, &models, LiftOptions { mode, ..LiftOptions::per_frame() }).unwrap();
        let mut state: Option<TrackState> = None;
        for (i, (f, gt)) in frames.iter().zip(&truth).enumerate() {
            let l = lifter.lift(std::slice::from_ref(f), &[state.clone()]).remove(0).unwrap();
            let add = robokeygen::eval::add(&l.metric_cam, gt);
            assert!(add < 0.003, "{mode:?} frame {i}: ADD {add} m");
            state = Some(l.state());
        }
    }
}

/// Online, a frame first refines the previous answer (`LiftOptions::track_px`): on noisy
/// sequences most frames after the first keep it without drawing candidates, at the
/// accuracy of lifting every frame; without refinement, or from a previous answer no
/// refinement can use, the frame is lifted as usual.
#[test]
fn online_tracking_keeps_the_previous_answer_only_where_it_explains_the_frame() {
    use rand_distr::{Distribution, Normal};
    let robot = panda();
    let models = LiftModels::load(&builtin_weights_dir(), &robot).unwrap();
    let (mut frames, truth) = exact_rs70_sequences(&robot, 4, 626262);
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    for f in &mut frames {
        let noise = Normal::new(0.0, f.intrinsics.noise_px(1.5)).unwrap();
        for p in f.uv.iter_mut().flatten() {
            *p += DVec2::new(noise.sample(&mut rng), noise.sample(&mut rng));
        }
    }
    // (summed ADD, frames after a sequence's first answered without candidates)
    // `keep_residual` false: the states carry no residual (as from a line without one), so
    // tracking refines before it pulls, rather than pulling by the previous frame's noise
    let run_with = |track_px: f64, keep_residual: bool| -> (f64, usize) {
        let lifter = Lifter::new(&robot, &models, LiftOptions { track_px, max_residual_px: 0.0, ..LiftOptions::online() }).unwrap();
        let (mut sum, mut kept, mut state) = (0.0, 0, None);
        for (i, (f, gt)) in frames.iter().zip(&truth).enumerate() {
            let prev = if i % 6 == 0 { None } else { state.clone() };
            let l = lifter.lift(std::slice::from_ref(f), &[prev]).remove(0).unwrap();
            sum += robokeygen::eval::add(&l.metric_cam, gt);
            kept += (i % 6 != 0 && l.nfe == 0) as usize;
            let mut s = l.state();
            assert!(s.residual_px.is_some_and(|r| r > 0.0), "frame {i}: the state carries the noisy answer's residual");
            if !keep_residual {
                s.residual_px = None;
            }
            state = Some(s);
        }
        (sum, kept)
    };
    let run = |track_px: f64| run_with(track_px, true);
    let ((tracked, kept), (lifted, none)) = (run(3.0), run(0.0));
    assert_eq!(none, 0, "track_px 0 lifts every frame");
    assert!(kept >= 16, "{kept} of 20 frames after a first kept the tracked answer");
    assert!(tracked <= 1.15 * lifted + 0.005, "summed ADD over 24 noisy frames: tracked {tracked:.4} m, every frame lifted {lifted:.4} m");
    let (two_step, kept2) = run_with(3.0, false);
    assert!(kept2 >= 16 && two_step <= 1.15 * lifted + 0.005, "without residuals: {kept2} kept, summed ADD {two_step:.4} m against {lifted:.4} m");
    // Without refinement (the paper's pipeline) nothing is tracked: tracking refines.
    let paper = Lifter::new(&robot, &models, LiftOptions { refine: false, ..LiftOptions::online() }).unwrap();
    let prev = paper.lift(&frames[0..1], &[None]).remove(0).unwrap().state();
    assert!(paper.lift(&frames[1..2], &[Some(prev)]).remove(0).unwrap().nfe > 0, "a frame without refinement was tracked");
    // A previous answer that no refinement can use (the arm moved behind the camera): the
    // frame is lifted, and right.
    let lifter = Lifter::new(&robot, &models, LiftOptions::online()).unwrap();
    let mut lost = lifter.lift(&frames[0..1], &[None]).remove(0).unwrap().state();
    lost.pose.translation.z -= 10.0;
    let l = lifter.lift(&frames[1..2], &[Some(lost)]).remove(0).unwrap();
    assert!(l.nfe > 0, "a previous answer behind the camera was kept (residual {:.2} px)", l.residual_px);
    let add = robokeygen::eval::add(&l.metric_cam, &truth[1]);
    assert!(add < 0.05, "ADD {add:.4} m after a previous answer behind the camera");
}

/// Without refinement, choosing among the candidates by their own fits' reprojection
/// (`Unrefined::Chosen`) is nearer the truth than the paper's mean of them: on the rs70
/// exact sets of docs/results.md the median ADD goes from 70 to 35 mm. Here, summed over 24
/// exact frames of four sequences, at least a fifth lower.
#[test]
fn choosing_the_best_reprojecting_candidate_beats_their_mean() {
    let robot = panda();
    let models = LiftModels::load(&builtin_weights_dir(), &robot).unwrap();
    let (frames, truth) = exact_rs70_sequences(&robot, 4, 515151);
    let summed = |unrefined: Unrefined| -> f64 {
        let opts = LiftOptions { k: 10, steps: 20, refine: false, unrefined, max_residual_px: 0.0, ..Default::default() };
        let lifter = Lifter::new(&robot, &models, opts).unwrap();
        let none = vec![None; frames.len()];
        lifter.lift(&frames, &none).into_iter().zip(&truth).map(|(l, gt)| robokeygen::eval::add(&l.unwrap().metric_cam, gt)).sum()
    };
    let (mean, chosen) = (summed(Unrefined::Mean), summed(Unrefined::Chosen));
    assert!(chosen < 0.8 * mean, "summed ADD over 24 frames: chosen {chosen:.3} m, mean {mean:.3} m");
}

/// The last Cauchy refinement lets a keypoint put on the wrong part of the arm go: with
/// two of the 17 keypoints moved 40 px per 640 px (as the detector misplaces kp07 and kp13),
/// the answer with it is nearer the truth, summed over frames, than the Huber answer.
#[test]
fn the_cauchy_polish_lets_misplaced_keypoints_go() {
    let robot = panda();
    let models = LiftModels::load(&builtin_weights_dir(), &robot).unwrap();
    let rig = CameraRig::from_camera_arg("rs70").unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(5150);
    let (mut with, mut without) = (0.0, 0.0);
    for i in 0..6 {
        let v = sample_view(&robot, &rig, &mut rng).unwrap();
        let s = v.intrinsics.width as f64 / 640.0;
        let mut uv: Vec<Option<DVec2>> = v.uv.iter().map(|p| Some(*p)).collect();
        for (j, d) in [(7, DVec2::new(40.0, 0.0)), (13, DVec2::new(0.0, -40.0))] {
            uv[j] = uv[j].map(|p| p + d * s);
        }
        let f = FrameInput { alt: Vec::new(), confidence: Vec::new(), intrinsics: v.intrinsics, uv, id: i, joints: None };
        let gt: Vec<DVec3> = robot.keypoints.metric.iter().map(|&m| v.points_cam[m]).collect();
        for (polish, sum) in [(LiftOptions::per_frame().polish, &mut with), (None, &mut without)] {
            let lifter = Lifter::new(&robot, &models, LiftOptions { polish, ..LiftOptions::per_frame() }).unwrap();
            let l = lifter.lift(&[f.clone()], &[None]).remove(0).unwrap();
            *sum += robokeygen::eval::add(&l.metric_cam, &gt);
        }
    }
    assert!(with < without, "mean ADD {:.4} m with the polish, {:.4} m without", with / 6.0, without / 6.0);
}

/// A whole DREAM folder through `lift_dataset`: one line per frame, in order.
#[test]
fn dataset_run_writes_one_line_per_frame() {
    let robot = panda();
    let dir = tmp("dataset");
    tiny_weights(&robot, &dir.join("w"));
    let models = LiftModels::load(&dir.join("w"), &robot).unwrap();
    let rig = CameraRig::from_camera_arg("azure93").unwrap();
    let spec = KeypointSetSpec { rig: &rig, camera_name: "azure93", frames: 5, seq_len: 3, seed: 1, noise_px: 1.0 };
    write_keypoint_dataset(&robot, &spec, &dir.join("ds"), || {}).unwrap();
    // One broken frame: the run records it and goes on.
    std::fs::write(dir.join("ds/seq0001/000000.json"), "{\"objects\": 3}").unwrap();
    let mask = point_mask(&robot, "metric").unwrap();
    let lifter = Lifter::new(&robot, &models, LiftOptions { k: 2, steps: 2, ..LiftOptions::online() }).unwrap();
    let out = dir.join("preds.jsonl");
    let run = DatasetRun { dataset: &dir.join("ds"), out: &out, units: LengthUnit::M, mask: &mask, batch: 4, known_joints: false, output: Default::default() };
    let stats = lift_dataset(&lifter, &run, || {}).unwrap();
    // The broken frame fails; a tiny untrained model may fail others too, but every frame
    // gets its line.
    assert_eq!(stats.frames, 5);
    assert!(stats.failed >= 1);
    let lines = robokeygen::data::preds::read_predictions(&out).unwrap();
    let names: Vec<&str> = lines.iter().map(|p| p.frame.as_str()).collect();
    assert_eq!(names, ["seq0000/000000", "seq0000/000001", "seq0000/000002", "seq0001/000000", "seq0001/000001"]);
    assert!(!lines[3].ok && lines[3].error.as_deref().unwrap().contains("000000.json"));
}

/// The sweeps' batch gate (`LiftOptions::sweep_noise`) is the given multiple of the best
/// tenth's residual, and off for small batches.
#[test]
fn the_batch_sweep_gate_follows_the_best_tenth() {
    use robokeygen::lift::{sweep_gate_px, SWEEP_GATE_MIN_FRAMES};
    // residuals 1..=20 px: the best tenth's is the third smallest
    let r: Vec<f64> = (1..=20).rev().map(|i| i as f64).collect();
    assert_eq!(sweep_gate_px(2.0, r.iter().copied()), 6.0);
    assert_eq!(sweep_gate_px(0.0, r.iter().copied()), 0.0);
    // frames with no finite residual do not count
    let few: Vec<f64> = (0..SWEEP_GATE_MIN_FRAMES - 1).map(|i| 1.0 + i as f64).chain([f64::INFINITY, f64::NAN]).collect();
    assert_eq!(sweep_gate_px(2.0, few), 0.0);
}

/// Exact keypoints leave the best tenth's residual near zero, so the gate (an option)
/// sweeps every answer that is off: a batch of exact frames gets the same answers with it
/// as without.
#[test]
fn the_batch_sweep_gate_leaves_exact_frames_as_they_were() {
    let robot = panda();
    let models = LiftModels::load(&builtin_weights_dir(), &robot).unwrap();
    let (frames, truth) = exact_rs70_sequences(&robot, 2, 5151);
    assert!(frames.len() >= robokeygen::lift::SWEEP_GATE_MIN_FRAMES);
    let none = vec![None; frames.len()];
    let lift = |sweep_noise: f64| Lifter::new(&robot, &models, LiftOptions { sweep_noise, ..Default::default() }).unwrap().lift(&frames, &none);
    let (plain, gated) = (lift(LiftOptions::default().sweep_noise), lift(2.0));
    let mut exact = 0;
    for (i, ((a, b), gt)) in plain.iter().zip(&gated).zip(&truth).enumerate() {
        let (a, b) = (a.as_ref().unwrap(), b.as_ref().unwrap());
        let (da, db) = (robokeygen::eval::add(&a.metric_cam, gt), robokeygen::eval::add(&b.metric_cam, gt));
        assert!((da - db).abs() < 1e-4, "frame {i}: ADD {da} m without the gate, {db} m with it");
        exact += (da < 0.003) as usize;
    }
    // The default's 2 candidates from 3 steps, with the sweeps, answer nearly every exact
    // frame to the millimetre (AUC 98.9 on the whole exact rs70 set).
    assert!(exact * 10 >= 9 * frames.len(), "{exact} of {} frames within 3 mm", frames.len());
}

/// Single-frame, a frame's answer is its own: lifted alone, in a batch of others, in
/// another order, or under another id, it gets the same pose and joints, to the bit, on
/// exact and on noisy keypoints (where the batch gate that was the default before gave 20
/// noisy frames of ours other answers in a folder of 120, one joint 4.95 rad apart).
#[test]
fn a_single_frame_answer_does_not_depend_on_its_batch() {
    let robot = panda();
    let models = LiftModels::load(&builtin_weights_dir(), &robot).unwrap();
    let (exact, _) = exact_rs70_sequences(&robot, 2, 7373);
    let mut rng = rand::rngs::StdRng::seed_from_u64(11);
    let noisy: Vec<FrameInput> = exact
        .iter()
        .map(|f| {
            use rand::Rng;
            let w = f.intrinsics.width as f64 / 640.0;
            let uv = f.uv.iter().map(|p| p.map(|p| p + DVec2::new(rng.random_range(-2.5..2.5), rng.random_range(-2.5..2.5)) * w)).collect();
            FrameInput { uv, ..f.clone() }
        })
        .collect();
    let all: Vec<FrameInput> = exact.iter().chain(&noisy).cloned().collect();
    let lifter = Lifter::new(&robot, &models, LiftOptions::default()).unwrap();
    let answer = |r: &anyhow::Result<robokeygen::lift::Lifted>| r.as_ref().map(|l| (l.pose.to_cols_array(), l.q.clone(), l.residual_px)).map_err(|e| format!("{e:#}"));
    let batch: Vec<_> = lifter.lift(&all, &vec![None; all.len()]).iter().map(answer).collect();
    // reversed, with other ids
    let mut rev: Vec<FrameInput> = all.iter().rev().cloned().collect();
    rev.iter_mut().enumerate().for_each(|(i, f)| f.id = 1000 + i as u64);
    let back: Vec<_> = lifter.lift(&rev, &vec![None; rev.len()]).iter().rev().map(answer).collect();
    for (i, f) in all.iter().enumerate() {
        let alone = answer(&lifter.lift(std::slice::from_ref(f), &[None])[0]);
        assert_eq!(alone, batch[i], "frame {i}: alone and in the batch");
        assert_eq!(back[i], batch[i], "frame {i}: in the batch reversed, with other ids");
    }
}
