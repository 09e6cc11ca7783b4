//! The training loops: AdamW with cosine decay, gradient clipping, EMA, a progress bar, a
//! JSONL loss log, checkpoints and resume. [`train`] steps candle `Var`s through candle's
//! autograd; [`train_flat`] steps one flat buffer whose gradient a hand-written pass fills
//! (the score network's). Both share the schedule, the log and the checkpoint files, and
//! both time each phase of a step ([`StepProfile`]).
//!
//! Each step draws its batch from an RNG seeded by (seed, step), so a resumed run sees the
//! same data as an uninterrupted one. Adam's moments are not checkpointed: a resumed run
//! restarts them (a short warm-up follows).

use super::flat::{self, ParamLayout};
use crate::weights::{save_tensors, TrainRecord};
use anyhow::{Context, Result};
use candle_core::{Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarMap};
use indicatif::{ProgressBar, ProgressStyle};
use rand::rngs::StdRng;
use rand::SeedableRng;
use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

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
    /// End the run after this many steps, its schedule still that of `steps`: a run
    /// longer than a session stops at a checkpoint with its weights written, and a later
    /// `--resume` goes on to `steps` as if it had not stopped.
    pub stop_at: Option<usize>,
    /// The command line, recorded in the weights config.
    pub command: String,
    /// The runs whose weights this one starts from (`--init`), recorded beside it.
    pub started_from: Vec<crate::weights::TrainRecord>,
}

impl TrainOptions {
    /// The project's defaults around the settings a run names: cosine decay to a
    /// hundredth of `lr` after a warm-up of min(100, steps / 10), clipping at 1, EMA 0.999,
    /// no weight decay, a checkpoint every `ckpt_every` steps, no resume.
    pub fn with_defaults(steps: usize, batch: usize, lr: f64, seed: u64, work_dir: PathBuf, ckpt_every: usize) -> Self {
        TrainOptions {
            steps,
            batch,
            lr,
            lr_min: lr * 0.01,
            warmup: 100.min(steps / 10),
            weight_decay: 0.0,
            clip: 1.0,
            ema_decay: 0.999,
            seed,
            work_dir,
            ckpt_every,
            resume: false,
            stop_at: None,
            command: String::new(),
            started_from: Vec::new(),
        }
    }
}

/// Where the time of the steps went, summed over the steps run after a run's first one,
/// whose time (allocation, first page faults) is kept apart in `warmup`.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct StepProfile {
    pub steps: usize,
    pub warmup: Duration,
    /// Drawing the batch (sampling, kinematics, image reads, augmentation).
    pub batch: Duration,
    pub forward: Duration,
    pub backward: Duration,
    /// Gradient norm, clipping and the optimiser step.
    pub optimiser: Duration,
    pub ema: Duration,
    /// Progress, the loss log and checkpoints.
    pub log: Duration,
    /// Within forward and backward, per layer kind, where a trainer books it.
    pub layers: crate::train::backprop::convnet::LayerTimes,
}

