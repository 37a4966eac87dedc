//! `plots/<env>_coverage_vs_real.png`: every group of the efficiency part on the same axes, real
//! coverage against real evaluations (log x), median line and quartile band.

use std::path::{Path, PathBuf};

use plotters::prelude::*;

use super::efficiency::{BUDGETS, Efficiency, Group, at_budget};
use crate::eval::coverage::CoverageCurve;
use crate::experiment::plots::{COLORS, register_font};
use crate::{Error, Result};

/// Evaluation counts at which a plot samples the curves: every count up to 100, then about 120
/// per decade, and the budgets themselves.
fn sample_points(max: usize) -> Vec<usize> {
    let mut xs: Vec<usize> = (1..=max.min(100)).collect();
    let mut x = 100.0f64;
    while (x as usize) < max {
        x *= 10f64.powf(1.0 / 120.0);
        xs.push((x.round() as usize).min(max));
    }
    xs.extend(BUDGETS.iter().copied().filter(|&b| b <= max));
    xs.sort_unstable();
    xs.dedup();
    xs
}

/// `(x, q1, median, q3)` of the group's curves at each sample point, over the curves that spent
/// at least `x` evaluations.
pub fn band(curves: &[&CoverageCurve]) -> Vec<(f64, f64, f64, f64)> {
    let max = curves.iter().map(|c| c.evaluations).max().unwrap_or(0);
    sample_points(max)
        .into_iter()
        .filter_map(|x| {
            let s = at_budget(curves, x).stats?;
            Some((x as f64, s.q1, s.median, s.q3))
        })
        .collect()
}

fn pe(path: &Path) -> impl Fn(String) -> Error + '_ {
    move |e| Error::bad_file(path, format!("drawing the plot: {e}"))
}

/// Draws `<dir>/<env>_coverage_vs_real.png` for every environment: each group's median real
/// coverage against real evaluations (log x) with its quartile band. Returns the files.
pub fn plots(dir: &Path, eff: &Efficiency) -> Result<Vec<PathBuf>> {
    register_font();
    let mut files = vec![];
    let mut envs: Vec<&str> = vec![];
    for g in &eff.groups {
        if !envs.contains(&g.env.as_str()) {
            envs.push(&g.env);
        }
    }
    for env in envs {
        let groups: Vec<(usize, &Group)> = eff.groups.iter().filter(|g| g.env == env).enumerate().collect();
        let bands: Vec<Vec<(f64, f64, f64, f64)>> = groups.iter().map(|(_, g)| band(&g.curves())).collect();
        let x_max = bands.iter().flatten().map(|p| p.0).fold(10.0f64, f64::max);
        let y_max = bands.iter().flatten().map(|p| p.3).fold(0.05f64, f64::max);
        let path = dir.join(format!("{env}_coverage_vs_real.png"));
        let tmp = dir.join(format!(".tmp-{env}_coverage_vs_real.png"));
        let err = pe(&path);
        {
            let root = BitMapBackend::new(&tmp, (1100, 700)).into_drawing_area();
            root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
            let mut chart = ChartBuilder::on(&root)
                .caption(
                    format!("{env}: real coverage against real evaluations (median, quartile band)"),
                    ("sans-serif", 22),
                )
                .margin(16)
                .x_label_area_size(50)
                .y_label_area_size(70)
                .build_cartesian_2d((1f64..x_max * 1.05).log_scale(), 0f64..(y_max * 1.08).min(1.0))
                .map_err(|e| err(e.to_string()))?;
            chart
                .configure_mesh()
                .x_desc("real evaluations (initializer episodes included; log scale)")
                .y_desc("real coverage (share of grid cells)")
                .label_style(("sans-serif", 14))
                .axis_desc_style(("sans-serif", 16))
                .light_line_style(RGBColor(240, 240, 240))
                .draw()
                .map_err(|e| err(e.to_string()))?;
            for ((k, g), b) in groups.iter().zip(&bands) {
                if b.is_empty() {
                    continue;
                }
                let col = COLORS[k % COLORS.len()];
                let mut poly: Vec<(f64, f64)> = b.iter().map(|p| (p.0, p.3)).collect();
                poly.extend(b.iter().rev().map(|p| (p.0, p.1)));
                chart
                    .draw_series(std::iter::once(Polygon::new(poly, col.mix(0.18).filled())))
                    .map_err(|e| err(e.to_string()))?;
                let n = g.cells.iter().filter(|c| c.real_curve.is_some()).count();
                chart
                    .draw_series(LineSeries::new(b.iter().map(|p| (p.0, p.2)), col.stroke_width(3)))
                    .map_err(|e| err(e.to_string()))?
                    .label(format!("{} (n={n})", g.name()))
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(3)));
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperLeft)
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font(("sans-serif", 14))
                .draw()
                .map_err(|e| err(e.to_string()))?;
            root.present().map_err(|e| err(e.to_string()))?;
        }
        std::fs::rename(&tmp, &path).map_err(|e| Error::io(&path, e))?;
        files.push(path.clone());
    }
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn curve(total: usize, evaluations: usize, fills: Vec<usize>) -> CoverageCurve {
        CoverageCurve {
            total_cells: total,
            evaluations,
            fills,
        }
    }

    #[test]
    fn bands_follow_the_cells_still_running() {
        let a = curve(4, 3, vec![1, 3]);
        let b = curve(4, 5, vec![2, 3, 5]);
        let pts = band(&[&a, &b]);
        assert_eq!(pts.len(), 5);
        assert_eq!(pts[0], (1.0, 0.0625, 0.125, 0.1875));
        // After evaluation 3 only `b` is left.
        assert_eq!(pts[4], (5.0, 0.75, 0.75, 0.75));
    }
}
