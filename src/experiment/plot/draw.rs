//! Drawing helpers shared by the figures: figures written beside their targets and renamed at
//! the end, the Okabe–Ito palette and viridis for colour-blind-safe colours, charts, colour bars,
//! legends in their own strip (never over data), lines clipped to the chart.

use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::{Error, Result};

pub type Area<'b> = DrawingArea<BitMapBackend<'b>, Shift>;
pub type Chart<'a, 'b> = ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Okabe–Ito colours (blue, orange, bluish green, vermillion, reddish purple, sky blue, yellow).
pub const PALETTE: [RGBColor; 7] = [
    RGBColor(0, 114, 178),
    RGBColor(230, 159, 0),
    RGBColor(0, 158, 115),
    RGBColor(213, 94, 0),
    RGBColor(204, 121, 167),
    RGBColor(86, 180, 233),
    RGBColor(240, 228, 66),
];
/// Walls, the cup and other fixed geometry.
pub const GEOMETRY: RGBColor = RGBColor(90, 90, 90);
/// Cells of the coverage grid that hold a descriptor, and the grid's lines.
pub const CELL_FILLED: RGBColor = RGBColor(226, 236, 246);
pub const GRID_LINE: RGBColor = RGBColor(220, 220, 220);
/// Points without an iteration colour (the initializer's episodes).
pub const NEUTRAL: RGBColor = RGBColor(120, 120, 120);

/// The palette colour of series `i`.
pub fn color(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// Viridis at `t` in `[0, 1]` (linear between nine anchors of matplotlib's map).
pub fn viridis(t: f64) -> RGBColor {
    const A: [(u8, u8, u8); 9] = [
        (68, 1, 84),
        (71, 44, 122),
        (59, 81, 139),
        (44, 113, 142),
        (33, 144, 141),
        (39, 173, 129),
        (92, 200, 99),
        (170, 220, 50),
        (253, 231, 37),
    ];
    let t = if t.is_finite() { t.clamp(0.0, 1.0) } else { 0.0 };
    let x = t * (A.len() - 1) as f64;
    let i = (x.floor() as usize).min(A.len() - 2);
    let f = x - i as f64;
    let lerp = |a: u8, b: u8| (f64::from(a) + (f64::from(b) - f64::from(a)) * f).round() as u8;
    let (p, q) = (A[i], A[i + 1]);
    RGBColor(lerp(p.0, q.0), lerp(p.1, q.1), lerp(p.2, q.2))
}

/// A map from values in `[lo, hi]` to viridis.
#[derive(Debug, Clone, Copy)]
pub struct Scale {
    pub lo: f64,
    pub hi: f64,
}

impl Scale {
    /// The range of the finite values (a unit range when there are none or all are equal).
    pub fn of(vals: impl Iterator<Item = f64>) -> Self {
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for v in vals.filter(|v| v.is_finite()) {
            lo = lo.min(v);
            hi = hi.max(v);
        }
        if !lo.is_finite() {
            return Self { lo: 0.0, hi: 1.0 };
        }
        if hi <= lo {
            hi = lo + 1.0;
        }
        Self { lo, hi }
    }
    pub fn color(&self, v: f64) -> RGBColor {
        viridis((v - self.lo) / (self.hi - self.lo))
    }
}

/// A plotters error as the library's error.
pub fn pe(e: impl std::fmt::Display) -> Error {
    Error::invalid("drawing a plot", e.to_string())
}

pub fn font(size: u32) -> TextStyle<'static> {
    ("sans-serif", size).into_font().into()
}

/// Figures drawn so far, under temporary names until [`Pending::commit`].
pub struct Pending {
    dir: PathBuf,
    files: Vec<(PathBuf, PathBuf)>,
}

impl Pending {
    pub fn new(dir: &Path) -> Self {
        Self {
            dir: dir.to_path_buf(),
            files: vec![],
        }
    }

