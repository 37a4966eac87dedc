//! `behaviour.png`: what the policies do. A handful of archive members spread over descriptor
//! space (farthest-point choice): the arm drawn at five time steps along its trajectory with its
//! end-effector path, one panel per member; ball in cup's ball path relative to the cup in the
//! three projections, one colour per member.

use plotters::prelude::*;

use super::PlotInput;
use super::descriptor_map::{View, coords, draw_layout, layout_legend, views};
use super::draw::{self, Frame, Mark, Pending};
use crate::Result;
use crate::env::Layout;

/// How many members are drawn.
pub const SHOWN: usize = 6;

/// Up to `k` members far apart in descriptor space (scaled by the bounds): the first member, then
/// repeatedly the one farthest from those chosen.
pub fn spread(bd: &[f64], bounds: &[[f64; 2]], k: usize) -> Vec<usize> {
    let d = bounds.len();
    let n = bd.len().checked_div(d).unwrap_or(0);
    if n == 0 || k == 0 {
        return vec![];
    }
    let dist = |a: usize, b: usize| -> f64 {
        (0..d)
            .map(|j| {
                let w = bounds[j][1] - bounds[j][0];
                let x = (bd[a * d + j] - bd[b * d + j]) / w;
                if x.is_finite() { x * x } else { 0.0 }
            })
            .sum()
    };
    let mut chosen = vec![0];
    let mut near: Vec<f64> = (0..n).map(|i| dist(i, 0)).collect();
    while chosen.len() < k.min(n) {
        let (best, &far) = near
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1).then(b.0.cmp(&a.0)))
            .unwrap_or((0, &0.0));
        if far <= 0.0 {
            break;
        }
        chosen.push(best);
        for (i, m) in near.iter_mut().enumerate() {
            *m = m.min(dist(i, best));
        }
    }
    chosen
}

/// The five time steps drawn of a trajectory of `len` steps.
fn moments(len: usize) -> Vec<usize> {
    let mut t: Vec<usize> = (0..=4).map(|k| (k * len + 2) / 4).collect();
    t.dedup();
    t
}

fn arm(p: &PlotInput, chosen: &[usize], figs: &mut Pending, title: &str, sub: &str) -> Result<()> {
    let v = &views(p)[0];
    let m = &p.members;
    let o = m.obs_dim;
    let d = p.bd_dim();
    let rows = chosen.len().div_ceil(3).max(1);
    let size = (1740, 40 + 560 * rows as u32 + 70);
    figs.figure("behaviour.png", size, title, sub, |area| {
        let (grid, leg) = area.split_vertically(560 * rows as u32);
        let cells = grid.split_evenly((rows, 3));
        for (&i, a) in chosen.iter().zip(&cells) {
            let s = m.states_of(i);
            let len = s.len() / o - 1;
            let bd = &m.bd[i * d..(i + 1) * d];
            let caption = format!(
                "member {i}: end effector ({:.2}, {:.2}) after {len} steps",
                bd[0], bd[1]
            );
            let mut c = draw::chart(a, &caption, v.frame, &v.x_label, &v.y_label, false)?;
            draw_layout(&mut c, v, &p.layout, false)?;
            // The path the descriptor follows (the observed end effector; on a model without
            // projection it may leave the kinematics of the predicted angles).
            let mut q = vec![0.0; d];
            let ee: Vec<(f64, f64)> = (0..=len)
                .map(|t| {
                    p.env.descriptor(&s[t * o..(t + 1) * o], &mut q);
                    (q[0], q[1])
                })
                .collect();
            let ts = moments(len);
            for (k, &t) in ts.iter().enumerate() {
                let shade = 0.85 * k as f64 / (ts.len().max(2) - 1) as f64;
                let col = draw::viridis(shade);
                let pts: Vec<(f64, f64)> = p
                    .env
                    .body_points(&s[t * o..(t + 1) * o])
                    .iter()
                    .map(|q| (q[0], q[1]))
                    .collect();
                draw::path(&mut c, &v.frame, &pts, col.stroke_width(2))?;
                let j: Vec<_> = pts.iter().map(|&q| (q, col)).collect();
                draw::dots(&mut c, &v.frame, &j, 2, true)?;
            }
            draw::path(&mut c, &v.frame, &ee, draw::PALETTE[3].stroke_width(2))?;
        }
        let mut entries = vec![
            ("arm at t = 0".to_string(), Mark::Line(draw::viridis(0.0), 3)),
            (
                "… at ¼, ½, ¾ of the episode …".to_string(),
                Mark::Line(draw::viridis(0.42), 3),
            ),
            ("at the last step".to_string(), Mark::Line(draw::viridis(0.85), 3)),
            ("end-effector path".to_string(), Mark::Line(draw::PALETTE[3], 2)),
        ];
        entries.extend(layout_legend(&p.layout).into_iter().take(3));
        let cols = leg.split_evenly((1, entries.len()));
        for (a, e) in cols.iter().zip(entries) {
            draw::legend(a, &[e])?;
        }
        Ok(())
    })
}

