//! The report's efficiency part, for sweeps with full-loop or model-free cells: real coverage
//! against real evaluations per environment × method entry × initializer, and the efficiency
//! ratio of every model-based (MB-NS) cell against the baseline cells it is paired with.
//!
//! - Real coverage is that of every real evaluation of a cell in the order they were spent (the
//!   initializer's episodes first) on the cell's `eval.coverage_cells` grid
//!   ([`CellResult::real_curve`], from its `evaluated.npz`). At each real budget of [`BUDGETS`]
//!   the median and quartiles are over the repetitions that spent at least that many; a cell that
//!   spent fewer has no value there (nothing is extrapolated) and is counted as short.
//! - Pairing: an MB-NS cell of repetition `r` is compared with the model-free cells of repetition
//!   `r` of the same environment (every model-free `sweep.methods` entry is a baseline). With
//!   `B_s` its real evaluations and `C_s` the cells its final coverage fills, `N_s` is the fewest
//!   real evaluations at which any baseline first fills `C_s` cells (a baseline that never does
//!   counts as its length + 1, and a ratio resting on that is a lower bound, "> …"); the ratio is
//!   `N_s / B_s` ([`efficiency_ratio`]). Per group the median over repetitions is given.

use std::collections::BTreeMap;
use std::fmt::Write as _;

pub use super::efficiency_plot::{band, plots};
use crate::eval::coverage::{CoverageCurve, Ratio, efficiency_ratio};
use crate::experiment::sweep::{CellResult, SweepInfo};

/// The real budgets the coverage table reports.
pub const BUDGETS: [usize; 5] = [50, 100, 200, 500, 1000];

/// Median and quartiles of a sample (linear interpolation between order statistics, as numpy's
/// default `percentile`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quartiles {
    pub q1: f64,
    pub median: f64,
    pub q3: f64,
    /// Sample size.
    pub n: usize,
}

/// [`Quartiles`] of `xs`; `None` when empty.
pub fn quartiles(xs: &[f64]) -> Option<Quartiles> {
    if xs.is_empty() {
        return None;
    }
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let q = |p: f64| {
        let h = p * (v.len() - 1) as f64;
        let (lo, hi) = (h.floor() as usize, h.ceil() as usize);
        v[lo] + (h - lo as f64) * (v[hi] - v[lo])
    };
    Some(Quartiles {
        q1: q(0.25),
        median: q(0.5),
        q3: q(0.75),
        n: v.len(),
    })
}

/// The coverage of several curves at one real budget.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AtBudget {
    pub budget: usize,
    /// Over the curves that spent at least `budget` evaluations; `None` if none did.
    pub stats: Option<Quartiles>,
    /// Curves that spent fewer (no value: not extrapolated).
    pub short: usize,
}

/// [`AtBudget`] of `curves` at `budget`.
pub fn at_budget(curves: &[&CoverageCurve], budget: usize) -> AtBudget {
    let vals: Vec<f64> = curves
        .iter()
        .filter(|c| c.evaluations >= budget)
        .map(|c| c.at(budget))
        .collect();
    AtBudget {
        budget,
        stats: quartiles(&vals),
        short: curves.len() - vals.len(),
    }
}

/// The ratio of one MB-NS cell against its paired baselines `(cell id, curve)`, with the id of
/// the baseline that set `N_s` (the first listed on a tie). Baselines on another grid are not
/// comparable and left out; `None` when none is left.
pub fn cell_ratio(mb: &CoverageCurve, baselines: &[(&str, &CoverageCurve)]) -> Option<(Ratio, String)> {
    let same: Vec<(&str, &CoverageCurve)> = baselines
        .iter()
        .copied()
        .filter(|(_, b)| b.total_cells == mb.total_cells)
        .collect();
    if same.is_empty() {
        return None;
    }
    let cells = mb.fills.len();
    let curves: Vec<&CoverageCurve> = same.iter().map(|(_, c)| *c).collect();
    let r = efficiency_ratio(cells, mb.evaluations, &curves);
    let reach = |c: &CoverageCurve| c.first_reaching_cells(cells).unwrap_or(c.evaluations + 1);
    let best = same
        .iter()
        .find(|(_, c)| reach(c) == r.baseline_evaluations)
        .map_or(String::new(), |(id, _)| id.to_string());
    Some((r, best))
}

