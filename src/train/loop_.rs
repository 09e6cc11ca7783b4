//! The training loop shared by both networks: AdamW with cosine decay, gradient clipping,
//! EMA, a progress bar, a JSONL loss log, checkpoints and resume.
//!
//! Each step draws its batch from an RNG seeded by (seed, step), so a resumed run sees the
//! same data as an uninterrupted one. Adam's moments are not checkpointed: a resumed run
//! restarts them (a short warm-up follows).

use crate::nn::weights::{save_tensors, TrainRecord};
use anyhow::{Context, Result};
use candle_core::{Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarMap};
use indicatif::{ProgressBar, ProgressStyle};
use rand::rngs::StdRng;
use rand::SeedableRng;
use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Debug, Clone)]
pub struct TrainOptions {
    pub steps: usize,
    pub batch: usize,
    pub lr: f64,
    pub lr_min: f64,
    pub warmup: usize,
    pub weight_decay: f64,
    pub clip: f64,
    pub ema_decay: f64,
    pub seed: u64,
    /// Checkpoints and the log go here.
    pub work_dir: PathBuf,
    pub ckpt_every: usize,
    pub resume: bool,
    /// The command line, recorded in the weights config.
    pub command: String,
}

/// What a finished run gives back: EMA weights and the record for the config.
pub struct TrainOutcome {
    pub ema: HashMap<String, Tensor>,
    pub record: TrainRecord,
}

fn lr_at(o: &TrainOptions, step: usize) -> f64 {
    if step < o.warmup {
        return o.lr * (step + 1) as f64 / o.warmup as f64;
    }
    let p = (step - o.warmup) as f64 / (o.steps - o.warmup).max(1) as f64;
    o.lr_min + 0.5 * (o.lr - o.lr_min) * (1.0 + (std::f64::consts::PI * p).cos())
}

#[derive(serde::Serialize, serde::Deserialize)]
struct CkptState {
    step: usize,
    wall_s: f64,
    recent: Vec<f64>,
}

fn ckpt_paths(dir: &Path, name: &str) -> (PathBuf, PathBuf, PathBuf) {
    (dir.join(format!("{name}.ckpt.safetensors")), dir.join(format!("{name}.ema.safetensors")), dir.join(format!("{name}.ckpt.json")))
}

