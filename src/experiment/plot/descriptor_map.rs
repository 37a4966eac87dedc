//! `descriptor_map.png`: every evaluated descriptor coloured by iteration (generation for NS) on
//! the environment's descriptor space with its layout: the arm's arena, walls and reach; ball in
//! cup in three projections with the cup and the catch box. The coverage grid is faint behind
//! (filled cells shaded).
//!
//! Also the views the other figures share: which descriptor dimensions each panel shows, in what
//! coordinates, and the layout drawn on them.

use plotters::prelude::*;

use super::PlotInput;
use super::draw::{self, Area, Chart, Frame, Mark, Pending, Scale};
use crate::Result;
use crate::env::Layout;

/// One 2-D panel of the descriptor space.
#[derive(Debug, Clone)]
pub struct View {
    /// The plotted coordinates' dimensions.
    pub dims: (usize, usize),
    pub frame: Frame,
    /// The grid's bounds in these dimensions.
    pub bounds: [[f64; 2]; 2],
    pub caption: String,
    pub x_label: String,
    pub y_label: String,
}

/// Plotted coordinates of a descriptor: the arm's end effector as is; ball in cup's ball
/// relative to the cup's target (`−descriptor`), so the cup is drawn upright.
pub fn coords(layout: &Layout, bd: &[f64]) -> Vec<f64> {
    match layout {
        Layout::Arm(_) => bd.to_vec(),
        Layout::BallInCup(l) => l.ball_from_descriptor(bd).to_vec(),
    }
}

/// The panels of `p`'s descriptor space.
pub fn views(p: &PlotInput) -> Vec<View> {
    let b = p.env.bd_bounds();
    match &p.layout {
        Layout::Arm(_) => {
            let bounds = [b[0], b[1]];
            vec![View {
                dims: (0, 1),
                frame: Frame {
                    x: [b[0][0] - 0.02, b[0][1] + 0.02],
                    y: [b[1][0] - 0.02, b[1][1] + 0.02],
                },
                bounds,
                caption: String::new(),
                x_label: "end-effector x (m)".into(),
                y_label: "end-effector y (m)".into(),
            }]
        }
        Layout::BallInCup(_) => {
            // −descriptor: the bounds mirrored.
            let m = |k: usize| [-b[k][1], -b[k][0]];
            let axis = ["x", "y", "z"];
            let names = ["top view (x, y)", "front view (x, z)", "side view (y, z)"];
            [(0, 1), (0, 2), (1, 2)]
                .into_iter()
                .zip(names)
                .map(|((i, j), name)| View {
                    dims: (i, j),
                    frame: Frame { x: m(i), y: m(j) },
                    bounds: [m(i), m(j)],
                    caption: name.into(),
                    x_label: format!("ball − cup target, {} (m)", axis[i]),
                    y_label: format!("ball − cup target, {} (m)", axis[j]),
                })
                .collect()
        }
    }
}

/// Draws the fixed geometry of `layout` on a panel (`with_catch`: ball in cup's catch box).
pub fn draw_layout(c: &mut Chart, v: &View, layout: &Layout, with_catch: bool) -> Result<()> {
    let f = v.frame;
    match layout {
        Layout::Arm(l) => {
            let [ax, ay] = l.arena;
            let border = [
                (ax[0], ay[0]),
                (ax[1], ay[0]),
                (ax[1], ay[1]),
                (ax[0], ay[1]),
                (ax[0], ay[0]),
            ];
            draw::path(c, &f, &border, BLACK.stroke_width(2))?;
            c.draw_series(
                l.walls
                    .iter()
                    .map(|w| Rectangle::new([(w[0], w[1]), (w[2], w[3])], draw::GEOMETRY.filled())),
            )
            .map_err(draw::pe)?;
            // The reach circle (outside the unit arena for the study's arm, so clipped away).
            let circle: Vec<(f64, f64)> = (0..=240)
                .map(|k| {
                    let a = k as f64 / 240.0 * std::f64::consts::TAU;
                    (l.base[0] + l.reach * a.cos(), l.base[1] + l.reach * a.sin())
                })
                .collect();
            draw::path(c, &f, &circle, draw::GEOMETRY.stroke_width(1))?;
            c.draw_series(std::iter::once(Cross::new(
                (l.base[0], l.base[1]),
                6,
                BLACK.stroke_width(2),
            )))
            .map_err(draw::pe)?;
        }
        Layout::BallInCup(l) => {
            let (i, j) = v.dims;
            for s in &l.segments {
                draw::path(
                    c,
                    &f,
                    &[(s[0][i], s[0][j]), (s[1][i], s[1][j])],
                    draw::GEOMETRY.stroke_width(3),
                )?;
            }
            if with_catch {
                let h = l.catch_half_size;
                let bx = [(-h, -h), (h, -h), (h, h), (-h, h), (-h, -h)];
                draw::path(c, &f, &bx, draw::PALETTE[3].stroke_width(2))?;
            }
        }
    }
    Ok(())
}