/// The median of ratios over repetitions, and whether it is a lower bound only: it is exact
/// unless a lower-bound ratio sits at or below the median's place (raising that one could raise
/// the median).
pub fn median_ratio(rs: &[Ratio]) -> Option<(f64, bool)> {
    if rs.is_empty() {
        return None;
    }
    let mut v: Vec<&Ratio> = rs.iter().collect();
    // On equal values the exact ones first: a bound equal to an exact value does not move it.
    v.sort_by(|a, b| {
        a.ratio
            .total_cmp(&b.ratio)
            .then(a.lower_bound.cmp(&b.lower_bound))
    });
    let n = v.len();
    let hi = n / 2;
    let med = if n % 2 == 1 {
        v[hi].ratio
    } else {
        0.5 * (v[hi - 1].ratio + v[hi].ratio)
    };
    Some((med, v[..=hi].iter().any(|r| r.lower_bound)))
}

/// Cells sharing environment, method entry, initializer, budget and other swept values.
#[derive(Debug, Clone)]
pub struct Group<'a> {
    pub env: String,
    pub method: String,
    pub model_based: bool,
    pub init: String,
    pub episodes: usize,
    /// The other swept values, `key = value, ...` (empty when none).
    pub label: String,
    /// The group's cells that have a coverage curve, by repetition.
    pub cells: Vec<&'a CellResult>,
}

impl Group<'_> {
    /// The coverage curves of the group's cells.
    pub fn curves(&self) -> Vec<&CoverageCurve> {
        self.cells.iter().filter_map(|c| c.real_curve.as_ref()).collect()
    }

    /// `method`, `method / init` or `method / init / e<episodes>` with the label: the series name.
    pub fn name(&self) -> String {
        let mut s = self.method.clone();
        if self.model_based {
            let _ = write!(s, " / {} / {} ep.", self.init, self.episodes);
            if !self.label.is_empty() {
                let _ = write!(s, " / {}", self.label);
            }
        }
        s
    }
}

/// One MB-NS cell's ratio.
#[derive(Debug, Clone, PartialEq)]
pub struct CellRatio {
    pub cell: String,
    pub repetition: usize,
    /// `B_s`.
    pub evaluations: usize,
    /// `C_s`, in cells, and the grid's cell count.
    pub cells: usize,
    pub grid_cells: usize,
    pub ratio: Ratio,
    /// The baseline cell that set `N_s`.
    pub best: String,
    /// Every paired baseline cell.
    pub baselines: Vec<String>,
}

/// The efficiency part of a report.
#[derive(Debug, Clone)]
pub struct Efficiency<'a> {
    /// Groups with at least one coverage curve, in the sweep's order (environment, method entry,
    /// initializer, budget, other values).
    pub groups: Vec<Group<'a>>,
    /// Per group (same index), the ratios of its MB-NS cells (empty for baselines).
    pub ratios: Vec<Vec<CellRatio>>,
    /// MB-NS cells of a repetition with no baseline cell to compare with.
    pub unpaired: Vec<String>,
}

impl Efficiency<'_> {
    /// Whether there is anything to report.
    pub fn is_empty(&self) -> bool {
        self.groups.is_empty()
    }
}