    /// Draws one figure of `size` pixels titled `title` (and `subtitle` in grey below it when not
    /// empty) into `name` (a temporary file until [`Self::commit`]); `body` draws the rest.
    pub fn figure(
        &mut self,
        name: &str,
        size: (u32, u32),
        title: &str,
        subtitle: &str,
        body: impl FnOnce(&Area) -> Result<()>,
    ) -> Result<()> {
        crate::experiment::plots::register_font();
        let path = self.dir.join(name);
        let tmp = self.dir.join(format!(".tmp-{name}"));
        self.files.push((tmp.clone(), path));
        let root = BitMapBackend::new(&tmp, size).into_drawing_area();
        root.fill(&WHITE).map_err(pe)?;
        let head_h = if subtitle.is_empty() { 44 } else { 70 };
        let (head, rest) = root.split_vertically(head_h);
        let cx = size.0 as i32 / 2;
        let top = Pos::new(HPos::Center, VPos::Top);
        head.draw(&Text::new(title, (cx, 10), font(24).pos(top)))
            .map_err(pe)?;
        if !subtitle.is_empty() {
            let st = font(16).color(&RGBColor(80, 80, 80)).pos(top);
            head.draw(&Text::new(subtitle, (cx, 42), st)).map_err(pe)?;
        }
        body(&rest)?;
        root.present().map_err(pe)?;
        Ok(())
    }

    /// Renames every figure into place; returns their paths.
    pub fn commit(self) -> Result<Vec<PathBuf>> {
        let mut out = vec![];
        for (tmp, path) in &self.files {
            std::fs::rename(tmp, path).map_err(|e| Error::io(path, e))?;
            out.push(path.clone());
        }
        Ok(out)
    }

    /// Removes every temporary figure.
    pub fn abandon(self) {
        for (tmp, _) in &self.files {
            let _ = std::fs::remove_file(tmp);
        }
    }
}

/// Axis ranges of a chart.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    pub x: [f64; 2],
    pub y: [f64; 2],
}

impl Frame {
    /// The range of the points, padded by 4 % (a unit range around a single value).
    pub fn of(pts: impl Iterator<Item = (f64, f64)>) -> Self {
        let (mut x, mut y) = (
            [f64::INFINITY, f64::NEG_INFINITY],
            [f64::INFINITY, f64::NEG_INFINITY],
        );
        for (a, b) in pts.filter(|p| p.0.is_finite() && p.1.is_finite()) {
            x = [x[0].min(a), x[1].max(a)];
            y = [y[0].min(b), y[1].max(b)];
        }
        let pad = |r: [f64; 2]| {
            if !r[0].is_finite() {
                return [0.0, 1.0];
            }
            if r[1] <= r[0] {
                let w = r[0].abs().max(1.0) * 0.5;
                return [r[0] - w, r[1] + w];
            }
            let p = 0.04 * (r[1] - r[0]);
            [r[0] - p, r[1] + p]
        };
        Self { x: pad(x), y: pad(y) }
    }

    fn inside(&self, p: (f64, f64)) -> bool {
        p.0 >= self.x[0] && p.0 <= self.x[1] && p.1 >= self.y[0] && p.1 <= self.y[1]
    }

    /// The part of segment `a`–`b` inside the frame (Liang–Barsky).
    pub fn clip(&self, a: (f64, f64), b: (f64, f64)) -> Option<((f64, f64), (f64, f64))> {
        if !(a.0.is_finite() && a.1.is_finite() && b.0.is_finite() && b.1.is_finite()) {
            return None;
        }
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let (mut t0, mut t1) = (0.0f64, 1.0f64);
        for (p, q) in [
            (-dx, a.0 - self.x[0]),
            (dx, self.x[1] - a.0),
            (-dy, a.1 - self.y[0]),
            (dy, self.y[1] - a.1),
        ] {
            if p == 0.0 {
                if q < 0.0 {
                    return None;
                }
            } else {
                let r = q / p;
                if p < 0.0 {
                    t0 = t0.max(r);
                } else {
                    t1 = t1.min(r);
                }
            }
        }
        (t0 <= t1).then_some(((a.0 + t0 * dx, a.1 + t0 * dy), (a.0 + t1 * dx, a.1 + t1 * dy)))
    }
}

