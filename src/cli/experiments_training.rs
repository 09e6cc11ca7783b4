//! `experiments training`: both trainers timed before and after the hand-written passes,
//! beside PyTorch on the same networks, in one run: docs/training.md (+ .json).
//!
//! Every row is a child process (`robokeygen bench train ... --json`, or the peer script
//! `benches/peer/train_step.py` under `--python`), run one after another in the same
//! minutes, so that the rows share the machine's load; the load average is recorded.
//! "Before" is the trainer as it was: candle's autograd with candle's own element-wise
//! thread pool (`CANDLE_NUM_THREADS` = all threads, which `cpu::tune_process` now sets to 1).

use anyhow::{bail, Context, Result};
use serde_json::{json, Value};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

#[derive(clap::Args, Debug)]
pub struct TrainingExpArgs {
    #[arg(long, default_value = "docs/training.md")]
    pub out: PathBuf,
    /// Timed steps per row (after a warm-up step).
    #[arg(long, default_value_t = 10)]
    pub steps: usize,
    /// A Python with PyTorch for the peer rows (e.g. a venv's bin/python); without it the
    /// peer rows are left out.
    #[arg(long)]
    pub python: Option<PathBuf>,
    /// Crops for the detector rows are rendered here once (64 crops, `synth --crop 160`).
    #[arg(long, default_value = "runs/experiments-training")]
    pub work_dir: PathBuf,
    /// A detector on pretrained features (MoveNet's) whose trainer gets rows of its own,
    /// beside PyTorch on the same graph; left out when the file is a compact detector's.
    #[arg(long, default_value = "weights/panda/detector.safetensors")]
    pub convnet_detector: PathBuf,
}

/// The label of the section of the detector on pretrained features.
const CONVNET: &str = "detector on MoveNet features";

/// One measured row: who trained, how, and the child's JSON.
struct Row {
    net: &'static str,
    trainer: &'static str,
    r: Value,
}

