//! `lift`, `eval`: 2D keypoints of a DREAM folder to poses and joints, and their metrics.

use super::{OutputArgs, RobotArgs};
use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use robokeygen::data::dream::LengthUnit;
use robokeygen::eval::sight::{split, SightSummary};
use robokeygen::eval::{band_summaries, base_distances, frame_adds, matched_points, Summary, DISTANCE_BANDS};
use robokeygen::eval::oracle::oracle_adds_with;
use robokeygen::eval::spread::auc_spread;
use robokeygen::fit::RobustLoss;
use robokeygen::lift::run::{lift_dataset, DatasetRun};
use robokeygen::lift::{builtin_weights_dir, point_mask, Backend, LiftModels, LiftOptions, Lifter, Mode, Sampler, Unrefined};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct LiftArgs {
    /// DREAM folder (sequences in sub-folders are found recursively).
    pub dataset: PathBuf,
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, value_enum, default_value = "single")]
    pub mode: Mode,
    /// Candidates per frame (default: 2 single-frame, where the batch gates the sweeps, and
    /// 3 online; measured in docs/results-stages-gate.md).
    #[arg(long)]
    pub k: Option<usize>,
    /// DDIM steps from noise (default: 3 single-frame, 10 online, for a sequence's first
    /// frames).
    #[arg(long)]
    pub steps: Option<usize>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The paper's pipeline: no reprojection refinement.
    #[arg(long)]
    pub no_refine: bool,
    /// With --no-refine: the answer is the candidates' mean (`mean`, the paper's) or the
    /// candidate whose own fit reprojects best (`chosen`; the 2D chooses, nothing is refined).
    #[arg(long, value_enum, default_value = "mean")]
    pub unrefined: Unrefined,
    /// Sampler: DDIM (fixed grid of --steps) or the probability-flow ODE (adaptive
    /// Dormand-Prince, CPU only).
    #[arg(long, value_enum, default_value = "ddim")]
    pub sampler: SamplerArg,
    /// ODE tolerances (relative, absolute).
    #[arg(long, default_value_t = 1e-3)]
    pub ode_rtol: f64,
    #[arg(long, default_value_t = 1e-3)]
    pub ode_atol: f64,
    /// DDIM eta (1 = stochastic, 0 = deterministic).
    #[arg(long, default_value_t = LiftOptions::default().eta)]
    pub eta: f64,
    /// Online mode: noise level the previous estimate restarts from, and steps from there.
    #[arg(long, default_value_t = LiftOptions::default().online_t)]
    pub online_t: f64,
    #[arg(long, default_value_t = LiftOptions::default().online_steps)]
    pub online_steps: usize,
    /// Hypotheses refined per frame, best first (0 = all).
    #[arg(long, default_value_t = LiftOptions::default().refine_top)]
    pub refine_top: usize,
    /// Tie-break between refined answers: pixels per metre of distance to the lifted points.
    #[arg(long, default_value_t = LiftOptions::default().select_px_per_m)]
    pub select_px_per_m: f64,
    /// Online: re-lift from noise when the answer reprojects worse than this, pixels per
    /// 640 px of width (0 = never).
    #[arg(long, default_value_t = LiftOptions::default().relock_px)]
    pub relock_px: f64,
    /// Online: multiplies the pull toward the previous frame (its rotation, translation and
    /// joint weights; 1 = the defaults, tuned on the noisy rs70 sequences).
    #[arg(long, default_value_t = 1.0)]
    pub prior_scale: f64,
    /// Frames observing fewer keypoints than this are lifted thoroughly (30 candidates from
    /// 20 steps, all refined), the rest with --k / --steps / --refine-top (0 = never).
    #[arg(long, default_value_t = LiftOptions::default().thorough_below)]
    pub thorough_below: usize,
    /// The refinement's robust loss on each keypoint's pixel error.
    #[arg(long, value_enum, default_value_t = LiftOptions::default().loss)]
    pub loss: RobustLoss,
    /// The loss's scale, pixels (Huber: its threshold; Cauchy: its c).
    #[arg(long, default_value_t = LiftOptions::default().huber_px)]
    pub loss_px: f64,
    /// The loss of a last refinement of the chosen answer (online: of the pull toward the
    /// previous frame); `LiftOptions::polish`.
    #[arg(long, value_enum, default_value_t = LiftOptions::default().polish.unwrap_or(RobustLoss::Cauchy))]
    pub polish: RobustLoss,
    /// The last refinement's scale, pixels.
    #[arg(long, default_value_t = LiftOptions::default().polish_px)]
    pub polish_px: f64,
    /// No last refinement: the answer of the selection (and, online, the pull) under --loss.
    #[arg(long)]
    pub no_polish: bool,
    /// Weigh each keypoint in the pose fits by min(1, confidence / 0.7)^P, where the frames
    /// carry the detector's confidences (`detect --write-dream`; 0: every keypoint weighs 1).
    #[arg(long, default_value_t = LiftOptions::default().confidence_power)]
    pub confidence_power: f64,
    /// The confidence at and above which a keypoint weighs 1 (with --confidence-power).
    #[arg(long, default_value_t = LiftOptions::default().confidence_full)]
    pub confidence_full: f64,
    /// Rounds of one-joint global sweeps after refinement (0 = off).
    #[arg(long, default_value_t = LiftOptions::default().sweep_rounds)]
    pub sweep_rounds: usize,
    /// Sweep only answers reprojecting worse than this, RMS pixels per 640 px of width
    /// (0 = every answer).
    #[arg(long, default_value_t = LiftOptions::default().sweep_px)]
    pub sweep_px: f64,
    /// Sweep only answers reprojecting worse than this many times the residual of the best
    /// tenth of their batch's answers (batches of at least 8 frames that share their
    /// noise; 0 = off, the default). Faster on noisy batches, but a frame's answer then
    /// depends on the frames lifted beside it.
    #[arg(long)]
    pub sweep_noise: Option<f64>,
    /// Online: keep the previous frame's answer, refined on this frame, when it reprojects
    /// within this (RMS pixels per 640 px of width), and lift only the other frames (0 =
    /// lift every frame).
    #[arg(long, default_value_t = LiftOptions::default().track_px)]
    pub track_px: f64,
    /// LM iterations of each hypothesis' 3D fit.
    #[arg(long, default_value_t = LiftOptions::default().fit3d_iters)]
    pub fit3d_iters: usize,
    /// Which keypoints to use: all, metric (the DREAM ones), or a comma list of names.
    #[arg(long, default_value = "all")]
    pub keypoints: String,
    /// Frames per batch in single-frame mode.
    #[arg(long, default_value_t = 64)]
    pub batch: usize,
    /// Where the sampler runs: cpu (candle), gpu (WGSL kernels), or auto (gpu on a
    /// hardware adapter, else cpu).
    #[arg(long, value_enum, default_value = "auto")]
    pub backend: Backend,
    /// Weights folder (lift.* and angles.*); default: the shipped Panda weights.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// The regression baseline (regress.* in this folder, e.g. weights/panda-regress) in
    /// place of the diffusion sampler; the angle network and fitting stay.
    #[arg(long)]
    pub regressor: Option<PathBuf>,
    /// The optimisation-only baseline instead of lifting: the refinement solver from this
    /// many random starts, the lowest reprojection error kept.
    #[arg(long, default_value_t = 0)]
    pub opt_starts: usize,
    /// Frames whose answer reprojects worse than --rescue-px also get the random-start
    /// search with this many starts; the lower reprojection error wins (0 = off).
    #[arg(long, default_value_t = 0)]
    pub rescue_starts: usize,
    /// Reprojection error, pixels per 640 px of width, above which the rescue search runs
    /// (0 = every frame).
    #[arg(long, default_value_t = LiftOptions::default().rescue_px)]
    pub rescue_px: f64,
    /// Take the joint angles from the dataset (sim_state.joints) and estimate the pose alone.
    #[arg(long)]
    pub joints_from_dataset: bool,
    /// Length unit of the dataset's locations (DREAM's synthetic sets are in cm).
    #[arg(long, default_value = "m")]
    pub units: LengthUnit,
    /// Refuse answers that reproject worse than this after refinement, pixels per 640 px
    /// of width: the frame gets `ok: false` with the residual in its reason (0 = off).
    #[arg(long, default_value_t = LiftOptions::default().max_residual_px)]
    pub max_residual_px: f64,
    #[command(flatten)]
    pub output: OutputArgs,
    #[command(flatten)]
    pub robot: RobotArgs,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SamplerArg {
    Ddim,
    Ode,
}

