//! PNG plots of a sweep report (plotters' bitmap backend, text in the shipped DejaVu Sans font,
//! so nothing depends on system fonts).
//!
//! Each function draws a row of panels sharing one legend: lines (histograms as densities, error
//! along the trajectory, coverage curves) or scatters.

use std::path::Path;
use std::sync::Once;

use plotters::prelude::*;

use crate::{Error, Result};

static FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

pub(crate) fn register_font() {
    REGISTER.call_once(|| {
        // The font is shipped with the crate; registering it cannot fail for a valid TTF.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// Colours of the series, in order (initializers keep the same colour across plots).
pub const COLORS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

/// One named series of points.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    pub name: String,
    /// Index into [`COLORS`] (taken modulo its length).
    pub color: usize,
    pub points: Vec<(f64, f64)>,
}

/// One panel: a title, axis labels and its series.
#[derive(Debug, Clone, PartialEq)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// Fixed x range; `None`: the data's.
    pub x_range: Option<[f64; 2]>,
    /// Fixed y range; `None`: the data's.
    pub y_range: Option<[f64; 2]>,
}

/// How points are drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Style {
    Lines,
    /// Lines on a logarithmic y axis (non-positive values dropped).
    LogLines,
    Scatter,
}

fn err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::bad_file(path, format!("drawing the plot: {e}"))
}

fn range(vals: impl Iterator<Item = f64>, log: bool) -> [f64; 2] {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in vals.filter(|v| v.is_finite() && (!log || *v > 0.0)) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return if log { [1e-3, 1.0] } else { [0.0, 1.0] };
    }
    if log {
        if hi <= lo {
            return [lo / 2.0, hi * 2.0];
        }
        return [lo / 1.2, hi * 1.2];
    }
    if hi <= lo {
        return [lo - 0.5, hi + 0.5];
    }
    let pad = 0.03 * (hi - lo);
    [lo - pad, hi + pad]
}

/// Draws `panels` side by side (`cols` per row) into a PNG at `path` (520 × 400 pixels per
/// panel, a lone panel 800 wide), written beside it and renamed into place.
pub fn draw(path: &Path, title: &str, panels: &[Panel], style: Style, cols: usize) -> Result<()> {
    register_font();
    let cols = cols.clamp(1, panels.len().max(1));
    let rows = panels.len().div_ceil(cols).max(1);
    // A lone panel is wider, so the figure title fits.
    let (pw, ph) = (if panels.len() == 1 { 800u32 } else { 520 }, 400u32);
    let size = (pw * cols as u32, ph * rows as u32 + 40);
    // Written beside the target and renamed (the backend picks the format from the extension).
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("plot.png");
    let tmp = path.with_file_name(format!(".tmp-{name}"));
    {
        let root = BitMapBackend::new(&tmp, size).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(path, e))?;
        let root = root
            .titled(title, ("sans-serif", 24).into_font())
            .map_err(|e| err(path, e))?;
        let areas = root.split_evenly((rows, cols));
        for (p, area) in panels.iter().zip(areas.iter()) {
            let log = style == Style::LogLines;
            let all = || p.series.iter().flat_map(|s| s.points.iter());
            let [x0, x1] = p.x_range.unwrap_or_else(|| range(all().map(|q| q.0), false));
            let [y0, y1] = p.y_range.unwrap_or_else(|| range(all().map(|q| q.1), log));
            let mut b = ChartBuilder::on(area);
            b.caption(&p.title, ("sans-serif", 18).into_font())
                .margin(10)
                .x_label_area_size(40)
                .y_label_area_size(60);
            macro_rules! body {
                ($chart:expr) => {{
                    let mut chart = $chart;
                    chart
                        .configure_mesh()
                        .x_desc(p.x_label.as_str())
                        .y_desc(p.y_label.as_str())
                        .label_style(("sans-serif", 13))
                        .draw()
                        .map_err(|e| err(path, e))?;
                    for s in &p.series {
                        let c = COLORS[s.color % COLORS.len()];
                        let pts: Vec<(f64, f64)> = s
                            .points
                            .iter()
                            .copied()
                            .filter(|q| q.0.is_finite() && q.1.is_finite() && (!log || q.1 > 0.0))
                            .collect();
                        let ann = match style {
                            Style::Scatter => chart
                                .draw_series(pts.iter().map(|&q| Circle::new(q, 2, c.mix(0.6).filled())))
                                .map_err(|e| err(path, e))?,
                            _ => chart
                                .draw_series(LineSeries::new(pts, c.stroke_width(2)))
                                .map_err(|e| err(path, e))?,
                        };
                        if !s.name.is_empty() {
                            ann.label(s.name.as_str()).legend(move |(x, y)| {
                                PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(3))
                            });
                        }
                    }
                    if p.series.iter().any(|s| !s.name.is_empty()) {
                        chart
                            .configure_series_labels()
                            .background_style(WHITE.mix(0.8))
                            .border_style(BLACK)
                            .label_font(("sans-serif", 13))
                            .draw()
                            .map_err(|e| err(path, e))?;
                    }
                }};
            }
            if log {
                body!(
                    b.build_cartesian_2d(x0..x1, (y0..y1).log_scale())
                        .map_err(|e| err(path, e))?
                );
            } else {
                body!(b.build_cartesian_2d(x0..x1, y0..y1).map_err(|e| err(path, e))?);
            }
        }
        root.present().map_err(|e| err(path, e))?;
    }
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}

/// Histogram counts over `[lo, hi]` as density points at the bin centres (area 1).
pub fn density(counts: &[f64], lo: f64, hi: f64) -> Vec<(f64, f64)> {
    let total: f64 = counts.iter().sum();
    let w = (hi - lo) / counts.len().max(1) as f64;
    counts
        .iter()
        .enumerate()
        .map(|(i, &c)| {
            let y = if total > 0.0 { c / (total * w) } else { 0.0 };
            (lo + (i as f64 + 0.5) * w, y)
        })
        .collect()
}