fn cup(p: &PlotInput, chosen: &[usize], figs: &mut Pending, title: &str, sub: &str) -> Result<()> {
    let vs: Vec<View> = views(p);
    let m = &p.members;
    let o = m.obs_dim;
    let Layout::BallInCup(l) = &p.layout else {
        return Ok(());
    };
    let paths: Vec<Vec<Vec<f64>>> = chosen
        .iter()
        .map(|&i| {
            let s = m.states_of(i);
            (0..s.len() / o)
                .map(|t| coords(&p.layout, &s[t * o..t * o + 3]))
                .collect()
        })
        .collect();
    figs.figure("behaviour.png", (1900, 720), title, sub, |area| {
        let (panels, side) = super::descriptor_map::panels(area, vs.len(), 360);
        for (v, a) in vs.iter().zip(&panels) {
            // Zoomed on where the ball goes: the string keeps it near the cup.
            let f = Frame {
                x: [-0.4, 0.4],
                y: v.frame.y,
            };
            let mut c = draw::chart(a, &v.caption, f, &v.x_label, &v.y_label, true)?;
            draw_layout(&mut c, v, &p.layout, true)?;
            for (k, path) in paths.iter().enumerate() {
                let col = draw::color(k);
                let pts: Vec<(f64, f64)> = path.iter().map(|q| (q[v.dims.0], q[v.dims.1])).collect();
                draw::path(&mut c, &f, &pts, col.stroke_width(2))?;
                if let Some(&last) = pts.last() {
                    draw::dots(&mut c, &f, &[(last, col)], 6, true)?;
                }
            }
            let r = (l.ball_rest[v.dims.0], l.ball_rest[v.dims.1]);
            c.draw_series(std::iter::once(Cross::new(r, 7, BLACK.stroke_width(2))))
                .map_err(draw::pe)?;
        }
        let mut entries: Vec<(String, Mark)> = chosen
            .iter()
            .enumerate()
            .map(|(k, &i)| {
                let len = m.lengths[i];
                let caught = len < p.env.horizon();
                let how = if caught {
                    format!("caught at step {len}")
                } else {
                    format!("{len} steps, not caught")
                };
                (format!("member {i}: {how}"), Mark::Line(draw::color(k), 3))
            })
            .collect();
        entries.push(("ball at the end".into(), Mark::Dot(draw::NEUTRAL)));
        entries.push(("ball at rest".into(), Mark::Cross(BLACK)));
        entries.extend(layout_legend(&p.layout));
        draw::legend(&side.margin(60, 0, 0, 0), &entries)
    })
}

/// Draws `behaviour.png`.
pub fn draw(p: &PlotInput, figs: &mut Pending) -> Result<()> {
    let m = &p.members;
    let chosen = spread(&m.bd, p.env.bd_bounds(), SHOWN);
    let what = if p.predicted() {
        "trajectories predicted by the model, not real"
    } else {
        "real trajectories"
    };
    let title = format!(
        "What the policies do: {} archive members of {} ({})",
        chosen.len(),
        p.label,
        p.env_name
    );
    let sub = format!(
        "{what}; members chosen far apart in descriptor space, out of {}",
        m.n
    );
    if chosen.is_empty() {
        return figs.figure("behaviour.png", (1000, 600), &title, &sub, |area| {
            draw::message(area, "", &["the archive is empty"])
        });
    }
    match p.layout {
        Layout::Arm(_) => arm(p, &chosen, figs, &title, &sub),
        Layout::BallInCup(_) => cup(p, &chosen, figs, &title, &sub),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_picks_far_apart_members() {
        // Four corners and a cluster near the first corner.
        let bd = [0.0, 0.0, 0.01, 0.0, 1.0, 1.0, 1.0, 0.0, 0.0, 1.0, 0.02, 0.01];
        let b = [[0.0, 1.0], [0.0, 1.0]];
        let mut c = spread(&bd, &b, 4);
        assert_eq!(c[0], 0);
        assert_eq!(c[1], 2);
        c.sort_unstable();
        assert_eq!(c, vec![0, 2, 3, 4]);
        // Duplicates stop the choice early.
        assert_eq!(spread(&[0.5, 0.5, 0.5, 0.5], &b, 3), vec![0]);
        assert!(spread(&[], &b, 3).is_empty());
    }

    #[test]
    fn moments_cover_the_episode() {
        assert_eq!(moments(250), vec![0, 63, 125, 188, 250]);
        assert_eq!(moments(1), vec![0, 1]);
    }
}