pub fn lift(a: LiftArgs) -> Result<()> {
    let sampler = match a.sampler {
        SamplerArg::Ddim => Sampler::Ddim,
        SamplerArg::Ode if a.ode_rtol > 0.0 && a.ode_atol > 0.0 => Sampler::Ode { rtol: a.ode_rtol, atol: a.ode_atol },
        SamplerArg::Ode => anyhow::bail!("--ode-rtol / --ode-atol: expected numbers > 0"),
    };
    let output = a.output.options(&a.out)?;
    let robot = a.robot.load()?;
    let weights = a.weights.clone().unwrap_or_else(builtin_weights_dir);
    let mut models = LiftModels::load_on(&weights, &robot, a.backend)?;
    if let Some(dir) = &a.regressor {
        super::regenerate::require_weights(dir, "regress")?;
        models = models.with_regressor(dir, &robot)?;
    }
    // Single-frame batches and online frames have defaults of their own; without refinement
    // there are no sweeps to gate, and the few candidates of the batch default would not do.
    let mode_default = match (a.mode, a.no_refine) {
        (Mode::Online, _) => LiftOptions::online(),
        (Mode::Single, true) => LiftOptions::per_frame(),
        (Mode::Single, false) => LiftOptions::default(),
    };
    if !(a.prior_scale.is_finite() && a.prior_scale >= 0.0) {
        anyhow::bail!("--prior-scale {}: expected a finite number >= 0", a.prior_scale);
    }
    let opts = LiftOptions {
        mode: a.mode,
        sampler,
        k: a.k.unwrap_or(mode_default.k),
        steps: a.steps.unwrap_or(mode_default.steps),
        eta: a.eta,
        seed: a.seed,
        online_t: a.online_t,
        online_steps: a.online_steps,
        refine: !a.no_refine,
        unrefined: a.unrefined,
        refine_top: a.refine_top,
        fit3d_iters: a.fit3d_iters,
        confidence_power: a.confidence_power,
        confidence_full: a.confidence_full,
        sweep_rounds: a.sweep_rounds,
        sweep_px: a.sweep_px,
        sweep_noise: a.sweep_noise.unwrap_or(mode_default.sweep_noise),
        track_px: a.track_px,
        relock_px: a.relock_px,
        prior_rot: mode_default.prior_rot * a.prior_scale,
        prior_trans: mode_default.prior_trans * a.prior_scale,
        prior_q: mode_default.prior_q * a.prior_scale,
        select_px_per_m: a.select_px_per_m,
        opt_starts: a.opt_starts,
        rescue_starts: a.rescue_starts,
        rescue_px: a.rescue_px,
        max_residual_px: a.max_residual_px,
        loss: a.loss,
        polish: (!a.no_polish).then_some(a.polish),
        polish_px: a.polish_px,
        huber_px: a.loss_px,
        thorough_below: a.thorough_below,
        ..mode_default
    };
    let lifter = Lifter::new(&robot, &models, opts).context("--confidence-power / --confidence-full")?;
    let mask = point_mask(&robot, &a.keypoints)?;
    let bar = ProgressBar::new(0);
    bar.set_style(ProgressStyle::with_template("lift [{elapsed_precise}] {pos} frames {per_sec}").expect("template"));
    let run = DatasetRun { dataset: &a.dataset, out: &a.out, units: a.units, mask: &mask, batch: a.batch, known_joints: a.joints_from_dataset, output };
    let stats = lift_dataset(&lifter, &run, || bar.inc(1))?;
    bar.finish_and_clear();
    eprintln!("lift: {} frames, {} failed, {:.1} s -> {}", stats.frames, stats.failed, stats.wall_s, a.out.display());
    Ok(())
}