/// Runs `loss_fn(step, rng)` for `opts.steps` steps over the variables of `varmap`.
pub fn train<F>(varmap: &VarMap, name: &str, opts: &TrainOptions, mut loss_fn: F) -> Result<TrainOutcome>
where
    F: FnMut(usize, &mut StdRng) -> Result<Tensor>,
{
    std::fs::create_dir_all(&opts.work_dir).with_context(|| format!("{}: cannot create", opts.work_dir.display()))?;
    let (p_ckpt, p_ema, p_state) = ckpt_paths(&opts.work_dir, name);
    let mut vars: Vec<(String, Var)> = varmap.data().lock().expect("varmap").iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    let mut ema: Vec<Tensor> = vars.iter().map(|(_, v)| v.as_tensor().detach().copy()).collect::<candle_core::Result<_>>()?;
    let (mut start, mut wall0, mut recent) = (0usize, 0.0, Vec::new());
    if opts.resume && p_state.is_file() {
        let st: CkptState = serde_json::from_str(&std::fs::read_to_string(&p_state)?).with_context(|| format!("{}: bad checkpoint state", p_state.display()))?;
        crate::nn::weights::load_into(varmap, &p_ckpt)?;
        let e = candle_core::safetensors::load(&p_ema, &candle_core::Device::Cpu)?;
        for (i, (k, _)) in vars.iter().enumerate() {
            ema[i] = e.get(k).with_context(|| format!("{}: missing {k}", p_ema.display()))?.clone();
        }
        (start, wall0, recent) = (st.step, st.wall_s, st.recent);
        eprintln!("resuming {name} at step {start}");
    }
    let params = ParamsAdamW { lr: opts.lr, weight_decay: opts.weight_decay, ..Default::default() };
    let mut opt = AdamW::new(vars.iter().map(|(_, v)| v.clone()).collect(), params)?;
    let log_path = opts.work_dir.join(format!("{name}.log.jsonl"));
    let mut log = std::fs::OpenOptions::new().create(true).append(true).open(&log_path)?;
    let bar = ProgressBar::new(opts.steps as u64);
    bar.set_style(ProgressStyle::with_template("{prefix} [{elapsed_precise}] {wide_bar} {pos}/{len} {msg} (eta {eta})").expect("template"));
    bar.set_prefix(name.to_string());
    bar.set_position(start as u64);
    let t0 = Instant::now();
    let mut summary = Vec::new();
    let save = |step: usize, ema: &[Tensor], recent: &[f64], wall: f64| -> Result<()> {
        save_tensors(&crate::nn::weights::varmap_tensors(varmap), &p_ckpt)?;
        let m: HashMap<String, Tensor> = vars.iter().zip(ema).map(|((k, _), t)| (k.clone(), t.clone())).collect();
        save_tensors(&m, &p_ema)?;
        let st = CkptState { step, wall_s: wall, recent: recent.to_vec() };
        crate::util::write_atomic(&p_state, serde_json::to_string(&st)?.as_bytes())
    };
    for step in start..opts.steps {
        let mut rng = StdRng::seed_from_u64(opts.seed ^ (step as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        opt.set_learning_rate(lr_at(opts, step));
        let loss = loss_fn(step, &mut rng)?;
        let lv = loss.to_scalar::<f32>()? as f64;
        if !lv.is_finite() {
            anyhow::bail!("{name}: loss became {lv} at step {step}; lower the learning rate");
        }
        let mut grads = loss.backward()?;
        let mut sq = 0.0f64;
        for (_, v) in &vars {
            if let Some(g) = grads.get(v.as_tensor()) {
                sq += g.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
            }
        }
        let norm = sq.sqrt();
        if norm > opts.clip {
            for (_, v) in &vars {
                if let Some(g) = grads.remove(v.as_tensor()) {
                    grads.insert(v.as_tensor(), (g * (opts.clip / norm))?);
                }
            }
        }
        opt.step(&grads)?;
        // EMA with a warm-up so early steps do not freeze the average at init.
        let d = opts.ema_decay.min((1.0 + step as f64) / (10.0 + step as f64));
        for (i, (_, v)) in vars.iter().enumerate() {
            // detach: the average must not hold the autograd history of every step
            ema[i] = ((&ema[i] * d)? + (v.as_tensor().detach() * (1.0 - d))?)?.detach();
        }
        recent.push(lv);
        if recent.len() > 100 {
            recent.remove(0);
        }
        let avg = recent.iter().sum::<f64>() / recent.len() as f64;
        bar.set_position(step as u64 + 1);
        bar.set_message(format!("loss {avg:.4}"));
        let wall = wall0 + t0.elapsed().as_secs_f64();
        if step % 50 == 0 || step + 1 == opts.steps {
            writeln!(log, "{}", serde_json::json!({"step": step, "loss": lv, "loss_avg100": avg, "lr": lr_at(opts, step), "grad_norm": norm, "wall_s": wall}))?;
        }
        if (step + 1) % (opts.steps / 10).max(1) == 0 {
            summary.push(format!("step {}: loss(avg100) {avg:.5}, {wall:.0} s", step + 1));
        }
        if (step + 1) % opts.ckpt_every == 0 || step + 1 == opts.steps {
            save(step + 1, &ema, &recent, wall)?;
        }
    }
    bar.finish();
    let wall = wall0 + t0.elapsed().as_secs_f64();
    let final_loss = if recent.is_empty() { f64::NAN } else { recent.iter().sum::<f64>() / recent.len() as f64 };
    let ema = vars.iter().zip(ema).map(|((k, _), t)| (k.clone(), t)).collect();
    let record = TrainRecord { command: opts.command.clone(), seed: opts.seed, steps: opts.steps, batch: opts.batch, wall_s: wall, final_loss, log_summary: summary };
    Ok(TrainOutcome { ema, record })
}