/// A chart on `area` with a caption, axis labels and ticks; a light mesh when `mesh`.
pub fn chart<'a, 'b>(
    area: &'a Area<'b>,
    caption: &str,
    f: Frame,
    x_label: &str,
    y_label: &str,
    mesh: bool,
) -> Result<Chart<'a, 'b>> {
    chart_with(area, caption, f, x_label, y_label, mesh, false)
}

/// Tick labels with as many decimals as the axis' span needs.
fn ticks(span: f64) -> impl Fn(&f64) -> String {
    let dec = if span >= 20.0 {
        0
    } else if span >= 2.0 {
        1
    } else {
        2
    };
    move |v: &f64| format!("{v:.dec$}")
}

/// [`chart`] with integer ticks on the x axis when `int_x` (iterations, generations).
pub fn chart_with<'a, 'b>(
    area: &'a Area<'b>,
    caption: &str,
    f: Frame,
    x_label: &str,
    y_label: &str,
    mesh: bool,
    int_x: bool,
) -> Result<Chart<'a, 'b>> {
    let mut c = ChartBuilder::on(area)
        .caption(caption, font(18))
        .margin(12)
        .x_label_area_size(46)
        .y_label_area_size(66)
        .build_cartesian_2d(f.x[0]..f.x[1], f.y[0]..f.y[1])
        .map_err(pe)?;
    let mut m = c.configure_mesh();
    m.x_desc(x_label)
        .y_desc(y_label)
        .label_style(font(14))
        .axis_desc_style(font(16))
        .x_labels(if int_x {
            ((f.x[1] - f.x[0]).ceil() as usize + 1).clamp(2, 12)
        } else {
            8
        })
        .y_labels(8);
    let (fx, fy) = (
        ticks(if int_x { 100.0 } else { f.x[1] - f.x[0] }),
        ticks(f.y[1] - f.y[0]),
    );
    m.x_label_formatter(&fx).y_label_formatter(&fy);
    if mesh {
        m.light_line_style(RGBColor(240, 240, 240))
            .bold_line_style(RGBColor(222, 222, 222));
    } else {
        m.disable_mesh();
    }
    m.draw().map_err(pe)?;
    Ok(c)
}

/// A polyline clipped to the frame.
pub fn path(c: &mut Chart, f: &Frame, pts: &[(f64, f64)], style: ShapeStyle) -> Result<()> {
    let segs: Vec<_> = pts.windows(2).filter_map(|w| f.clip(w[0], w[1])).collect();
    c.draw_series(segs.into_iter().map(|(a, b)| PathElement::new(vec![a, b], style)))
        .map_err(pe)?;
    Ok(())
}

/// Filled or hollow dots at the points inside the frame.
pub fn dots(
    c: &mut Chart,
    f: &Frame,
    pts: &[((f64, f64), RGBColor)],
    radius: u32,
    filled: bool,
) -> Result<()> {
    let inside: Vec<_> = pts.iter().filter(|(p, _)| f.inside(*p)).collect();
    c.draw_series(inside.into_iter().map(|&(p, col)| {
        let style = if filled { col.filled() } else { col.stroke_width(1) };
        Circle::new(p, radius, style)
    }))
    .map_err(pe)?;
    Ok(())
}