#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    pub dataset: PathBuf,
    /// Prediction lines from `lift` (not needed with --oracle-floor).
    pub preds: Option<PathBuf>,
    /// Instead of predictions: the refinement started from the ground truth, on the
    /// dataset's 2D keypoints (the accuracy limit the 2D noise leaves).
    #[arg(long)]
    pub oracle_floor: bool,
    /// The oracle's refinement: robust loss on each keypoint's pixel error.
    #[arg(long, value_enum, default_value_t = LiftOptions::default().loss)]
    pub loss: RobustLoss,
    /// The loss's scale, pixels (Huber: its threshold; Cauchy: its c).
    #[arg(long, default_value_t = LiftOptions::default().huber_px)]
    pub loss_px: f64,
    /// Keypoints the oracle may use: all, metric, or a comma list.
    #[arg(long, default_value = "all")]
    pub keypoints: String,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
    /// Also the figures per camera-to-base distance band (below 0.8, 0.8-1.3, 1.3-1.8,
    /// 1.8-2.4, 2.4-3.0 and beyond 3.0 m; frames without a base pose left out).
    #[arg(long)]
    pub bands: bool,
    #[arg(long, default_value = "m")]
    pub units: LengthUnit,
    #[command(flatten)]
    pub robot: RobotArgs,
}

