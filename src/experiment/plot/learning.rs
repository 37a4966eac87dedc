//! `learning.png` (runs): the holdout loss per epoch of each training (one line per iteration's
//! model), and the median prediction errors (1-step, 20-step, full horizon) per iteration on the
//! transferred individuals and on the fixed test set (log scale).

use plotters::prelude::*;

use super::PlotInput;
use super::draw::{self, Area, Frame, Mark, Pending, Scale};
use crate::Result;

fn losses(area: &Area, p: &PlotInput) -> Result<()> {
    let (plot, side) = area.split_horizontally(area.dim_in_pixel().0.saturating_sub(150));
    if p.training.is_empty() {
        // Older runs: only the final holdout loss of each training.
        let pts: Vec<(f64, f64)> = p
            .iterations
            .iter()
            .filter(|m| m.train_epochs > 0)
            .map(|m| (m.iteration as f64, m.train_holdout_loss))
            .collect();
        let f = Frame::of(pts.iter().copied());
        let mut c = draw::chart_with(
            &plot,
            "final holdout loss of each training",
            f,
            "iteration whose search used the model",
            "holdout loss (Gaussian NLL)",
            true,
            true,
        )?;
        draw::path(&mut c, &f, &pts, draw::color(0).stroke_width(2))?;
        let d: Vec<_> = pts.iter().map(|&q| (q, draw::color(0))).collect();
        return draw::dots(&mut c, &f, &d, 5, true);
    }
    let scale = Scale::of(p.training.iter().map(|t| t.iteration as f64));
    let curves: Vec<Vec<(f64, f64)>> = p
        .training
        .iter()
        .map(|t| {
            t.holdout_loss
                .iter()
                .enumerate()
                .map(|(e, &l)| ((e + 1) as f64, l))
                .collect()
        })
        .collect();
    let f = Frame::of(curves.iter().flatten().copied());
    let mut c = draw::chart(
        &plot,
        "holdout loss per epoch, each training",
        f,
        "epoch",
        "holdout loss (Gaussian NLL)",
        true,
    )?;
    for (t, curve) in p.training.iter().zip(&curves) {
        draw::path(&mut c, &f, curve, scale.color(t.iteration as f64).stroke_width(2))?;
    }
    draw::colorbar(&side, scale, "model of iteration", true)
}

fn prediction(area: &Area, caption: &str, rows: &[(f64, Vec<(String, f64)>)]) -> Result<()> {
    let mut names: Vec<String> = vec![];
    for (_, hs) in rows {
        for (h, _) in hs {
            if !names.contains(h) {
                names.push(h.clone());
            }
        }
    }
    if names.is_empty() {
        return draw::message(
            area,
            caption,
            &["not measured in this run", "(a fixed test set needs eval.test)"],
        );
    }
    let series: Vec<Vec<(f64, f64)>> = names
        .iter()
        .map(|n| {
            rows.iter()
                .filter_map(|(x, hs)| hs.iter().find(|(h, _)| h == n).map(|&(_, v)| (*x, v)))
                .filter(|q| q.1 > 0.0 && q.1.is_finite())
                .map(|(x, v)| (x, v.log10()))
                .collect()
        })
        .collect();
    let (plot, leg) = area.split_vertically(area.dim_in_pixel().1.saturating_sub(60));
    let mut f = Frame::of(series.iter().flatten().copied());
    f.x = [f.x[0].min(-0.2), f.x[1].max(0.2)];
    let mut c = ChartBuilder::on(&plot)
        .caption(caption, draw::font(18))
        .margin(12)
        .x_label_area_size(46)
        .y_label_area_size(66)
        .build_cartesian_2d(f.x[0]..f.x[1], f.y[0]..f.y[1])
        .map_err(draw::pe)?;
    let xt = ((f.x[1] - f.x[0]).ceil() as usize + 1).clamp(2, 12);
    c.configure_mesh()
        .x_desc("iteration")
        .x_labels(xt)
        .x_label_formatter(&|v: &f64| format!("{v:.0}"))
        .y_desc("median prediction error (obs. units, log)")
        .y_label_formatter(&draw::pow10)
        .label_style(draw::font(14))
        .axis_desc_style(draw::font(16))
        .light_line_style(RGBColor(240, 240, 240))
        .bold_line_style(RGBColor(222, 222, 222))
        .draw()
        .map_err(draw::pe)?;
    let mut entries = vec![];
    for (k, (n, s)) in names.iter().zip(&series).enumerate() {
        let col = draw::color(k);
        draw::path(&mut c, &f, s, col.stroke_width(3))?;
        let d: Vec<_> = s.iter().map(|&q| (q, col)).collect();
        draw::dots(&mut c, &f, &d, 5, true)?;
        let name = if n.parse::<usize>().is_ok() {
            format!("{n}-step")
        } else {
            n.clone()
        };
        entries.push((name, Mark::Line(col, 3)));
    }
    // Entries side by side under the chart.
    let cols = leg.split_evenly((1, entries.len().max(1)));
    for (a, e) in cols.iter().zip(entries) {
        draw::legend(a, &[e])?;
    }
    Ok(())
}

/// Draws `learning.png`.
pub fn draw(p: &PlotInput, figs: &mut Pending) -> Result<()> {
    let title = format!("Learning in {} ({})", p.label, p.env_name);
    let sub = if p.training.is_empty() {
        "this run does not record per-epoch holdout losses (training.jsonl): final losses only"
    } else {
        ""
    };
    let tr: Vec<(f64, Vec<(String, f64)>)> = p
        .iterations
        .iter()
        .map(|m| (m.iteration as f64, m.prediction_errors.clone()))
        .collect();
    let te: Vec<(f64, Vec<(String, f64)>)> = p
        .iterations
        .iter()
        .map(|m| (m.iteration as f64, m.test_prediction_errors.clone()))
        .collect();
    figs.figure("learning.png", (1860, 640), &title, sub, |area| {
        let a = area.split_evenly((1, 3));
        losses(&a[0], p)?;
        prediction(&a[1], "prediction error, transferred individuals", &tr)?;
        prediction(&a[2], "prediction error, fixed test set", &te)
    })
}