impl StepProfile {
    /// (phase, seconds) in step order.
    pub fn phases(&self) -> [(&'static str, f64); 6] {
        [
            ("batch", self.batch.as_secs_f64()),
            ("forward", self.forward.as_secs_f64()),
            ("backward", self.backward.as_secs_f64()),
            ("optimiser", self.optimiser.as_secs_f64()),
            ("ema", self.ema.as_secs_f64()),
            ("log", self.log.as_secs_f64()),
        ]
    }

    pub fn total(&self) -> f64 {
        self.phases().iter().map(|p| p.1).sum()
    }

    /// Counts a finished step; after the run's first, restarts the sums.
    fn step_done(&mut self, first_of_run: bool) {
        if first_of_run {
            *self = StepProfile { warmup: Duration::from_secs_f64(self.total()), ..Default::default() };
        } else {
            self.steps += 1;
        }
    }
}

/// A trained network's config and where its steps' time went.
pub struct Trained<C> {
    pub cfg: C,
    pub profile: StepProfile,
}

/// Runs `f` and adds its time to `slot`.
pub fn timed<T>(slot: &mut Duration, f: impl FnOnce() -> T) -> T {
    let t = Instant::now();
    let r = f();
    *slot += t.elapsed();
    r
}

/// What a finished run gives back: EMA weights, the record for the config and the profile.
pub struct TrainOutcome {
    pub ema: HashMap<String, Tensor>,
    pub record: TrainRecord,
    pub profile: StepProfile,
}

impl TrainOptions {
    /// The step this process stops after: `steps`, or `stop_at` when that is sooner.
    pub fn end(&self) -> usize {
        self.stop_at.map_or(self.steps, |s| s.min(self.steps))
    }
}

fn lr_at(o: &TrainOptions, step: usize) -> f64 {
    if step < o.warmup {
        return o.lr * (step + 1) as f64 / o.warmup as f64;
    }
    let p = (step - o.warmup) as f64 / (o.steps - o.warmup).max(1) as f64;
    o.lr_min + 0.5 * (o.lr - o.lr_min) * (1.0 + (std::f64::consts::PI * p).cos())
}

/// The EMA's decay at a step: a warm-up so early steps do not freeze the average at init.
fn ema_decay_at(o: &TrainOptions, step: usize) -> f64 {
    o.ema_decay.min((1.0 + step as f64) / (10.0 + step as f64))
}

/// The step's RNG: seeded by (seed, step), so a resumed run draws the same batches.
fn step_rng(o: &TrainOptions, step: usize) -> StdRng {
    StdRng::seed_from_u64(o.seed ^ (step as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

#[derive(serde::Serialize, serde::Deserialize)]
struct CkptState {
    step: usize,
    wall_s: f64,
    /// CPU seconds of the run so far (absent in checkpoints written before it was kept)
    #[serde(default)]
    cpu_s: f64,
    recent: Vec<f64>,
}

/// CPU seconds run `name` in `work_dir` has counted over all its processes (its checkpoint's
/// state, so a killed and resumed run's earlier part included); None before it wrote one.
pub fn checkpoint_cpu_s(work_dir: &Path, name: &str) -> Option<f64> {
    let st: CkptState = serde_json::from_str(&std::fs::read_to_string(Ckpt::new(work_dir, name).state).ok()?).ok()?;
    Some(st.cpu_s)
}

/// The checkpoint files of run `name` in `dir`: parameters, EMA, state.
struct Ckpt {
    params: PathBuf,
    ema: PathBuf,
    state: PathBuf,
}

impl Ckpt {
    fn new(dir: &Path, name: &str) -> Self {
        Ckpt { params: dir.join(format!("{name}.ckpt.safetensors")), ema: dir.join(format!("{name}.ema.safetensors")), state: dir.join(format!("{name}.ckpt.json")) }
    }

    /// The saved state and EMA when resuming and a checkpoint exists; the parameters
    /// (`self.params`) are read by the caller, into a VarMap or a flat buffer.
    fn load(&self, opts: &TrainOptions) -> Result<Option<(CkptState, HashMap<String, Tensor>)>> {
        if !(opts.resume && self.state.is_file()) {
            return Ok(None);
        }
        let st: CkptState = serde_json::from_str(&std::fs::read_to_string(&self.state)?).with_context(|| format!("{}: bad checkpoint state", self.state.display()))?;
        Ok(Some((st, read_tensors(&self.ema)?)))
    }

    fn save(&self, params: &HashMap<String, Tensor>, ema: &HashMap<String, Tensor>, st: &CkptState) -> Result<()> {
        save_tensors(params, &self.params)?;
        save_tensors(ema, &self.ema)?;
        crate::util::write_atomic(&self.state, serde_json::to_string(st)?.as_bytes())
    }
}

fn read_tensors(path: &Path) -> Result<HashMap<String, Tensor>> {
    candle_core::safetensors::load(path, &candle_core::Device::Cpu).with_context(|| format!("{}: cannot read", path.display()))
}

/// The progress bar, the JSONL log, the running loss and the summary lines of one run.
struct RunLog {
    bar: ProgressBar,
    log: std::fs::File,
    recent: Vec<f64>,
    t0: Instant,
    wall0: f64,
    /// CPU seconds before this process resumed the run
    cpu_before: f64,
}

impl RunLog {
    fn open(name: &str, opts: &TrainOptions, start: usize, wall0: f64, cpu_before: f64, recent: Vec<f64>) -> Result<Self> {
        let log_path = opts.work_dir.join(format!("{name}.log.jsonl"));
        let log = std::fs::OpenOptions::new().create(true).append(true).open(&log_path).with_context(|| format!("{}: cannot open", log_path.display()))?;
        let bar = ProgressBar::new(opts.steps as u64);
        bar.set_style(ProgressStyle::with_template("{prefix} [{elapsed_precise}] {wide_bar} {pos}/{len} {msg} (eta {eta})").expect("template"));
        bar.set_prefix(name.to_string());
        bar.set_position(start as u64);
        Ok(RunLog { bar, log, recent, t0: Instant::now(), wall0, cpu_before })
    }

    fn wall(&self) -> f64 {
        self.wall0 + self.t0.elapsed().as_secs_f64()
    }

    /// Records a step's loss; true when a checkpoint is due after it.
    fn step(&mut self, opts: &TrainOptions, step: usize, loss: f64, grad_norm: f64) -> Result<bool> {
        self.recent.push(loss);
        if self.recent.len() > 100 {
            self.recent.remove(0);
        }
        let avg = self.recent.iter().sum::<f64>() / self.recent.len() as f64;
        self.bar.set_position(step as u64 + 1);
        self.bar.set_message(format!("loss {avg:.4}"));
        let wall = self.wall();
        // every 50th step, each tenth of the run (the record's summary) and the last
        if step % 50 == 0 || (step + 1) % (opts.steps / 10).max(1) == 0 || step + 1 == opts.end() {
            writeln!(self.log, "{}", serde_json::json!({"step": step, "loss": loss, "loss_avg100": avg, "lr": lr_at(opts, step), "grad_norm": grad_norm, "wall_s": wall}))?;
        }
        Ok((step + 1) % opts.ckpt_every == 0 || step + 1 == opts.end())
    }

    /// CPU seconds of the run: before this process, plus this process's since `cpu0`.
    fn cpu(&self, cpu0: f64) -> f64 {
        self.cpu_before + crate::cpu::process_cpu_seconds().map_or(0.0, |c| c - cpu0)
    }

    fn state(&self, step: usize, cpu0: f64) -> CkptState {
        CkptState { step, wall_s: self.wall(), cpu_s: self.cpu(cpu0), recent: self.recent.clone() }
    }

    /// Appends a validation line for the weights after `step` steps and shows it on the bar.
    fn validation(&mut self, name: &str, opts: &TrainOptions, step: usize, cpu0: f64, mut figures: serde_json::Value) -> Result<()> {
        let path = opts.work_dir.join(format!("{name}.val.jsonl"));
        let mut f = std::fs::OpenOptions::new().create(true).append(true).open(&path).with_context(|| format!("{}: cannot open", path.display()))?;
        if let Some(m) = figures.as_object_mut() {
            m.insert("step".into(), step.into());
            m.insert("wall_s".into(), self.wall().into());
            m.insert("cpu_s".into(), self.cpu(cpu0).into());
        }
        writeln!(f, "{figures}")?;
        self.bar.println(format!("{name} validation after {step} steps: {figures}"));
        Ok(())
    }

    fn finish(self, name: &str, opts: &TrainOptions) -> Result<TrainRecord> {
        self.bar.finish();
        let wall = self.wall();
        let final_loss = if self.recent.is_empty() { f64::NAN } else { self.recent.iter().sum::<f64>() / self.recent.len() as f64 };
        let log_summary = log_summary(&opts.work_dir.join(format!("{name}.log.jsonl")), opts.end())?;
        Ok(TrainRecord { command: opts.command.clone(), seed: opts.seed, steps: opts.end(), batch: opts.batch, wall_s: wall, final_loss, log_summary, started_from: opts.started_from.clone() })
    }
}

/// Ten lines of the run's JSONL log, at each tenth of its `end` steps: the loss then and
/// the wall time. Read from the log, which every process of a resumed run appends to, so
/// a run in several sessions is summarised whole; when a run went back to an earlier
/// checkpoint, a step's last line counts.
fn log_summary(path: &Path, end: usize) -> Result<Vec<String>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let mut by_step = std::collections::BTreeMap::new();
    for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let v: serde_json::Value = serde_json::from_str(line).with_context(|| format!("{}: line {}: not JSON", path.display(), i + 1))?;
        let field = |k: &str| v.get(k).and_then(|x| x.as_f64()).with_context(|| format!("{}: line {}: field \"{k}\" missing or not a number", path.display(), i + 1));
        by_step.insert(field("step")? as usize, (field("loss_avg100")?, field("wall_s")?));
    }
    let tenth = (end / 10).max(1);
    let mut out = Vec::new();
    for target in (1..=end / tenth).map(|i| i * tenth) {
        // the tenth's own line (logs from before it was written have the last 50th step)
        if let Some((&s, &(avg, wall))) = by_step.range(..target).next_back() {
            out.push(format!("step {}: loss(avg100) {avg:.5}, {wall:.0} s", s + 1));
        }
    }
    out.dedup();
    Ok(out)
}

fn check_finite(name: &str, loss: f64, step: usize) -> Result<()> {
    if !loss.is_finite() {
        anyhow::bail!("{name}: loss became {loss} at step {step}; lower the learning rate");
    }
    Ok(())
}

/// Runs `loss_fn(step, rng, profile)` for `opts.steps` steps over the variables of
/// `varmap`; the closure times its own batch and forward phases in `profile`.
pub fn train<F>(varmap: &VarMap, name: &str, opts: &TrainOptions, mut loss_fn: F) -> Result<TrainOutcome>
where
    F: FnMut(usize, &mut StdRng, &mut StepProfile) -> Result<Tensor>,
{
    std::fs::create_dir_all(&opts.work_dir).with_context(|| format!("{}: cannot create", opts.work_dir.display()))?;
    let ckpt = Ckpt::new(&opts.work_dir, name);
    let mut vars: Vec<(String, Var)> = varmap.data().lock().expect("varmap").iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    let mut ema: Vec<Tensor> = vars.iter().map(|(_, v)| v.as_tensor().detach().copy()).collect::<candle_core::Result<_>>()?;
    let (mut start, mut wall0, mut cpu_before, mut recent) = (0usize, 0.0, 0.0, Vec::new());
    if let Some((st, e)) = ckpt.load(opts)? {
        // names, shapes and dtype checked against the VarMap
        crate::weights::load_into(varmap, &ckpt.params)?;
        for (i, (k, _)) in vars.iter().enumerate() {
            ema[i] = e.get(k).with_context(|| format!("{}: missing {k}", ckpt.ema.display()))?.clone();
        }
        (start, wall0, cpu_before, recent) = (st.step, st.wall_s, st.cpu_s, st.recent);
        eprintln!("resuming {name} at step {start}");
    }
    let params = ParamsAdamW { lr: opts.lr, weight_decay: opts.weight_decay, ..Default::default() };
    let mut opt = AdamW::new(vars.iter().map(|(_, v)| v.clone()).collect(), params)?;
    let cpu0 = crate::cpu::process_cpu_seconds().unwrap_or(0.0);
    let mut run = RunLog::open(name, opts, start, wall0, cpu_before, recent)?;
    let mut prof = StepProfile::default();
    for step in start..opts.end() {
        let mut rng = step_rng(opts, step);
        opt.set_learning_rate(lr_at(opts, step));
        let loss = loss_fn(step, &mut rng, &mut prof)?;
        let lv = loss.to_scalar::<f32>()? as f64;
        check_finite(name, lv, step)?;
        let mut grads = timed(&mut prof.backward, || loss.backward())?;
        let t = Instant::now();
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
        prof.optimiser += t.elapsed();
        let t = Instant::now();
        let d = ema_decay_at(opts, step);
        for (i, (_, v)) in vars.iter().enumerate() {
            // detach: the average must not hold the autograd history of every step
            ema[i] = ((&ema[i] * d)? + (v.as_tensor().detach() * (1.0 - d))?)?.detach();
        }
        prof.ema += t.elapsed();
        let t = Instant::now();
        if run.step(opts, step, lv, norm)? {
            let m: HashMap<String, Tensor> = vars.iter().zip(&ema).map(|((k, _), t)| (k.clone(), t.clone())).collect();
            ckpt.save(&crate::weights::varmap_tensors(varmap), &m, &run.state(step + 1, cpu0))?;
        }
        prof.log += t.elapsed();
        prof.step_done(step == start);
    }
    let ema = vars.iter().zip(ema).map(|((k, _), t)| (k.clone(), t)).collect();
    Ok(TrainOutcome { ema, record: run.finish(name, opts)?, profile: prof })
}

/// Which implementation computes a network's training step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Engine {
    /// The hand-written forward and backward pass on flat buffers ([`train_flat`]).
    #[default]
    Backprop,
    /// candle's autograd on the reference network ([`train`]).
    Candle,
}

/// A validation run on the EMA weights: named tensors in, figures out (a JSON object).
pub type Validate<'a> = Box<dyn FnMut(&HashMap<String, Tensor>) -> Result<serde_json::Value> + 'a>;

/// How often and how a run measures itself on a fixed validation set; every line of
/// `NAME.val.jsonl` holds the step, wall and CPU seconds (the run's, carried over a
/// resume) and the figures.
pub struct Validation<'a> {
    pub every: usize,
    pub run: Validate<'a>,
}

