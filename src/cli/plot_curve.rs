//! `plot-curve`: validation figures against CPU hours from training runs'
//! `NAME.val.jsonl` logs, one line per run, as a PNG.

use anyhow::{bail, Context, Result};
use robokeygen::plot::{line_chart_png, Chart, Series};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct PlotCurveArgs {
    /// Validation logs (`WORK_DIR/detector.val.jsonl`), one series each.
    #[arg(required = true)]
    pub logs: Vec<PathBuf>,
    /// The figure to plot (a field of the log lines, e.g. median_px or pck5).
    #[arg(long, default_value = "median_px")]
    pub y: String,
    /// x axis: cpu_h (CPU hours of the run), wall_h or step.
    #[arg(long, default_value = "cpu_h")]
    pub x: String,
    /// Series names, in the order of the logs (default: each log's folder name).
    #[arg(long)]
    pub label: Vec<String>,
    #[arg(long)]
    pub title: Option<String>,
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(a: PlotCurveArgs) -> Result<()> {
    let (x_key, x_scale, x_label) = match a.x.as_str() {
        "cpu_h" => ("cpu_s", 1.0 / 3600.0, "CPU hours"),
        "wall_h" => ("wall_s", 1.0 / 3600.0, "wall hours"),
        "step" => ("step", 1.0, "step"),
        other => bail!("--x {other:?}: expected cpu_h, wall_h or step"),
    };
    let mut series = Vec::new();
    for (i, log) in a.logs.iter().enumerate() {
        let text = std::fs::read_to_string(log).with_context(|| format!("{}: cannot read", log.display()))?;
        let mut points = Vec::new();
        for (n, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
            let v: serde_json::Value = serde_json::from_str(line).with_context(|| format!("{}: line {}: not JSON", log.display(), n + 1))?;
            let get = |k: &str| v.get(k).and_then(serde_json::Value::as_f64).with_context(|| format!("{}: line {}: field {k:?}: expected a number", log.display(), n + 1));
            points.push((get(x_key)? * x_scale, get(&a.y)?));
        }
        let name = a.label.get(i).cloned().unwrap_or_else(|| log.parent().and_then(|p| p.file_name()).map(|f| f.to_string_lossy().into_owned()).unwrap_or_else(|| log.display().to_string()));
        series.push(Series { name, points });
    }
    let title = a.title.clone().unwrap_or_else(|| format!("{} against {x_label}", a.y));
    line_chart_png(&a.out, &Chart { title: &title, x_label, y_label: &a.y, x_log: false, y_range: None }, &series)?;
    outln!("plot-curve -> {}", a.out.display());
    Ok(())
}