/// An arrow from `a` to `b` (its head sized `head` in data units), clipped to the frame.
pub fn arrow(c: &mut Chart, f: &Frame, a: (f64, f64), b: (f64, f64), head: f64, col: RGBColor) -> Result<()> {
    let style = col.stroke_width(2);
    path(c, f, &[a, b], style)?;
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let len = (dx * dx + dy * dy).sqrt();
    if len > 1e-12 && f.inside(b) {
        let (ux, uy) = (dx / len, dy / len);
        let h = head.min(0.6 * len);
        let back = (b.0 - ux * h, b.1 - uy * h);
        let w = 0.45 * h;
        let l = (back.0 - uy * w, back.1 + ux * w);
        let r = (back.0 + uy * w, back.1 - ux * w);
        c.draw_series(std::iter::once(Polygon::new(vec![b, l, r], col.filled())))
            .map_err(pe)?;
    }
    Ok(())
}

/// The coverage grid of `cells` per dimension over the frame: filled cells (by the points) in a
/// faint colour, then the cell lines.
pub fn coverage_grid(
    c: &mut Chart,
    f: &Frame,
    bounds: [[f64; 2]; 2],
    cells: usize,
    pts: &[(f64, f64)],
) -> Result<()> {
    let cells = cells.max(1);
    let w = [
        (bounds[0][1] - bounds[0][0]) / cells as f64,
        (bounds[1][1] - bounds[1][0]) / cells as f64,
    ];
    let idx = |v: f64, k: usize| ((v - bounds[k][0]) / w[k]).floor();
    let mut filled = vec![false; cells * cells];
    for &(x, y) in pts {
        let (i, j) = (idx(x, 0), idx(y, 1));
        if (0.0..cells as f64).contains(&i) && (0.0..cells as f64).contains(&j) {
            filled[i as usize * cells + j as usize] = true;
        }
    }
    let rects = filled.iter().enumerate().filter(|(_, h)| **h).map(|(k, _)| {
        let (i, j) = ((k / cells) as f64, (k % cells) as f64);
        let x0 = bounds[0][0] + i * w[0];
        let y0 = bounds[1][0] + j * w[1];
        Rectangle::new([(x0, y0), (x0 + w[0], y0 + w[1])], CELL_FILLED.filled())
    });
    c.draw_series(rects).map_err(pe)?;
    for k in 0..=cells {
        let x = bounds[0][0] + k as f64 * w[0];
        let y = bounds[1][0] + k as f64 * w[1];
        path(
            c,
            f,
            &[(x, bounds[1][0]), (x, bounds[1][1])],
            GRID_LINE.stroke_width(1),
        )?;
        path(
            c,
            f,
            &[(bounds[0][0], y), (bounds[0][1], y)],
            GRID_LINE.stroke_width(1),
        )?;
    }
    Ok(())
}

/// A vertical colour bar of `scale` labelled `label`, in `area`.
pub fn colorbar(area: &Area, scale: Scale, label: &str, integer: bool) -> Result<()> {
    // A bar 36 pixels wide at the strip's left, after its tick labels.
    let w = area.dim_in_pixel().0 as i32;
    let mut c = ChartBuilder::on(area)
        .margin_top(30)
        .margin_bottom(30)
        .margin_left(10)
        .margin_right((w - 10 - 70 - 36).max(4))
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..1.0, scale.lo..scale.hi)
        .map_err(pe)?;
    let fmt = move |v: &f64| {
        if integer {
            format!("{}", v.round())
        } else if v.abs() >= 0.01 || *v == 0.0 {
            format!("{v:.3}")
        } else {
            format!("{v:.1e}")
        }
    };
    c.configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_desc(label)
        .y_labels(if integer {
            ((scale.hi - scale.lo) as usize + 1).min(8)
        } else {
            6
        })
        .y_label_formatter(&fmt)
        .label_style(font(14))
        .axis_desc_style(font(16))
        .draw()
        .map_err(pe)?;
    let n = 100;
    let h = (scale.hi - scale.lo) / n as f64;
    c.draw_series((0..n).map(|i| {
        let y = scale.lo + i as f64 * h;
        Rectangle::new([(0.0, y), (1.0, y + h)], scale.color(y + 0.5 * h).filled())
    }))
    .map_err(pe)?;
    Ok(())
}

