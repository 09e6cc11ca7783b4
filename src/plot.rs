//! Line charts as PNG files for the experiments' report (AUC against K, ADD cumulative curves).
//!
//! Text is drawn with a bundled DejaVu Sans (assets/fonts, Bitstream Vera license) through
//! plotters' `ab_glyph` backend, so charts render the same on machines without system fonts.

use anyhow::{anyhow, bail, Result};
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::ops::Range;
use std::path::Path;
use std::sync::OnceLock;

/// Chart width in pixels.
pub const WIDTH: u32 = 900;
/// Chart height in pixels.
pub const HEIGHT: u32 = 560;
/// Series with at most this many points also get a marker at each point.
pub const MARKER_MAX_POINTS: usize = 20;

/// The bundled font; registered under plotters' "sans-serif" family on first use.
static FONT_TTF: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");
const FONT: &str = "sans-serif";

/// Series colours in order (RGB), picked to stay distinct from the black axes and grey grid.
pub const PALETTE: [[u8; 3]; 8] = [
    [31, 119, 180],  // blue
    [214, 39, 40],   // red
    [44, 160, 44],   // green
    [255, 127, 14],  // orange
    [148, 103, 189], // purple
    [140, 86, 75],   // brown
    [227, 119, 194], // pink
    [23, 190, 207],  // cyan
];

/// The RGB colour that series number `i` is drawn in (cycles through `PALETTE`).
pub fn series_colour(i: usize) -> [u8; 3] {
    PALETTE[i % PALETTE.len()]
}

/// One named line: points as (x, y), drawn in the given order.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

/// What the chart shows around its series.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Chart<'a> {
    pub title: &'a str,
    pub x_label: &'a str,
    pub y_label: &'a str,
    /// Log-scale x axis (for K = 1, 3, 10, 30, 100); all x must then be > 0.
    pub x_log: bool,
    /// Fixed y axis range (lo, hi); `None` fits the data with a small margin.
    pub y_range: Option<(f64, f64)>,
}

/// Draws the series as lines (with point markers when a series has <= 20 points) and a legend;
/// writes a WIDTH x HEIGHT PNG atomically (temp file + rename via `util::write_atomic`).
pub fn line_chart_png(path: &Path, chart: &Chart, series: &[Series]) -> Result<()> {
    let p = path.display();
    // One message (not a context chain) so that plain `{}` printing shows path and problem.
    let (xr, yr) = ranges(chart, series).map_err(|e| anyhow!("{p}: cannot draw chart: {e}"))?;
    register_font().map_err(|e| anyhow!("{p}: cannot draw chart: {e}"))?;
    let mut rgb = vec![255u8; (WIDTH * HEIGHT * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (WIDTH, HEIGHT)).into_drawing_area();
        let drawn = if chart.x_log {
            draw(&root, chart, series, xr.log_scale(), yr)
        } else {
            draw(&root, chart, series, xr, yr)
        };
        drawn.and_then(|_| root.present().map_err(|e| e.to_string()))
            .map_err(|e| anyhow!("{p}: drawing the chart failed: {e}"))?;
    }
    let img = image::RgbImage::from_raw(WIDTH, HEIGHT, rgb)
        .ok_or_else(|| anyhow!("{p}: pixel buffer has the wrong size"))?;
    crate::util::write_png_small(path, &img)
}

/// Registers the bundled font once per process; later calls return the first outcome.
fn register_font() -> Result<()> {
    static DONE: OnceLock<bool> = OnceLock::new();
    let ok = *DONE.get_or_init(|| plotters::style::register_font(FONT, FontStyle::Normal, FONT_TTF).is_ok());
    if !ok {
        bail!("bundled font assets/fonts/DejaVuSans.ttf could not be parsed");
    }
    Ok(())
}

/// Checks the input and returns the axis ranges: x spans the data, y is `y_range` or the
/// data with a 5% margin. Degenerate spans are widened so the axes stay drawable.
fn ranges(chart: &Chart, series: &[Series]) -> Result<(Range<f64>, Range<f64>)> {
    if series.is_empty() {
        bail!("no series to draw (series list is empty)");
    }
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for s in series {
        if s.points.is_empty() {
            bail!("series '{}' has no points", s.name);
        }
        for (i, &(x, y)) in s.points.iter().enumerate() {
            if !x.is_finite() || !y.is_finite() {
                bail!("series '{}' point {i} is ({x}, {y}); expected finite x and y", s.name);
            }
            if chart.x_log && x <= 0.0 {
                bail!("series '{}' point {i} has x = {x}; a log x axis needs x > 0", s.name);
            }
            (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
        }
    }
    if x0 == x1 {
        // One x value: widen by a factor on a log axis (stays > 0), by +-1 otherwise.
        (x0, x1) = if chart.x_log { (x0 / 2.0, x1 * 2.0) } else { (x0 - 1.0, x1 + 1.0) };
    }
    let (y0, y1) = match chart.y_range {
        Some((lo, hi)) => {
            if !lo.is_finite() || !hi.is_finite() || lo >= hi {
                bail!("y_range is ({lo}, {hi}); expected finite lo < hi");
            }
            (lo, hi)
        }
        None if y0 == y1 => (y0 - 1.0, y1 + 1.0),
        None => {
            let m = 0.05 * (y1 - y0);
            (y0 - m, y1 + m)
        }
    };
    Ok((x0..x1, y0..y1))
}

/// Draws title, mesh, lines, markers and legend onto `root`; `x` is a linear or log x spec.
fn draw<X>(
    root: &DrawingArea<BitMapBackend<'_>, Shift>,
    chart: &Chart,
    series: &[Series],
    x: X,
    y: Range<f64>,
) -> Result<(), String>
where
    X: AsRangedCoord<Value = f64>,
    X::CoordDescType: ValueFormatter<f64>,
{
    let e = |e: DrawingAreaErrorKind<_>| e.to_string();
    root.fill(&WHITE).map_err(e)?;
    let mut ctx = ChartBuilder::on(root)
        .caption(chart.title, (FONT, 24))
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(64)
        .build_cartesian_2d(x, y)
        .map_err(e)?;
    let mut mesh = ctx.configure_mesh();
    if chart.x_log {
        // Log ticks are powers of ten; plotters' default prints them as "10.0".
        mesh.x_label_formatter(&log_tick);
    }
    mesh.x_desc(chart.x_label)
        .y_desc(chart.y_label)
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 16))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(200, 200, 200))
        .draw()
        .map_err(e)?;
    for (i, s) in series.iter().enumerate() {
        let [r, g, b] = series_colour(i);
        let colour = RGBColor(r, g, b);
        let style = colour.stroke_width(2);
        ctx.draw_series(LineSeries::new(s.points.iter().copied(), style))
            .map_err(e)?
            .label(s.name.as_str())
            .legend(move |(lx, ly)| PathElement::new(vec![(lx, ly), (lx + 24, ly)], style));
        if s.points.len() <= MARKER_MAX_POINTS {
            ctx.draw_series(s.points.iter().map(|&p| Circle::new(p, 4, colour.filled()))).map_err(e)?;
        }
    }
    ctx.configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .label_font((FONT, 15))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(e)?;
    Ok(())
}

/// A log-axis tick value with just the decimals it needs: 0.01, 0.05, 1, 100.
fn log_tick(v: &f64) -> String {
    // The tolerance keeps a tick computed as 0.0999999 at one decimal ("0.1").
    let decimals = (-(v.log10() + 1e-6).floor()).clamp(0.0, 12.0) as usize;
    format!("{v:.decimals$}")
}