pub fn eval(a: EvalArgs) -> Result<()> {
    let robot = a.robot.load()?;
    if a.bands && a.oracle_floor {
        anyhow::bail!("eval --bands: with predictions only, not with --oracle-floor");
    }
    let mut bands = Vec::new();
    let (summary, sight, spread) = if a.oracle_floor {
        let mask = point_mask(&robot, &a.keypoints)?;
        let cfg = LiftOptions { loss: a.loss, huber_px: a.loss_px, ..Default::default() }.refine_config();
        let adds: Vec<f64> = oracle_adds_with(&robot, &a.dataset, a.units, &mask, &cfg)?;
        (Summary::from_adds(&adds), None, None)
    } else {
        let preds = a.preds.as_ref().context("PREDS: expected a predictions file (or --oracle-floor)")?;
        let frames = matched_points(&a.dataset, preds, a.units, &robot.keypoints.metric_names)?;
        let adds = frame_adds(&frames);
        let splits: Vec<_> = frames.iter().filter_map(|(_, m)| m.as_ref().and_then(|(p, g)| split(p, g))).collect();
        let per_frame: Vec<(String, f64)> = frames.iter().map(|(name, _)| name.clone()).zip(adds.iter().copied()).collect();
        if a.bands {
            bands = band_summaries(&adds, &base_distances(&a.dataset, a.units)?, &DISTANCE_BANDS);
        }
        (Summary::from_adds(&adds), Some(SightSummary::from_frames(&splits)), auc_spread(&per_frame))
    };
    if a.json {
        let mut j = summary.to_json();
        if let Some(s) = &sight {
            j["sight"] = serde_json::to_value(s)?;
        }
        if let Some(s) = &spread {
            j["auc_spread"] = serde_json::json!({"sequences": s.sequences, "sd": s.sd, "lo_5": s.lo, "hi_95": s.hi});
        }
        if a.bands {
            j["bands"] = bands.iter().map(|(lo, hi, s)| {
                let mut b = s.to_json();
                b["from_m"] = serde_json::json!(lo);
                b["to_m"] = if hi.is_finite() { serde_json::json!(hi) } else { serde_json::Value::Null };
                b
            }).collect();
        }
        outln!("{j}");
    } else {
        outln!("{summary}");
        if let Some(s) = &spread {
            outln!("{s}");
        }
        if let Some(s) = &sight {
            outln!("{s}");
        }
        if a.bands {
            outln!("| camera-to-base distance | frames | misses | AUC@0.1 | median ADD m |\n|---|---|---|---|---|");
            for (lo, hi, s) in &bands {
                let hi = if hi.is_finite() { format!("{hi:.1} m") } else { "beyond".into() };
                outln!("| {lo:.1} - {hi} | {} | {} | {:.2} | {:.4} |", s.frames, s.misses, s.auc, s.median);
            }
        }
    }
    Ok(())
}