/// How a legend entry is marked.
#[derive(Debug, Clone, Copy)]
pub enum Mark {
    Line(RGBColor, u32),
    Dot(RGBColor),
    Hollow(RGBColor),
    Square(RGBColor),
    Outline(RGBColor),
    Cross(RGBColor),
}

/// A legend drawn as a column of entries in its own area, so it never covers data.
pub fn legend(area: &Area, entries: &[(String, Mark)]) -> Result<()> {
    let left = Pos::new(HPos::Left, VPos::Center);
    for (k, (text, mark)) in entries.iter().enumerate() {
        let y = 24 + 26 * k as i32;
        let (x0, x1) = (10, 38);
        match *mark {
            Mark::Line(c, w) => area.draw(&PathElement::new(vec![(x0, y), (x1, y)], c.stroke_width(w))),
            Mark::Dot(c) => area.draw(&Circle::new((24, y), 5, c.filled())),
            Mark::Hollow(c) => area.draw(&Circle::new((24, y), 5, c.stroke_width(2))),
            Mark::Square(c) => area.draw(&Rectangle::new([(16, y - 8), (32, y + 8)], c.filled())),
            Mark::Outline(c) => area.draw(&Rectangle::new([(16, y - 8), (32, y + 8)], c.stroke_width(2))),
            Mark::Cross(c) => area.draw(&Cross::new((24, y), 6, c.stroke_width(2))),
        }
        .map_err(pe)?;
        area.draw(&Text::new(text.as_str(), (46, y), font(15).pos(left)))
            .map_err(pe)?;
    }
    Ok(())
}

/// A message in the middle of an area (a panel with nothing to show says why).
pub fn message(area: &Area, caption: &str, lines: &[&str]) -> Result<()> {
    let (w, h) = area.dim_in_pixel();
    let centre = Pos::new(HPos::Center, VPos::Center);
    area.draw(&Text::new(caption, (w as i32 / 2, 20), font(18).pos(centre)))
        .map_err(pe)?;
    for (k, l) in lines.iter().enumerate() {
        let y = h as i32 / 2 - 12 * lines.len() as i32 + 24 * k as i32;
        area.draw(&Text::new(
            *l,
            (w as i32 / 2, y),
            font(15).color(&RGBColor(80, 80, 80)).pos(centre),
        ))
        .map_err(pe)?;
    }
    Ok(())
}

/// Tick labels for a log10 axis: the value `10^v`.
pub fn pow10(v: &f64) -> String {
    let x = 10f64.powf(*v);
    if (0.01..1000.0).contains(&x) {
        format!("{x:.3}")
            .trim_end_matches('0')
            .trim_end_matches('.')
            .to_string()
    } else {
        format!("{x:.0e}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clipping_keeps_the_inside_part() {
        let f = Frame {
            x: [0.0, 1.0],
            y: [0.0, 1.0],
        };
        assert_eq!(f.clip((0.2, 0.2), (0.4, 0.6)), Some(((0.2, 0.2), (0.4, 0.6))));
        let ((a, b), (c, d)) = f.clip((-1.0, 0.5), (2.0, 0.5)).unwrap();
        assert_eq!((a, b, c, d), (0.0, 0.5, 1.0, 0.5));
        assert_eq!(f.clip((2.0, 2.0), (3.0, 3.0)), None);
        assert_eq!(f.clip((f64::NAN, 0.0), (0.5, 0.5)), None);
    }

    #[test]
    fn viridis_ends_and_scale() {
        assert_eq!(viridis(0.0), RGBColor(68, 1, 84));
        assert_eq!(viridis(1.0), RGBColor(253, 231, 37));
        assert_eq!(viridis(f64::NAN), viridis(0.0));
        let s = Scale::of([3.0, 3.0].into_iter());
        assert_eq!((s.lo, s.hi), (3.0, 4.0));
        assert_eq!(s.color(4.0), viridis(1.0));
    }
}
