//! `experiments stages`: which of the lifter's stages still earn their time once the
//! candidates are close. The same test sets as `experiments lift` (exact and noisy 2D),
//! each lifter setting run side by side with the optimisation-only baseline of 20 random
//! starts; written as docs/results-stages.md (+ JSON). The baseline runs again right
//! before every setting and each ratio is to that run: on this shared machine the same
//! baseline took 4.6 to 9.0 ms per frame within one experiment (its `baseline_ms`).
//!
//! The stages: K candidates from S DDIM steps (sampler), the angle network and the 3D
//! fit of each (fit: `fit3d_iters` LM iterations), the refinement of the best few by
//! reprojection error, and the one-joint sweeps after it.

use super::experiments_lift::ensure_test_set;
use super::{command_line, RobotArgs};
use anyhow::{Context, Result};
use robokeygen::data::dream::LengthUnit;
use robokeygen::lift::run::{lift_dataset, DatasetRun};
use robokeygen::lift::{builtin_weights_dir, point_mask, LiftModels, LiftOptions, Lifter, Mode};
use std::fmt::Write as _;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct StagesExpArgs {
    #[arg(long, default_value = "docs/results-stages.md")]
    pub out: PathBuf,
    /// Cameras of the test sets (exact and noisy 2D each).
    #[arg(long, value_delimiter = ',', default_value = "rs70,azure93")]
    pub cameras: Vec<String>,
    #[arg(long, default_value_t = 400)]
    pub frames: usize,
    #[arg(long, default_value_t = 20)]
    pub seq_len: usize,
    /// 2D noise of the noisy sets, pixels per 640 px of width.
    #[arg(long, default_value_t = 1.5)]
    pub noise_px: f64,
    /// Lifting weights (lift.*, angles.*); default: the shipped Panda's.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Test sets and predictions; the same folder as `experiments lift` shares its sets.
    #[arg(long, default_value = "runs/experiments-lift")]
    pub work_dir: PathBuf,
    /// Run only the settings whose name contains this (repeat the option for several; the
    /// baseline always runs); default: all of them. Not split at commas: the settings'
    /// names have commas of their own.
    #[arg(long)]
    pub only: Vec<String>,
    /// Runs of each setting, each right after a run of the baseline; a row reports the
    /// run whose time / baseline is the median (the sets' answers are the same in every
    /// run: the sampler's noise is seeded). On this shared machine one ratio moves by up
    /// to half its value from run to run; the median of several settles which side of a
    /// target a setting is on.
    #[arg(long, default_value_t = 1)]
    pub repeats: usize,
    #[command(flatten)]
    pub robot: RobotArgs,
}

/// The baseline every setting is timed against: refinement alone from 20 random starts.
const BASELINE: &str = "optimisation only, R = 20";

/// The batch gate of the rows that have one (`LiftOptions::sweep_noise`): sweeps above
/// this many times the residual of the batch's best tenth.
const BATCH_GATE: f64 = 2.0;

/// The names the defaults' rows start with (the targets name them).
const DEFAULT_SINGLE: &str = "default";
const DEFAULT_ONLINE: &str = "online, default";

