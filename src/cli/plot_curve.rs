//! `plot-curve`: validation figures against CPU hours from training runs'
//! `NAME.val.jsonl` logs, one line per run, as a PNG.

use anyhow::{bail, Context, Result};
use robokeygen::plot::{line_chart_png, Chart, Series};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct PlotCurveArgs {
    /// Validation logs (`WORK_DIR/detector.val.jsonl`), one series each. `A,B` is one
    /// series of a run that B continues (`--init` from A's weights): B's x counts on from
    /// A's last point.
    #[arg(required = true)]
    pub logs: Vec<String>,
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
    /// Upper end of the y axis (from 0), e.g. to keep a run's first, untrained point from
    /// flattening the rest; points above it are clipped.
    #[arg(long)]
    pub y_max: Option<f64>,
    #[arg(long)]
    pub out: PathBuf,
    /// Also write a Markdown table of each series (first, best and last point, and the
    /// value at the end of the shortest series: the comparison at equal x).
    #[arg(long)]
    pub summary: Option<PathBuf>,
}

/// The value of a piecewise-linear series at `x` (None past its ends).
fn value_at(points: &[(f64, f64)], x: f64) -> Option<f64> {
    points.windows(2).find(|w| w[0].0 <= x && x <= w[1].0).map(|w| {
        let t = if w[1].0 > w[0].0 { (x - w[0].0) / (w[1].0 - w[0].0) } else { 1.0 };
        w[0].1 + t * (w[1].1 - w[0].1)
    })
}

fn summary(a: &PlotCurveArgs, x_label: &str, series: &[Series]) -> String {
    use std::fmt::Write as _;
    let end = series.iter().filter_map(|s| s.points.last().map(|p| p.0)).fold(f64::INFINITY, f64::min);
    let mut md = format!("Written by `{}`.\n\n", super::command_line());
    let _ = writeln!(md, "| run | points | first ({x_label}, {y}) | best | last | {y} at {x_label} = {end:.3} |", y = a.y);
    let _ = writeln!(md, "|---|---|---|---|---|---|");
    // lower is better for errors, higher for scores (PCK, AUC, IoU, shares in percent),
    // whatever set prefix the field carries (`panda_1_unique.mean_iou`)
    let field = a.y.rsplit('.').next().unwrap_or(&a.y);
    let higher = field.starts_with("pck") || field.starts_with("auc") || field.ends_with("iou") || field.ends_with("_pct");
    for s in series {
        let fmt = |p: Option<&(f64, f64)>| p.map_or("".into(), |p| format!("{:.3}, {:.2}", p.0, p.1));
        let best = s.points.iter().max_by(|p, q| if higher { p.1.total_cmp(&q.1) } else { q.1.total_cmp(&p.1) });
        let at = value_at(&s.points, end).map_or("".into(), |v| format!("{v:.2}"));
        let _ = writeln!(md, "| {} | {} | {} | {} | {} | {at} |", s.name, s.points.len(), fmt(s.points.first()), fmt(best), fmt(s.points.last()));
    }
    md
}

pub fn run(a: PlotCurveArgs) -> Result<()> {
    let (x_key, x_scale, x_label) = match a.x.as_str() {
        "cpu_h" => ("cpu_s", 1.0 / 3600.0, "CPU hours"),
        "wall_h" => ("wall_s", 1.0 / 3600.0, "wall hours"),
        "step" => ("step", 1.0, "step"),
        other => bail!("--x {other:?}: expected cpu_h, wall_h or step"),
    };
    let mut series = Vec::new();
    for (i, chain) in a.logs.iter().enumerate() {
        let mut points: Vec<(f64, f64)> = Vec::new();
        for log in chain.split(',').map(std::path::Path::new) {
            let offset = points.last().map_or(0.0, |p| p.0);
            let text = std::fs::read_to_string(log).with_context(|| format!("{}: cannot read", log.display()))?;
            for (n, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
                let v: serde_json::Value = serde_json::from_str(line).with_context(|| format!("{}: line {}: not JSON", log.display(), n + 1))?;
                let get = |k: &str| v.get(k).and_then(serde_json::Value::as_f64).with_context(|| format!("{}: line {}: field {k:?}: expected a number", log.display(), n + 1));
                points.push((offset + get(x_key)? * x_scale, get(&a.y)?));
            }
        }
        let log = PathBuf::from(chain.split(',').next().unwrap_or(chain));
        let name = a.label.get(i).cloned().unwrap_or_else(|| log.parent().and_then(|p| p.file_name()).map(|f| f.to_string_lossy().into_owned()).unwrap_or_else(|| log.display().to_string()));
        series.push(Series { name, points });
    }
    let title = a.title.clone().unwrap_or_else(|| format!("{} against {x_label}", a.y));
    line_chart_png(&a.out, &Chart { title: &title, x_label, y_label: &a.y, x_log: false, y_range: a.y_max.map(|m| (0.0, m)) }, &series)?;
    outln!("plot-curve -> {}", a.out.display());
    if let Some(path) = &a.summary {
        robokeygen::util::write_atomic(path, summary(&a, x_label, &series).as_bytes())?;
        outln!("plot-curve -> {}", path.display());
    }
    Ok(())
}