/// Groups the cells with a coverage curve and computes every MB-NS cell's ratio.
pub fn efficiency<'a>(info: &SweepInfo, cells: &'a [CellResult]) -> Efficiency<'a> {
    let pos = |list: &[String], x: &str| list.iter().position(|v| v == x).unwrap_or(usize::MAX);
    let methods: Vec<String> = info.methods.iter().map(|m| m.name.clone()).collect();
    let episodes: Vec<String> = info.episodes.iter().map(|e| e.to_string()).collect();
    let mut map: BTreeMap<(usize, usize, usize, usize, String), Group<'a>> = BTreeMap::new();
    for c in cells.iter().filter(|c| c.real_curve.is_some()) {
        let label = c
            .extras
            .iter()
            .map(|(k, v)| format!("{k} = {v}"))
            .collect::<Vec<_>>()
            .join(", ");
        // One group per everything but the repetition, in the sweep's order.
        let gkey = (
            pos(&info.envs, &c.env),
            pos(&methods, &c.method),
            pos(&info.inits, &c.init),
            pos(&episodes, &c.episodes.to_string()),
            label.clone(),
        );
        map.entry(gkey)
            .or_insert_with(|| Group {
                env: c.env.clone(),
                method: c.method.clone(),
                model_based: c.model_based(),
                init: c.init.clone(),
                episodes: c.episodes,
                label,
                cells: vec![],
            })
            .cells
            .push(c);
    }
    let mut groups: Vec<Group<'a>> = map.into_values().collect();
    for g in &mut groups {
        g.cells.sort_by_key(|c| (c.repetition, c.index));
    }
    let mut unpaired = vec![];
    let ratios = groups
        .iter()
        .map(|g| {
            if !g.model_based {
                return vec![];
            }
            let mut out = vec![];
            for c in &g.cells {
                let Some(mb) = &c.real_curve else { continue };
                let base: Vec<(&str, &CoverageCurve)> = cells
                    .iter()
                    .filter(|b| !b.model_based() && b.env == c.env && b.repetition == c.repetition)
                    .filter_map(|b| b.real_curve.as_ref().map(|k| (b.id.as_str(), k)))
                    .collect();
                match cell_ratio(mb, &base) {
                    Some((ratio, best)) => out.push(CellRatio {
                        cell: c.id.clone(),
                        repetition: c.repetition,
                        evaluations: mb.evaluations,
                        cells: mb.fills.len(),
                        grid_cells: mb.total_cells,
                        ratio,
                        best,
                        baselines: base
                            .iter()
                            .filter(|(_, k)| k.total_cells == mb.total_cells)
                            .map(|(id, _)| id.to_string())
                            .collect(),
                    }),
                    None => unpaired.push(c.id.clone()),
                }
            }
            out
        })
        .collect();
    Efficiency {
        groups,
        ratios,
        unpaired,
    }
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn num(x: f64) -> String {
    if x.is_finite() {
        format!("{x}")
    } else {
        "NaN".into()
    }
}

fn extras_of<'a>(g: &Group<'a>) -> BTreeMap<&'a str, &'a str> {
    g.cells
        .first()
        .map(|c| c.extras.iter().map(|(k, v)| (k.as_str(), v.as_str())).collect())
        .unwrap_or_default()
}

fn key_columns(out: &mut String, info: &SweepInfo, g: &Group) {
    let _ = write!(
        out,
        "{},{},{},{}",
        csv_field(&g.env),
        csv_field(&g.method),
        csv_field(&g.init),
        g.episodes
    );
    let ex = extras_of(g);
    for k in &info.extra_keys {
        out.push(',');
        out.push_str(&csv_field(ex.get(k.as_str()).copied().unwrap_or("")));
    }
}

fn key_header(info: &SweepInfo) -> String {
    let mut s = String::from("env,method,init,episodes");
    for k in &info.extra_keys {
        s.push(',');
        s.push_str(&csv_field(k));
    }
    s
}

/// `efficiency.csv`: per group and real budget, the coverage's median and quartiles over the
/// repetitions that spent at least that budget (`n`), and how many spent fewer (`short`; empty
/// statistics when `n` is 0).
pub fn efficiency_csv(info: &SweepInfo, eff: &Efficiency) -> String {
    let mut out = key_header(info);
    out.push_str(",grid_cells,real_evaluations,n,short,median,q1,q3\n");
    for g in &eff.groups {
        let curves = g.curves();
        let grid = curves.first().map_or(0, |c| c.total_cells);
        for b in BUDGETS {
            let a = at_budget(&curves, b);
            key_columns(&mut out, info, g);
            let (n, m, q1, q3) = match a.stats {
                Some(s) => (s.n, num(s.median), num(s.q1), num(s.q3)),
                None => (0, String::new(), String::new(), String::new()),
            };
            let _ = writeln!(out, ",{grid},{b},{n},{},{m},{q1},{q3}", a.short);
        }
    }
    out
}