/// A lifter setting: its name and options.
fn settings() -> Vec<(String, LiftOptions)> {
    // The rows that vary one stage start from the defaults of frames lifted one at a time
    // (every answer swept), as they did before the batch gate became the default.
    let p = LiftOptions { max_residual_px: 0.0, ..LiftOptions::per_frame() };
    let d = LiftOptions { max_residual_px: 0.0, ..Default::default() };
    let lean = |k: usize, steps: usize, fit3d_iters: usize| LiftOptions { k, steps, fit3d_iters, refine_top: 1, sweep_rounds: 0, ..p.clone() };
    let t = p.thorough();
    let gated = |k: usize, s: usize, f: usize| format!("K = {k}, {s} steps, fit {f} iters, best 1 refined, sweeps above {BATCH_GATE} x the batch's best-tenth residual");
    let mut v = vec![
        (BASELINE.to_string(), LiftOptions { opt_starts: 20, ..p.clone() }),
        (format!("thorough (K = {}, {} steps, fit {} iters, all refined, {} sweep rounds; the default before, and now below {} keypoints)", t.k, t.steps, t.fit3d_iters, t.sweep_rounds, p.thorough_below), t.clone()),
        ("thorough, no sweeps".into(), LiftOptions { sweep_rounds: 0, ..t.clone() }),
        ("thorough, best 1 refined".into(), LiftOptions { refine_top: 1, ..t.clone() }),
        ("K = 10, 20 steps, best 3 refined, no sweeps".into(), LiftOptions { k: 10, steps: 20, fit3d_iters: 15, refine_top: 3, sweep_rounds: 0, ..p.clone() }),
        (format!("{DEFAULT_SINGLE} (K = {}, {} steps, fit {} iters, best {} refined, {} sweep rounds on every answer; each frame alone)", d.k, d.steps, d.fit3d_iters, d.refine_top, d.sweep_rounds), d.clone()),
        (format!("{}, {} sweep rounds (the default before: a frame's answer depended on its batch)", gated(d.k, d.steps, d.fit3d_iters), d.sweep_rounds), LiftOptions { sweep_noise: BATCH_GATE, ..d.clone() }),
        (format!("K = {}, {} steps, fit {} iters, best {} refined, {} sweep rounds on every answer (estimate's default, and online the first frames')", p.k, p.steps, p.fit3d_iters, p.refine_top, p.sweep_rounds), p.clone()),
        ("K = 5, 10 steps, fit 15 iters, best 1 refined, 2 sweep rounds".into(), LiftOptions { k: 5, fit3d_iters: 15, ..p.clone() }),
    ];
    for (k, s, f) in [(3, 10, 5), (3, 5, 5), (2, 3, 5), (1, 5, 5), (1, 3, 0)] {
        v.push((format!("K = {k}, {s} steps, fit {f} iters, best 1 refined, no sweeps"), lean(k, s, f)));
    }
    for (k, s) in [(3, 10), (3, 5), (2, 3), (1, 5)] {
        for px in [1.0, 3.0] {
            v.push((format!("K = {k}, {s} steps, fit 5 iters, best 1 refined, sweeps above {px} px"), LiftOptions { k, steps: s, sweep_px: px, ..p.clone() }));
        }
    }
    // Sweeps gated by the batch's own noise level (LiftOptions::sweep_noise) at other K and
    // steps than the default's.
    // (a gate of 1.5 instead of 2 took about twice the noisy sets' refinement time, for at most 0.3 AUC)
    for (k, s, f) in [(3, 10, 5), (3, 5, 5), (2, 5, 5), (2, 3, 3), (2, 3, 2)] {
        v.push((gated(k, s, f), LiftOptions { k, steps: s, fit3d_iters: f, sweep_noise: BATCH_GATE, ..d.clone() }));
    }
    let online = LiftOptions { max_residual_px: 0.0, ..LiftOptions::online() };
    // Every frame lifted, none kept from tracking alone (the online default before).
    let lifted = LiftOptions { track_px: 0.0, ..online.clone() };
    v.push((format!("online, thorough ({} steps from t = {}), every frame lifted", online.online_steps, online.online_t), LiftOptions { mode: Mode::Online, track_px: 0.0, ..t }));
    v.push((format!("{DEFAULT_ONLINE} (tracked within {} px, else lifted: {} steps from t = {})", online.track_px, online.online_steps, online.online_t), online.clone()));
    v.push(("online, every frame lifted (the default before)".into(), lifted.clone()));
    for (k, s) in [(3, 2), (1, 2), (1, 1)] {
        v.push((format!("online, every frame lifted, K = {k}, {s} steps, fit 5 iters, best 1 refined, no sweeps"), LiftOptions { k, online_steps: s, fit3d_iters: 5, refine_top: 1, sweep_rounds: 0, ..lifted.clone() }));
    }
    for px in [2.0, 4.0] {
        v.push((format!("online, tracked within {px} px"), LiftOptions { track_px: px, ..online.clone() }));
    }
    // A sequence's first frame is lifted from noise; these make it cheaper.
    v.push(("online, tracked, first frames K = 2, 3 steps".into(), LiftOptions { k: 2, steps: 3, ..online.clone() }));
    v.push(("online, tracked, first frames K = 2, 3 steps, sweeps above 3 px".into(), LiftOptions { k: 2, steps: 3, sweep_px: 3.0, ..online.clone() }));
    v
}