/// Runs `grad_fn(step, rng, params, grad, profile)` for `opts.steps` steps over one flat
/// parameter buffer laid out by `layout` and starting at `init`: the closure returns the
/// batch's loss, writes its gradient into `grad` and times its own phases. The `frozen`
/// ranges (a batch norm's running statistics) are left to the closure, which may update
/// them in place: the optimiser does not move them.
#[allow(clippy::too_many_arguments)]
pub fn train_flat<F>(layout: &ParamLayout, init: Vec<f32>, frozen: &[std::ops::Range<usize>], name: &str, opts: &TrainOptions, mut validation: Option<Validation>, mut grad_fn: F) -> Result<TrainOutcome>
where
    F: FnMut(usize, &mut StdRng, &mut [f32], &mut [f32], &mut StepProfile) -> Result<f64>,
{
    std::fs::create_dir_all(&opts.work_dir).with_context(|| format!("{}: cannot create", opts.work_dir.display()))?;
    let ckpt = Ckpt::new(&opts.work_dir, name);
    let mut params = init;
    anyhow::ensure!(params.len() == layout.len(), "{name}: {} initial parameters for a layout of {}", params.len(), layout.len());
    let mut ema = params.clone();
    let (mut start, mut wall0, mut cpu_before, mut recent) = (0usize, 0.0, 0.0, Vec::new());
    if let Some((st, e)) = ckpt.load(opts)? {
        params = layout.buffer_from(&read_tensors(&ckpt.params)?, &ckpt.params)?;
        ema = layout.buffer_from(&e, &ckpt.ema)?;
        (start, wall0, cpu_before, recent) = (st.step, st.wall_s, st.cpu_s, st.recent);
        eprintln!("resuming {name} at step {start}");
    }
    let mut grad = vec![0f32; layout.len()];
    let mut opt = flat::AdamW::new(layout.len(), frozen, opts.weight_decay);
    let cpu0 = crate::cpu::process_cpu_seconds().unwrap_or(0.0);
    let mut run = RunLog::open(name, opts, start, wall0, cpu_before, recent)?;
    if let Some(v) = validation.as_mut() {
        // the curve's first point: the weights the run starts from
        if !opts.work_dir.join(format!("{name}.val.jsonl")).exists() {
            let figures = (v.run)(&layout.tensors(&ema)?)?;
            run.validation(name, opts, start, cpu0, figures)?;
        }
    }
    let mut prof = StepProfile::default();
    for step in start..opts.end() {
        let mut rng = step_rng(opts, step);
        let lv = grad_fn(step, &mut rng, &mut params, &mut grad, &mut prof)?;
        check_finite(name, lv, step)?;
        let t = Instant::now();
        let norm = flat::grad_norm(&grad);
        let scale = if norm > opts.clip { opts.clip / norm } else { 1.0 };
        opt.step(&mut params, &grad, lr_at(opts, step), scale);
        prof.optimiser += t.elapsed();
        timed(&mut prof.ema, || flat::ema_update(&mut ema, &params, ema_decay_at(opts, step)));
        let t = Instant::now();
        if run.step(opts, step, lv, norm)? {
            ckpt.save(&layout.tensors(&params)?, &layout.tensors(&ema)?, &run.state(step + 1, cpu0))?;
        }
        if let Some(v) = validation.as_mut() {
            if (step + 1) % v.every.max(1) == 0 || step + 1 == opts.end() {
                let figures = (v.run)(&layout.tensors(&ema)?)?;
                run.validation(name, opts, step + 1, cpu0, figures)?;
            }
        }
        prof.log += t.elapsed();
        prof.step_done(step == start);
    }
    Ok(TrainOutcome { ema: layout.tensors(&ema)?, record: run.finish(name, opts)?, profile: prof })
}
