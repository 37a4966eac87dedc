//! `coverage.png`: the share of the descriptor grid's cells covered against evaluations, for the
//! folder and the `--compare` folders on the same axes and the same grid.

use plotters::prelude::*;

use super::PlotInput;
use super::draw::{self, Frame, Mark, Pending};
use crate::Result;

fn grid_name(cells: usize, d: usize) -> String {
    vec![cells.to_string(); d].join(" × ")
}

/// Draws `coverage.png` for `main` and `others`, all on `main`'s grid.
pub fn draw(main: &PlotInput, others: &[PlotInput], figs: &mut Pending) -> Result<()> {
    let cells = main.cells;
    let d = main.bd_dim();
    let all: Vec<&PlotInput> = std::iter::once(main).chain(others).collect();
    let curves: Vec<Vec<(f64, f64)>> = all
        .iter()
        .map(|p| {
            p.coverage_curve(cells)
                .into_iter()
                .map(|(x, y)| (x, 100.0 * y))
                .collect()
        })
        .collect();
    let any_pred = all.iter().any(|p| p.predicted());
    let title = format!(
        "Coverage of the {} descriptor grid ({}, {})",
        grid_name(cells, d),
        main.env_name,
        if any_pred && all.len() == 1 {
            "model predictions, not real evaluations"
        } else {
            "real evaluations"
        }
    );
    let mut notes: Vec<String> = all
        .iter()
        .filter_map(|p| p.evaluations_note.as_ref().map(|n| format!("{}: {n}", p.label)))
        .collect();
    if any_pred && all.len() > 1 {
        notes.push("'predicted': descriptors and evaluations on the model, not the real system".into());
    }
    let x_label = if any_pred && all.len() == 1 {
        "evaluations on the model"
    } else if any_pred {
        "evaluations (real episodes incl. the initial data; on the model for 'predicted')"
    } else {
        "evaluations (real episodes, the initial data included)"
    };
    let mut frame = Frame::of(curves.iter().flatten().copied().chain([(0.0, 0.0)]));
    frame.y[0] = 0.0;
    frame.y[1] = frame.y[1].max(1.0);
    figs.figure("coverage.png", (1320, 660), &title, &notes.join("; "), |area| {
        let (plot, side) = area.split_horizontally(860);
        let mut c = draw::chart(&plot, "", frame, x_label, "cells covered (%)", true)?;
        let mut entries = vec![];
        for (k, (p, curve)) in all.iter().zip(&curves).enumerate() {
            let col = draw::color(k);
            draw::path(&mut c, &frame, curve, col.stroke_width(3))?;
            let pts: Vec<_> = curve.iter().map(|&q| (q, col)).collect();
            draw::dots(&mut c, &frame, &pts, 4, true)?;
            let last = curve.last().map_or(0.0, |q| q.1);
            entries.push((format!("{} — {last:.1} %", p.legend()), Mark::Line(col, 3)));
        }
        draw::legend(&side.margin(40, 0, 0, 0), &entries)
    })
}