#[derive(Debug, Clone, serde::Serialize)]
struct Row {
    camera: String,
    cond: String,
    setting: String,
    auc: f64,
    median_mm: f64,
    ms: Vec<(String, f64)>,
    /// The baseline's total ms per frame, run right before this setting.
    baseline_ms: f64,
    /// time / baseline of every repeat (`--repeats`), in run order.
    ratios: Vec<f64>,
}

impl Row {
    fn total(&self) -> f64 {
        total_of(&self.ms)
    }
    /// Time per frame over that of the baseline run beside it.
    fn ratio(&self) -> f64 {
        self.total() / self.baseline_ms
    }
}

fn total_of(ms: &[(String, f64)]) -> f64 {
    ms.iter().find(|(n, _)| n == "total").map_or(f64::NAN, |x| x.1)
}

pub fn run(a: StagesExpArgs) -> Result<()> {
    let robot = a.robot.load()?;
    std::fs::create_dir_all(&a.work_dir).with_context(|| format!("{}: cannot create", a.work_dir.display()))?;
    let weights = a.weights.clone().unwrap_or_else(builtin_weights_dir);
    let models = LiftModels::load(&weights, &robot)?;
    let all = point_mask(&robot, "all")?;
    let mut rows = Vec::new();
    for cam in &a.cameras {
        for noisy in [false, true] {
            let noise = if noisy { a.noise_px } else { 0.0 };
            let cond = if noisy { format!("noise {} px", a.noise_px) } else { "exact".to_string() };
            let dir = a.work_dir.join(format!("{cam}-{}", if noisy { format!("noise{noise}") } else { "exact".into() }));
            ensure_test_set(&robot, &dir, cam, noisy, noise, a.frames, a.seq_len)?;
            let all_settings = settings();
            let bi = all_settings.iter().position(|(n, _)| n == BASELINE).expect("the baseline is a setting");
            let baseline_opts = all_settings[bi].1.clone();
            for (i, (name, opts)) in all_settings.into_iter().enumerate() {
                if !(name == BASELINE || a.only.is_empty() || a.only.iter().any(|o| name.contains(o.as_str()))) {
                    continue;
                }
                let out_of = |i: usize| a.work_dir.join(format!("stages-{cam}-{}-{i}.jsonl", if noisy { "noisy" } else { "exact" }));
                let lift = |opts: LiftOptions, out: &std::path::Path| -> Result<Vec<(String, f64)>> {
                    let lifter = Lifter::new(&robot, &models, opts)?;
                    let run = DatasetRun { dataset: &dir, out, units: LengthUnit::M, mask: &all, batch: 64, known_joints: false, output: Default::default() };
                    Ok(lift_dataset(&lifter, &run, || {})?.mean_ms)
                };
                // each run of the setting right after a run of the baseline (the
                // baseline's own row is its runs)
                let out = out_of(i);
                let mut runs = Vec::new();
                for _ in 0..a.repeats.max(1) {
                    let before = (name != BASELINE).then(|| lift(baseline_opts.clone(), &out_of(bi))).transpose()?;
                    let ms = lift(opts.clone(), &out)?;
                    let baseline_ms = total_of(before.as_deref().unwrap_or(&ms));
                    runs.push((ms, baseline_ms));
                }
                let ratios: Vec<f64> = runs.iter().map(|(ms, b)| total_of(ms) / b).collect();
                let mut order: Vec<usize> = (0..runs.len()).collect();
                order.sort_by(|&x, &y| ratios[x].total_cmp(&ratios[y]));
                let (ms, baseline_ms) = runs.swap_remove(order[order.len() / 2]);
                let (s, _) = robokeygen::eval::evaluate(&dir, &out, LengthUnit::M, &robot.keypoints.metric_names)?;
                let row = Row { camera: cam.clone(), cond: cond.clone(), setting: name, auc: s.auc, median_mm: s.median * 1e3, ms, baseline_ms, ratios };
                eprintln!("experiments stages: {cam} {cond} {}: AUC {:.2}, {:.2} ms/frame ({:.2}x; runs {:.2?})", row.setting, row.auc, row.total(), row.ratio(), row.ratios);
                rows.push(row);
            }
        }
    }
    let label = a.weights.as_ref().map_or("the shipped Panda's (weights/panda)".to_string(), |w| w.display().to_string());
    write_report(&a, &label, &rows)
}

fn ms_of(r: &Row, stage: &str) -> String {
    r.ms.iter().find(|(n, _)| n == stage).map_or("-".into(), |x| format!("{:.2}", x.1))
}