/// Legend entries for the layout.
pub fn layout_legend(layout: &Layout) -> Vec<(String, Mark)> {
    match layout {
        Layout::Arm(l) => {
            let mut e = vec![
                ("arena".to_string(), Mark::Outline(BLACK)),
                ("base of the arm".to_string(), Mark::Cross(BLACK)),
            ];
            if !l.walls.is_empty() {
                e.push(("walls".into(), Mark::Square(draw::GEOMETRY)));
            }
            e.push((
                format!("reach {:.2} m: beyond the arena", l.reach),
                Mark::Line(draw::GEOMETRY, 1),
            ));
            e
        }
        Layout::BallInCup(l) => vec![
            ("cup (capsules)".to_string(), Mark::Line(draw::GEOMETRY, 3)),
            (
                format!("catch box (±{} m)", l.catch_half_size),
                Mark::Outline(draw::PALETTE[3]),
            ),
        ],
    }
}

/// Splits `area` into one square-ish panel per view plus a right strip of `side` pixels.
pub fn panels<'b>(area: &Area<'b>, n: usize, side: u32) -> (Vec<Area<'b>>, Area<'b>) {
    let (w, _) = area.dim_in_pixel();
    let (left, right) = area.split_horizontally(w.saturating_sub(side));
    (left.split_evenly((1, n.max(1))), right)
}

/// Draws `descriptor_map.png`.
pub fn draw(p: &PlotInput, figs: &mut Pending) -> Result<()> {
    let d = p.bd_dim();
    let ev = &p.evaluations;
    let n = ev.iteration.len();
    let pts: Vec<Vec<f64>> = (0..n)
        .map(|i| coords(&p.layout, &ev.bd[i * d..(i + 1) * d]))
        .collect();
    let tagged: Vec<i64> = ev.iteration.iter().copied().filter(|&t| t >= 0).collect();
    let scale = Scale::of(tagged.iter().map(|&t| t as f64));
    let unit = if p.source == super::Source::Run {
        "iteration"
    } else {
        "generation"
    };
    let vs = views(p);
    let title = format!("Descriptors of {} ({}): {n} {}", p.label, p.env_name, p.what());
    let mut sub = vec![format!(
        "coloured by {unit}; shaded: cells of the {}-per-dimension coverage grid that hold one",
        p.cells
    )];
    sub.extend(p.evaluations_note.clone());
    let size = if vs.len() == 1 { (1180, 900) } else { (1900, 720) };
    figs.figure("descriptor_map.png", size, &title, &sub.join("; "), |area| {
        let (areas, side) = panels(area, vs.len(), 330);
        for (v, a) in vs.iter().zip(&areas) {
            let mut c = draw::chart(a, &v.caption, v.frame, &v.x_label, &v.y_label, false)?;
            let flat: Vec<(f64, f64)> = pts.iter().map(|q| (q[v.dims.0], q[v.dims.1])).collect();
            draw::coverage_grid(&mut c, &v.frame, v.bounds, p.cells, &flat)?;
            let init: Vec<_> = flat
                .iter()
                .zip(&ev.iteration)
                .filter(|(_, t)| **t < 0)
                .map(|(q, _)| (*q, draw::NEUTRAL))
                .collect();
            draw::dots(&mut c, &v.frame, &init, 4, false)?;
            let rest: Vec<_> = flat
                .iter()
                .zip(&ev.iteration)
                .filter(|(_, t)| **t >= 0)
                .map(|(q, t)| (*q, scale.color(*t as f64)))
                .collect();
            draw::dots(&mut c, &v.frame, &rest, 3, true)?;
            // The layout on top, so the points do not hide it.
            draw_layout(&mut c, v, &p.layout, true)?;
        }
        let (bar, leg) = side.split_vertically(480);
        draw::colorbar(&bar, scale, unit, true)?;
        let mut entries = vec![];
        if ev.iteration.iter().any(|&t| t < 0) {
            entries.push((
                "initial data (bootstrap)".to_string(),
                Mark::Hollow(draw::NEUTRAL),
            ));
        }
        entries.push(("covered grid cell".to_string(), Mark::Square(draw::CELL_FILLED)));
        entries.extend(layout_legend(&p.layout));
        draw::legend(&leg, &entries)
    })
}
