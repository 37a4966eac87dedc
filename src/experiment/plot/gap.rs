//! `imagination_gap.png` (runs): for each transferred individual an arrow from the descriptor the
//! model predicted to the one the real system gave, coloured by the ensemble's disagreement along
//! its model trajectory; beside it, the descriptor error per iteration (median, quartile bars),
//! transferred individuals and the fixed test set.

use plotters::prelude::*;

use super::PlotInput;
use super::descriptor_map::{coords, draw_layout, layout_legend, views};
use super::draw::{self, Area, Frame, Mark, Pending, Scale};
use crate::Result;

/// (iteration, [q1, median, q3]) of one error series.
type Quartiles = Vec<(f64, [f64; 3])>;

/// The error-per-iteration panel.
fn errors(area: &Area, p: &PlotInput) -> Result<()> {
    let it = &p.iterations;
    let series: [(&str, Quartiles); 2] = [
        (
            "transferred (model vs real)",
            it.iter().map(|m| (m.iteration as f64, m.bd_error)).collect(),
        ),
        (
            "fixed test set (eval.test)",
            it.iter().map(|m| (m.iteration as f64, m.test_bd_error)).collect(),
        ),
    ];
    let has = |s: &Quartiles| s.iter().any(|q| q.1[1].is_finite());
    let mut frame = Frame::of(series.iter().flat_map(|(_, s)| {
        s.iter()
            .flat_map(|&(x, q)| [(x, q[0]), (x, q[2]), (x - 0.3, 0.0), (x + 0.3, q[1])])
    }));
    frame.y[0] = 0.0;
    let (plot, leg) = area.split_vertically(area.dim_in_pixel().1.saturating_sub(80));
    let mut c = draw::chart_with(
        &plot,
        "descriptor error per iteration",
        frame,
        "iteration",
        "descriptor error (m)",
        true,
        true,
    )?;
    let mut entries = vec![];
    for (k, (name, s)) in series.iter().enumerate().filter(|(_, (_, s))| has(s)) {
        let col = draw::color(k);
        let dx = if k == 0 { -0.06 } else { 0.06 };
        let med: Vec<(f64, f64)> = s.iter().map(|&(x, q)| (x + dx, q[1])).collect();
        draw::path(&mut c, &frame, &med, col.stroke_width(3))?;
        for &(x, q) in s {
            draw::path(
                &mut c,
                &frame,
                &[(x + dx, q[0]), (x + dx, q[2])],
                col.stroke_width(2),
            )?;
        }
        let pts: Vec<_> = med.iter().map(|&q| (q, col)).collect();
        draw::dots(&mut c, &frame, &pts, 5, true)?;
        entries.push((format!("{name}: median, q1–q3"), Mark::Line(col, 3)));
    }
    draw::legend(&leg, &entries)
}

/// Draws `imagination_gap.png`.
pub fn draw(p: &PlotInput, figs: &mut Pending) -> Result<()> {
    let title = format!(
        "Imagination gap of {} ({}): model-predicted vs real descriptors",
        p.label, p.env_name
    );
    let Some(t) = &p.transfers else {
        let sub = "this run does not record each transferred individual's prediction (transfers.npz): errors per iteration only";
        return figs.figure("imagination_gap.png", (1000, 640), &title, sub, |area| {
            errors(area, p)
        });
    };
    let d = p.bd_dim();
    // A few very uncertain individuals would make every other arrow the same dark colour: the
    // scale stops at the 95th percentile when the maximum is far above it.
    let mut scale = Scale::of(t.disagreement.iter().copied());
    let mut sorted: Vec<f64> = t.disagreement.iter().copied().filter(|x| x.is_finite()).collect();
    sorted.sort_by(f64::total_cmp);
    let p95 = sorted
        .get((sorted.len() * 95 / 100).min(sorted.len().saturating_sub(1)))
        .copied();
    let clipped = matches!(p95, Some(q) if q > scale.lo && scale.hi > 2.0 * q);
    if let (true, Some(q)) = (clipped, p95) {
        scale.hi = q;
    }
    let bar_label = if clipped {
        "mean ensemble disagreement (top 5 % at the top colour)"
    } else {
        "mean ensemble disagreement"
    };
    let vs = views(p);
    let n = t.iteration.len();
    let sub = format!(
        "{n} transferred individuals: arrow from the predicted descriptor to the real one, coloured by mean ensemble disagreement"
    );
    let size = if vs.len() == 1 { (1910, 860) } else { (1900, 1300) };
    figs.figure("imagination_gap.png", size, &title, &sub, |area| {
        // Arm: [map | colour bar | errors | legend]; ball in cup: three maps above
        // [errors | colour bar | legend].
        let (maps, bar, err_area, leg) = if vs.len() == 1 {
            let (m, r) = area.split_horizontally(820);
            let (b, r) = r.split_horizontally(140);
            let (e, l) = r.split_horizontally(620);
            (vec![m], b, e, l)
        } else {
            let (top, bottom) = area.split_vertically(640);
            let (e, r) = bottom.split_horizontally(1000);
            let (b, l) = r.split_horizontally(220);
            (top.split_evenly((1, 3)), b, e, l)
        };
        for (v, a) in vs.iter().zip(&maps) {
            let mut c = draw::chart(a, &v.caption, v.frame, &v.x_label, &v.y_label, false)?;
            let real: Vec<(f64, f64)> = (0..n)
                .map(|i| {
                    let q = coords(&p.layout, &t.real[i * d..(i + 1) * d]);
                    (q[v.dims.0], q[v.dims.1])
                })
                .collect();
            draw::coverage_grid(&mut c, &v.frame, v.bounds, p.cells, &[])?;
            draw_layout(&mut c, v, &p.layout, true)?;
            let head = 0.02 * (v.frame.x[1] - v.frame.x[0]);
            // Most uncertain last, so they are on top.
            let mut order: Vec<usize> = (0..n).collect();
            order.sort_by(|&a, &b| t.disagreement[a].total_cmp(&t.disagreement[b]));
            for &i in &order {
                let q = coords(&p.layout, &t.predicted[i * d..(i + 1) * d]);
                let col = scale.color(t.disagreement[i]);
                draw::dots(&mut c, &v.frame, &[((q[v.dims.0], q[v.dims.1]), col)], 3, false)?;
                draw::arrow(&mut c, &v.frame, (q[v.dims.0], q[v.dims.1]), real[i], head, col)?;
            }
        }
        draw::colorbar(&bar, scale, bar_label, false)?;
        errors(&err_area, p)?;
        let mut entries = vec![
            (
                "predicted descriptor (o)".to_string(),
                Mark::Hollow(draw::NEUTRAL),
            ),
            (
                "arrow head: real descriptor".to_string(),
                Mark::Line(draw::NEUTRAL, 2),
            ),
        ];
        entries.extend(layout_legend(&p.layout));
        draw::legend(&leg.margin(40, 0, 0, 0), &entries)
    })
}