/// `ratios.csv`: one row per MB-NS cell: its real evaluations `B_s`, final coverage (cells and
/// fraction), the baseline that set `N_s`, `N_s`, whether it is a lower bound, the ratio, and
/// every baseline cell it was paired with (`;`-separated).
pub fn ratios_csv(info: &SweepInfo, eff: &Efficiency) -> String {
    let mut out = key_header(info);
    out.push_str(
        ",repetition,cell,real_evaluations,final_cells,grid_cells,final_coverage,baseline,\
         baseline_evaluations,lower_bound,ratio,baselines\n",
    );
    for (g, rs) in eff.groups.iter().zip(&eff.ratios) {
        for r in rs {
            key_columns(&mut out, info, g);
            let _ = writeln!(
                out,
                ",{},{},{},{},{},{},{},{},{},{},{}",
                r.repetition,
                csv_field(&r.cell),
                r.evaluations,
                r.cells,
                r.grid_cells,
                num(r.cells as f64 / r.grid_cells.max(1) as f64),
                csv_field(&r.best),
                r.ratio.baseline_evaluations,
                r.ratio.lower_bound,
                num(r.ratio.ratio),
                csv_field(&r.baselines.join(";"))
            );
        }
    }
    out
}

fn ratio_text(r: f64, lower: bool) -> String {
    format!("{}{r:.2}×", if lower { "> " } else { "" })
}

fn grid_name(total: usize, d: usize) -> String {
    let side = (total as f64).powf(1.0 / d.max(1) as f64).round() as usize;
    if side.pow(d as u32) == total {
        vec![side.to_string(); d].join(" × ")
    } else {
        format!("{total} cells")
    }
}