fn write_report(a: &StagesExpArgs, weights: &str, rows: &[Row]) -> Result<()> {
    let mut md = String::new();
    writeln!(md, "# Lifter stages: which still earn their time\n")?;
    writeln!(
        md,
        "Measured by `{}` (release build) on this machine; do not edit by hand. Weights: {}. Test sets: those of [results-lift.md](results-lift.md) \
         (`synth-keypoints --camera CAM --frames {} --seq-len {} --seed SEED [--noise-px {}]`). Single-frame rows lift batches of 64 frames; online rows one \
         frame at a time, each warm-started from the one before. ms: CPU wall time per frame inside the lifter (`lift --timings`), the baseline ({BASELINE}) run again \
         right before every setting; time / baseline is to that run. {} AUC@0.1 m of ADD over the 7 DREAM keypoints.\n",
        command_line(),
        weights,
        a.frames,
        a.seq_len,
        a.noise_px,
        if a.repeats > 1 {
            format!("Each setting ran {} times, each after a run of the baseline: a row is the run with the median time / baseline, and the last column lists every run's.", a.repeats)
        } else {
            String::new()
        }
    )?;
    writeln!(md, "| camera | 2D | setting | AUC@0.1 | median mm | sampler ms | angles ms | fit ms | refine ms | total ms | baseline ms | time / baseline |")?;
    writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|---|")?;
    for r in rows {
        writeln!(
            md,
            "| {} | {} | {} | {:.2} | {:.1} | {} | {} | {} | {} | {:.2} | {:.2} | {:.2}{} |",
            r.camera,
            r.cond,
            r.setting,
            r.auc,
            r.median_mm,
            ms_of(r, "sampler"),
            ms_of(r, "angles"),
            ms_of(r, "fit"),
            ms_of(r, "refine"),
            r.total(),
            r.baseline_ms,
            r.ratio(),
            if r.ratios.len() > 1 { format!(" (runs: {})", r.ratios.iter().map(|x| format!("{x:.2}")).collect::<Vec<_>>().join(", ")) } else { String::new() }
        )?;
    }
    writeln!(md, "\n## Targets\n")?;
    writeln!(md, "Single-frame: at most a third of the baseline's time at its AUC or better (within 0.5). Online: at most a tenth of the baseline's time at its AUC or better.\n")?;
    writeln!(md, "| camera | 2D | target | cheapest setting that meets it | AUC | time / baseline |")?;
    writeln!(md, "|---|---|---|---|---|---|")?;
    for b in rows.iter().filter(|r| r.setting == BASELINE) {
        for (online, limit, slack, what) in [(false, 1.0 / 3.0, 0.5, "single-frame, <= 1/3 time"), (true, 0.1, 0.0, "online, <= 1/10 time")] {
            let best = rows
                .iter()
                .filter(|r| r.camera == b.camera && r.cond == b.cond && r.setting != BASELINE && r.setting.starts_with("online") == online)
                .filter(|r| r.ratio() <= limit && r.auc >= b.auc - slack)
                .min_by(|x, y| x.ratio().total_cmp(&y.ratio()));
            match best {
                Some(r) => writeln!(md, "| {} | {} | {what} | {} | {:.2} (baseline {:.2}) | {:.2} |", b.camera, b.cond, r.setting, r.auc, b.auc, r.ratio())?,
                None => writeln!(md, "| {} | {} | {what} | **none** | - (baseline {:.2}) | - |", b.camera, b.cond, b.auc)?,
            }
            let default = if online { DEFAULT_ONLINE } else { DEFAULT_SINGLE };
            if let Some(r) = rows.iter().find(|r| r.camera == b.camera && r.cond == b.cond && r.setting.starts_with(&format!("{default} ("))) {
                let met = r.ratio() <= limit && r.auc >= b.auc - slack;
                writeln!(md, "| {} | {} | {what} | the default: {} | {:.2} (baseline {:.2}) | {:.2} |", b.camera, b.cond, if met { "met" } else { "**not met**" }, r.auc, b.auc, r.ratio())?;
            }
        }
    }
    robokeygen::util::write_atomic(&a.out, md.as_bytes())?;
    robokeygen::util::write_atomic(&a.out.with_extension("json"), serde_json::to_string(rows)?.as_bytes())?;
    eprintln!("experiments stages: {} rows -> {}", rows.len(), a.out.display());
    Ok(())
}