fn run_json(mut cmd: Command, what: &str) -> Result<Value> {
    let out = cmd.output().with_context(|| format!("{what}: cannot start"))?;
    if !out.status.success() {
        bail!("{what}: failed ({}): {}", out.status, String::from_utf8_lossy(&out.stderr).lines().last().unwrap_or(""));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text.lines().rev().find(|l| l.trim_start().starts_with('{')).with_context(|| format!("{what}: printed no JSON line"))?;
    serde_json::from_str(line).with_context(|| format!("{what}: bad JSON {line:?}"))
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg").map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" ")).unwrap_or_else(|_| "unknown".into())
}

fn ensure_crops(exe: &Path, dir: &Path) -> Result<PathBuf> {
    let crops = dir.join("crops");
    // synth writes sequence folders into it; a folder with any entry was rendered before
    if crops.read_dir().is_ok_and(|mut d| d.next().is_some()) {
        return Ok(crops);
    }
    let st = Command::new(exe)
        .args(["synth", "--camera", "random", "--crop", "160", "--frames", "64", "--seq-len", "8", "--seed", "99", "--no-msaa", "--cull-back-faces", "--out"])
        .arg(&crops)
        .status()
        .context("synth: cannot start")?;
    if !st.success() {
        bail!("synth of the benchmark crops failed ({st})");
    }
    Ok(crops)
}

pub fn run(a: TrainingExpArgs) -> Result<()> {
    let exe = std::env::current_exe()?;
    std::fs::create_dir_all(&a.work_dir).with_context(|| format!("{}: cannot create", a.work_dir.display()))?;
    let crops = ensure_crops(&exe, &a.work_dir)?;
    let threads = robokeygen::cpu::threads().to_string();
    let steps = a.steps.to_string();
    let load_before = loadavg();
    let mut rows = Vec::new();
    for net in ["lift", "detector"] {
        rows.extend(compact_rows(&exe, net, &crops, &threads, &steps, a.python.as_deref())?);
    }
    let convnet_json = a.convnet_detector.with_file_name("detector.json");
    let is_convnet = robokeygen::weights::read_config::<robokeygen::nn::detector::DetectorConfig>(&convnet_json).is_ok_and(|c| c.convnet.is_some());
    if is_convnet {
        let mut c = Command::new(&exe);
        c.args(["bench", "train", "--net", "detector", "--steps", &steps, "--json", "--init"]).arg(&a.convnet_detector).arg("--data").arg(&crops);
        eprintln!("experiments training: {CONVNET}, hand-written pass");
        rows.push(Row { net: CONVNET, trainer: "hand-written pass", r: run_json(c, "bench train --net detector --init")? });
        if let Some(py) = &a.python {
            let script = robokeygen::util::data_root().join("benches/peer/train_step.py");
            for (trainer, extra) in [("PyTorch", &[][..]), ("PyTorch, channels-last", &["--channels-last"][..])] {
                let mut c = Command::new(py);
                c.arg(&script).args(["--net", "detector", "--steps", &steps, "--threads", &threads, "--json", "--convnet"]).arg(&convnet_json).args(extra);
                eprintln!("experiments training: {CONVNET}, {trainer}");
                rows.push(Row { net: CONVNET, trainer, r: run_json(c, &format!("{} {}", py.display(), script.display()))? });
            }
        }
    }
    let load_after = loadavg();
    let md = markdown(&rows, &load_before, &load_after, &a)?;
    robokeygen::util::write_atomic(&a.out, md.as_bytes())?;
    let all: Vec<Value> = rows.iter().map(|r| json!({"net": r.net, "trainer": r.trainer, "result": r.r})).collect();
    let mut text = serde_json::to_string(&json!({"command": super::command_line(), "loadavg_before": load_before, "loadavg_after": load_after, "rows": all}))?;
    text.push('\n');
    robokeygen::util::write_atomic(&a.out.with_extension("json"), text.as_bytes())?;
    outln!("experiments training -> {}", a.out.display());
    Ok(())
}

/// The rows of the lift or compact detector trainer: before, candle without its pool, the
/// hand-written pass, and PyTorch under `python`.
fn compact_rows(exe: &Path, net: &'static str, crops: &Path, threads: &str, steps: &str, python: Option<&Path>) -> Result<Vec<Row>> {
    let mut rows = Vec::new();
    // (trainer label, engine, CANDLE_NUM_THREADS)
    for (trainer, engine, pool) in [("before: candle autograd, candle's pool", "candle", threads), ("candle autograd, pool off", "candle", "1"), ("hand-written pass", "backprop", "1")] {
        let mut c = Command::new(exe);
        c.args(["bench", "train", "--net", net, "--engine", engine, "--steps", steps, "--json"]).env("CANDLE_NUM_THREADS", pool);
        if net == "detector" {
            c.arg("--data").arg(crops);
        }
        eprintln!("experiments training: {net}, {trainer}");
        rows.push(Row { net, trainer, r: run_json(c, &format!("bench train --net {net} --engine {engine}"))? });
    }
    if let Some(py) = python {
        let script = robokeygen::util::data_root().join("benches/peer/train_step.py");
        let peers: &[(&'static str, &[&str])] = if net == "lift" { &[("PyTorch", &[])] } else { &[("PyTorch", &[]), ("PyTorch, channels-last", &["--channels-last"])] };
        for (trainer, extra) in peers {
            let mut c = Command::new(py);
            c.arg(&script).args(["--net", net, "--steps", steps, "--threads", threads, "--json"]).args(*extra);
            eprintln!("experiments training: {net}, {trainer}");
            rows.push(Row { net, trainer, r: run_json(c, &format!("{} {}", py.display(), script.display()))? });
        }
    }
    Ok(rows)
}

fn f(v: &Value, k: &str) -> f64 {
    v.get(k).and_then(Value::as_f64).unwrap_or(f64::NAN)
}

fn markdown(rows: &[Row], load_before: &str, load_after: &str, a: &TrainingExpArgs) -> Result<String> {
    let mut md = String::new();
    writeln!(md, "# Training speed\n")?;
    writeln!(md, "Written by `{}`; every row a separate process, one after another, {} timed steps each after a warm-up step. Load average (1, 5, 15 min) {load_before} before, {load_after} after, on {} threads.\n", super::command_line(), a.steps, robokeygen::cpu::threads())?;
    writeln!(md, "Our rows include drawing the batch (the `batch` phase); the PyTorch rows time the network's step alone on random tensors made once. `gemm` is the `gemm` crate's rate on a (1024 x 512) . (512 x 512) product measured inside each of our rows.\n")?;
    let mut verdicts = Vec::new();
    for net in ["lift", "detector", CONVNET] {
        let mine: Vec<&Row> = rows.iter().filter(|r| r.net == net).collect();
        if mine.is_empty() {
            continue;
        }
        let before = mine.iter().find(|r| r.trainer.starts_with("before")).map(|r| f(&r.r, "samples_per_s")).unwrap_or(f64::NAN);
        let torch = mine.iter().filter(|r| r.trainer.starts_with("PyTorch")).map(|r| f(&r.r, "samples_per_s")).fold(f64::NAN, f64::max);
        writeln!(md, "## {net} (batch {})\n", mine.first().map(|r| f(&r.r, "batch")).unwrap_or(f64::NAN))?;
        writeln!(md, "| trainer | ms/step | samples/s | GFLOP/s | % of gemm | x before | x PyTorch (best) |\n|---|---|---|---|---|---|---|")?;
        for r in &mine {
            let (g, gemm) = (f(&r.r, "gflops"), f(&r.r, "gemm_gflops"));
            let sps = f(&r.r, "samples_per_s");
            let pct = if gemm.is_finite() && g.is_finite() { format!("{:.0}", 100.0 * g / gemm) } else { "-".into() };
            let gs = if g.is_finite() { format!("{g:.1}") } else { "-".into() };
            let xb = if before.is_finite() { format!("{:.2}", sps / before) } else { "-".into() };
            writeln!(md, "| {} | {:.1} | {:.1} | {gs} | {pct} | {xb} | {:.2} |", r.trainer, f(&r.r, "step_ms"), sps, sps / torch)?;
        }
        writeln!(md, "\nWhere a step's time goes (ms per step):\n")?;
        writeln!(md, "| trainer | batch | forward | backward | optimiser | ema | log |\n|---|---|---|---|---|---|---|")?;
        for r in mine.iter().filter(|r| r.r.get("phases_ms").is_some()) {
            let ph: Vec<String> = r.r["phases_ms"].as_array().into_iter().flatten().map(|p| format!("{:.1}", p[1].as_f64().unwrap_or(f64::NAN))).collect();
            writeln!(md, "| {} | {} |", r.trainer, ph.join(" | "))?;
        }
        writeln!(md, "\n(The hand-written lift pass is one call for forward and backward, booked as forward; the detector's forward includes candle's loss and its gradient at the output.)\n")?;
        for r in mine.iter().filter(|r| r.r.get("layers_ms").and_then(Value::as_array).is_some_and(|l| !l.is_empty())) {
            let layers: Vec<String> = r.r["layers_ms"].as_array().into_iter().flatten().map(|p| format!("{} {:.1}", p[0].as_str().unwrap_or("?"), p[1].as_f64().unwrap_or(f64::NAN))).collect();
            writeln!(md, "Within forward and backward, ms per step by layer kind ({}): {}.\n", r.trainer, layers.join(", "))?;
        }
        let ours = mine.iter().find(|r| r.trainer == "hand-written pass").map(|r| &r.r);
        if let Some(o) = ours {
            let sps = f(o, "samples_per_s");
            if net == CONVNET {
                verdicts.push(format!("| {CONVNET} (not in the issue; the network now trained): at least PyTorch's crops/s (batch 16) | {:.1} against {:.1} | {} |", sps, torch, yes(sps >= torch)));
            } else if net == "detector" {
                verdicts.push(format!("| detector: at least PyTorch's crops/s (batch 16) | {:.1} against {:.1} | {} |", sps, torch, yes(sps >= torch)));
                verdicts.push(format!("| detector: at least 2.5x before | {:.2}x | {} |", sps / before, yes(sps / before >= 2.5)));
            } else {
                verdicts.push(format!("| lift: at least 1.5x PyTorch's samples/s (batch 1024) | {:.2}x | {} |", sps / torch, yes(sps / torch >= 1.5)));
                let pct = 100.0 * f(o, "gflops") / f(o, "gemm_gflops");
                verdicts.push(format!("| lift: at least 40 % of gemm's GFLOP/s | {pct:.0} % | {} |", yes(pct >= 40.0)));
            }
        }
    }
    writeln!(md, "## Targets (issue 16)\n\n| target | measured | met |\n|---|---|---|")?;
    for v in verdicts {
        writeln!(md, "{v}")?;
    }
    Ok(md)
}

fn yes(b: bool) -> &'static str {
    if b {
        "yes"
    } else {
        "no (or not measured)"
    }
}