/// The efficiency section of `report.md`; empty when there is nothing to report.
pub fn efficiency_md(info: &SweepInfo, eff: &Efficiency) -> String {
    if eff.is_empty() {
        return String::new();
    }
    let mut out = String::from("# Efficiency: real coverage against real evaluations\n\n");
    out.push_str(
        "Real coverage: the share of the `eval.coverage_cells` grid filled by every real \
         evaluation of a cell, in the order they were spent (initializer episodes first). At each \
         real budget: median [q1, q3] over the repetitions that spent at least that many (`n`); \
         a cell that spent fewer has no value there — it is not extrapolated — and is counted as \
         short. Also in `efficiency.csv`.\n\n",
    );
    out.push_str(
        "Efficiency ratio (`ratios.csv`): the MB-NS cell of repetition r is paired with the \
         model-free (baseline) cells of repetition r of the same environment. `B_s` is its real \
         evaluations, `C_s` the cells its final coverage fills, `N_s` the fewest real evaluations \
         at which any paired baseline first fills `C_s` cells (one that never does counts as its \
         length + 1, and the ratio is then a lower bound, \"> …\"); ratio = `N_s / B_s`.\n\n",
    );
    let mut envs: Vec<&str> = vec![];
    for g in &eff.groups {
        if !envs.contains(&g.env.as_str()) {
            envs.push(&g.env);
        }
    }
    for env in envs {
        let idx: Vec<usize> = (0..eff.groups.len())
            .filter(|&i| eff.groups[i].env == env)
            .collect();
        let grids: Vec<usize> = idx
            .iter()
            .filter_map(|&i| eff.groups[i].curves().first().map(|c| c.total_cells))
            .collect();
        let d = eff.groups[idx[0]]
            .cells
            .first()
            .and_then(|c| c.full_loop.as_ref())
            .map_or(2, |l| l.bd_dim);
        let grid = grids.first().copied().unwrap_or(0);
        let _ = writeln!(
            out,
            "## {env} (coverage grid {}{})\n",
            grid_name(grid, d),
            if grids.iter().any(|&g| g != grid) {
                "; some groups use another grid"
            } else {
                ""
            }
        );
        let _ = write!(out, "| method | init | episodes |");
        let with_label = idx.iter().any(|&i| !eff.groups[i].label.is_empty());
        if with_label {
            out.push_str(" other values |");
        }
        for b in BUDGETS {
            let _ = write!(out, " {b} |");
        }
        out.push_str(" final (real evaluations) |\n|---|---|---:|");
        if with_label {
            out.push_str("---|");
        }
        out.push_str(&"---|".repeat(BUDGETS.len() + 1));
        out.push('\n');
        for &i in &idx {
            let g = &eff.groups[i];
            let curves = g.curves();
            let (init, ep) = if g.model_based {
                (g.init.clone(), g.episodes.to_string())
            } else {
                ("—".into(), "—".into())
            };
            let _ = write!(out, "| {} | {init} | {ep} |", g.method);
            if with_label {
                let _ = write!(out, " {} |", g.label);
            }
            for b in BUDGETS {
                let a = at_budget(&curves, b);
                let short = if a.short > 0 {
                    format!(" ({} short)", a.short)
                } else {
                    String::new()
                };
                match a.stats {
                    Some(s) => {
                        let _ = write!(
                            out,
                            " {:.3} [{:.3}, {:.3}] n={}{short} |",
                            s.median, s.q1, s.q3, s.n
                        );
                    }
                    None => {
                        let _ = write!(out, " —{short} |");
                    }
                }
            }
            let fin: Vec<f64> = curves.iter().map(|c| c.final_coverage()).collect();
            let evals: Vec<f64> = curves.iter().map(|c| c.evaluations as f64).collect();
            match (quartiles(&fin), quartiles(&evals)) {
                (Some(f), Some(e)) => {
                    let _ = writeln!(out, " {:.3} ({:.0}) n={} |", f.median, e.median, f.n);
                }
                _ => out.push_str(" — |\n"),
            }
        }
        let mb: Vec<usize> = idx
            .iter()
            .copied()
            .filter(|&i| eff.groups[i].model_based)
            .collect();
        if mb.is_empty() {
            out.push('\n');
            continue;
        }
        out.push_str("\nEfficiency ratio `N_s / B_s` per repetition (the baseline that set `N_s`) and the median over repetitions:\n\n");
        let reps = info.repetitions;
        let _ = write!(out, "| method | init | episodes |");
        if with_label {
            out.push_str(" other values |");
        }
        for r in 0..reps {
            let _ = write!(out, " r{r} |");
        }
        out.push_str(" median |\n|---|---|---:|");
        if with_label {
            out.push_str("---|");
        }
        out.push_str(&"---|".repeat(reps + 1));
        out.push('\n');
        for i in mb {
            let g = &eff.groups[i];
            let rs = &eff.ratios[i];
            let _ = write!(out, "| {} | {} | {} |", g.method, g.init, g.episodes);
            if with_label {
                let _ = write!(out, " {} |", g.label);
            }
            for r in 0..reps {
                match rs.iter().find(|x| x.repetition == r) {
                    Some(x) => {
                        let _ = write!(
                            out,
                            " {} ({}: {} vs {}) |",
                            ratio_text(x.ratio.ratio, x.ratio.lower_bound),
                            x.best,
                            x.ratio.baseline_evaluations,
                            x.evaluations
                        );
                    }
                    None => out.push_str(" — |"),
                }
            }
            let all: Vec<Ratio> = rs.iter().map(|x| x.ratio).collect();
            match median_ratio(&all) {
                Some((m, lower)) => {
                    let _ = writeln!(out, " {} (n={}) |", ratio_text(m, lower), all.len());
                }
                None => out.push_str(" — |\n"),
            }
        }
        out.push('\n');
    }
    if !eff.unpaired.is_empty() {
        let _ = writeln!(
            out,
            "No baseline cell of the same repetition (and grid) for: {}.\n",
            eff.unpaired.join(", ")
        );
    }
    out.push_str("Plots: ");
    let mut envs: Vec<&str> = vec![];
    for g in &eff.groups {
        if !envs.contains(&g.env.as_str()) {
            envs.push(&g.env);
        }
    }
    let links: Vec<String> = envs
        .iter()
        .map(|e| format!("[{e}](plots/{e}_coverage_vs_real.png)"))
        .collect();
    out.push_str(&links.join(", "));
    out.push_str("\n\n");
    out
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
    fn quartiles_interpolate_like_numpy() {
        let q = quartiles(&[4.0, 1.0, 3.0, 2.0]).unwrap();
        assert_eq!((q.q1, q.median, q.q3, q.n), (1.75, 2.5, 3.25, 4));
        let q = quartiles(&[7.0]).unwrap();
        assert_eq!((q.q1, q.median, q.q3), (7.0, 7.0, 7.0));
        assert!(quartiles(&[]).is_none());
    }

    #[test]
    fn budgets_use_only_cells_that_spent_them() {
        // Three repetitions on a 10-cell grid: 60, 120 and 250 evaluations.
        let a = curve(10, 60, vec![1, 10, 40]);
        let b = curve(10, 120, vec![1, 5, 50, 100]);
        let c = curve(10, 250, vec![1, 2, 3, 60, 200]);
        let cs = [&a, &b, &c];
        let at50 = at_budget(&cs, 50);
        assert_eq!(at50.short, 0);
        // 3, 3 and 3 cells filled by evaluation 50 (b: fills 1, 5 and 50).
        assert_eq!(at50.stats.unwrap().median, 0.3);
        let at100 = at_budget(&cs, 100);
        assert_eq!(at100.short, 1, "a spent 60 < 100: no value, not extrapolated");
        let s = at100.stats.unwrap();
        assert_eq!((s.n, s.q1, s.median, s.q3), (2, 0.4, 0.4, 0.4));
        let at200 = at_budget(&cs, 200);
        assert_eq!((at200.short, at200.stats.unwrap().median), (2, 0.5));
        let at500 = at_budget(&cs, 500);
        assert_eq!((at500.short, at500.stats), (3, None));
    }

    #[test]
    fn a_cell_is_compared_with_the_fastest_baseline_and_shortfalls_are_bounds() {
        // MB-NS: 20 evaluations filling 4 cells.
        let mb = curve(100, 20, vec![1, 2, 8, 20]);
        let slow = curve(100, 1000, vec![1, 50, 100, 400, 900]);
        let fast = curve(100, 1000, vec![1, 3, 30, 200]);
        let (r, best) = cell_ratio(&mb, &[("slow", &slow), ("fast", &fast)]).unwrap();
        assert_eq!(
            (r.baseline_evaluations, r.lower_bound, best.as_str()),
            (200, false, "fast")
        );
        assert_eq!(r.ratio, 10.0);
        // Neither reaches 6 cells: the longest + 1, a lower bound.
        let mb6 = curve(100, 20, vec![1, 2, 3, 4, 5, 6]);
        let (r, _) = cell_ratio(&mb6, &[("slow", &slow), ("fast", &fast)]).unwrap();
        assert_eq!((r.baseline_evaluations, r.lower_bound), (1001, true));
        // A baseline on another grid is not comparable.
        let other = curve(125, 1000, vec![1]);
        assert!(cell_ratio(&mb, &[("o", &other)]).is_none());
    }

    #[test]
    fn the_median_ratio_is_a_bound_when_a_bound_reaches_it() {
        let r = |ratio: f64, lower_bound: bool| Ratio {
            baseline_evaluations: 0,
            lower_bound,
            ratio,
        };
        assert_eq!(
            median_ratio(&[r(3.0, false), r(1.0, false), r(2.0, false)]),
            Some((2.0, false))
        );
        // A bound above the median does not matter; one at or below it does.
        assert_eq!(
            median_ratio(&[r(3.0, true), r(1.0, false), r(2.0, false)]),
            Some((2.0, false))
        );
        assert_eq!(
            median_ratio(&[r(3.0, false), r(1.0, true), r(2.0, false)]),
            Some((2.0, true))
        );
        assert_eq!(
            median_ratio(&[r(4.0, false), r(1.0, false), r(2.0, false), r(3.0, true)]),
            Some((2.5, true))
        );
        assert_eq!(median_ratio(&[]), None);
    }
}
