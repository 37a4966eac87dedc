//! `mbns report DIR`: merges a sweep's cells into `results.csv`, `report.md` and PNG plots.
//!
//! - `results.csv`: tidy, one row per cell and horizon, sorted by cell index: `index, cell, env,
//!   init, episodes, repetition, <other swept keys>, seed, transitions, train_epochs,
//!   train_holdout_loss, horizon, mean, std, median, count`. No timings, so sharded and unsharded
//!   sweeps give the same bytes.
//! - `report.md`: per environment (and combination of other swept keys) the study's table, rows
//!   budget × horizon, columns initializers, `mean ± std` pooled over every value of every
//!   repetition (exact, from each cell's count, mean and std; for the full horizon, from the
//!   per-trajectory errors), then the full-horizon medians.
//! - `plots/`: per group, `*_descriptors.png` (training-data histograms per budget and descriptor
//!   dimension, one line per initializer, the study's Fig. 3), `*_actions.png`, `*_error_along.png` (mean
//!   prediction error along the trajectory, one panel per budget), and for full-loop sweeps
//!   `*_coverage.png` (real-archive coverage vs real evaluations) and `*_archives.png` (final
//!   archive descriptors).
//! - With full-loop or model-free cells, the efficiency part ([`efficiency`]): `efficiency.csv`,
//!   `ratios.csv`, its section of `report.md` and `plots/<env>_coverage_vs_real.png`.

pub mod efficiency;
mod efficiency_plot;

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::plots::{self, Panel, Series, Style};
use super::sweep::{CellResult, SweepInfo, read_result};
use crate::data::npz::write_atomic;
use crate::eval::Stats;
use crate::model::kernels::bf16::Bf16Path;
use crate::{Error, Result};

/// What `report` found and wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportOutcome {
    /// Cells with a result.
    pub cells: usize,
    /// Cells of the grid.
    pub expected: usize,
    /// Every file written.
    pub files: Vec<PathBuf>,
    /// What the caller should tell the user (also written into `report.md`).
    pub warnings: Vec<String>,
}

/// A warning when the model cells were trained on more than one bf16 kernel path.
///
/// The f32 paths (faer on AVX2 or AVX-512) give the same bits, so a grid split over unlike CPUs
/// in f32 is one grid. The bf16 paths (AMX tiles, or operands widened to f32 on other CPUs) sum
/// in different orders: a grid whose cells ran on both mixes two sets of numbers.
pub fn kernel_warning(cells: &[CellResult]) -> Option<String> {
    let mut bf16: BTreeMap<&str, usize> = BTreeMap::new();
    for path in cells.iter().filter_map(|c| Bf16Path::from_name(&c.kernel)) {
        *bf16.entry(path.name()).or_default() += 1;
    }
    if bf16.len() < 2 {
        return None;
    }
    let counts: Vec<String> = bf16
        .iter()
        .map(|(k, n)| format!("{k}: {n} cell{}", if *n == 1 { "" } else { "s" }))
        .collect();
    Some(format!(
        "the cells were trained on different bf16 kernel paths ({}); these sum in different \
         orders, so each cell's numbers depend on the CPU it ran on (run the grid on one kind of \
         CPU, or in f32, to compare cells bit for bit)",
        counts.join(", ")
    ))
}

/// Reads `DIR/sweep.json` and every `DIR/cells/*/result.json`, sorted by cell index.
pub fn load(dir: &Path) -> Result<(SweepInfo, Vec<CellResult>)> {
    let ip = dir.join("sweep.json");
    let text = std::fs::read_to_string(&ip).map_err(|e| Error::io(&ip, e))?;
    let info: SweepInfo = serde_json::from_str(&text).map_err(|e| Error::json(&ip, e))?;
    let mut cells = Vec::new();
    for (i, id) in info.cell_ids.iter().enumerate() {
        let p = dir.join("cells").join(id).join("result.json");
        // A missing result is a cell not run yet; one that exists must be this cell's, whole.
        if !p.exists() {
            continue;
        }
        let Some(mut r) = read_result(&p) else {
            return Err(Error::bad_file(
                &p,
                "unreadable or truncated result (rerun the sweep to redo the cell)",
            ));
        };
        if r.id != *id {
            return Err(Error::bad_file(
                &p,
                format!(
                    "holds the result of cell '{}', not of '{id}' (a copied file?)",
                    r.id
                ),
            ));
        }
        r.index = i;
        if r.real_curve.is_none() && r.full_loop.is_some() {
            // A result from before curves were stored: from the run's own evaluations.
            r.real_curve = curve_of_run(&dir.join("cells").join(id).join("run"));
        }
        cells.push(r);
    }
    Ok((info, cells))
}

/// The real coverage curve of a run folder, from its `config.toml` (for the grid) and
/// `evaluated.npz`; `None` if either is missing or unreadable.
fn curve_of_run(run: &Path) -> Option<crate::eval::coverage::CoverageCurve> {
    let text = std::fs::read_to_string(run.join("config.toml")).ok()?;
    let cfg = super::RunConfig::from_toml(&text).ok()?.check().ok()?;
    let env = crate::env::make(&cfg.cfg.env.name).ok()?;
    super::sweep::real_curve(run, env.as_ref(), cfg.eval_cells).ok()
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

/// The tidy table: one row per cell and horizon.
///
/// With `sweep.methods` other than the default, a `method` column follows `cell`; model-free
/// cells have no prediction errors, so no rows (their coverage is in `efficiency.csv`).
pub fn results_csv(info: &SweepInfo, cells: &[CellResult]) -> String {
    let with_method = has_methods(info);
    let mut out = String::from(if with_method {
        "index,cell,method,env,init,episodes,repetition"
    } else {
        "index,cell,env,init,episodes,repetition"
    });
    for k in &info.extra_keys {
        out.push(',');
        out.push_str(&csv_field(k));
    }
    out.push_str(",seed,transitions,train_epochs,train_holdout_loss,horizon,mean,std,median,count\n");
    for c in cells {
        let extras: BTreeMap<&str, &str> = c.extras.iter().map(|(k, v)| (k.as_str(), v.as_str())).collect();
        for h in &c.horizons {
            let _ = write!(out, "{},{}", c.index, csv_field(&c.id));
            if with_method {
                let _ = write!(out, ",{}", csv_field(&c.method));
            }
            let _ = write!(
                out,
                ",{},{},{},{}",
                csv_field(&c.env),
                csv_field(&c.init),
                c.episodes,
                c.repetition
            );
            for k in &info.extra_keys {
                out.push(',');
                out.push_str(&csv_field(extras.get(k.as_str()).copied().unwrap_or("")));
            }
            let _ = writeln!(
                out,
                ",{},{},{},{},{},{},{},{},{}",
                c.seed,
                c.transitions,
                c.train_epochs,
                num(c.train_holdout_loss),
                csv_field(&h.horizon),
                num(h.mean),
                num(h.std),
                num(h.median),
                h.count
            );
        }
    }
    out
}

/// Mean and std of the union of samples given by (count, mean, std) each (population std).
pub fn pooled(parts: &[(usize, f64, f64)]) -> (f64, f64) {
    let n: usize = parts.iter().map(|p| p.0).sum();
    if n == 0 {
        return (f64::NAN, f64::NAN);
    }
    let nf = n as f64;
    let mean = parts.iter().map(|&(c, m, _)| c as f64 * m).sum::<f64>() / nf;
    let ex2 = parts
        .iter()
        .map(|&(c, m, s)| c as f64 * (s * s + m * m))
        .sum::<f64>()
        / nf;
    (mean, (ex2 - mean * mean).max(0.0).sqrt())
}

fn fmt_pm(m: f64, s: f64) -> String {
    if !m.is_finite() {
        return "—".into();
    }
    format!("{} ± {}", sig(m), sig(s))
}

fn sig(x: f64) -> String {
    if !x.is_finite() {
        return "NaN".into();
    }
    let a = x.abs();
    if a != 0.0 && !(1e-3..1e4).contains(&a) {
        format!("{x:.3e}")
    } else {
        format!("{x:.4}")
    }
}

/// A group of model cells sharing env, method entry and other swept values: (env, label) →
/// cells. The label names the method entry unless it is the plain `model`.
fn groups(cells: &[CellResult]) -> BTreeMap<(String, String), Vec<&CellResult>> {
    let mut g: BTreeMap<(String, String), Vec<&CellResult>> = BTreeMap::new();
    for c in cells.iter().filter(|c| c.model_based()) {
        let method = (c.method != "model").then(|| format!("method = {}", c.method));
        let label = method
            .into_iter()
            .chain(c.extras.iter().map(|(k, v)| format!("{k} = {v}")))
            .collect::<Vec<_>>()
            .join(", ");
        g.entry((c.env.clone(), label)).or_default().push(c);
    }
    g
}

fn file_stem(env: &str, label: &str) -> String {
    let mut s = String::from(env);
    if !label.is_empty() {
        s.push('_');
        for ch in label.chars() {
            if ch.is_ascii_alphanumeric() || ch == '-' || ch == '.' {
                s.push(ch);
            } else if !s.ends_with('_') {
                s.push('_');
            }
        }
    }
    s.trim_end_matches('_').to_string()
}

/// A markdown table, one row per budget and one column per initializer, after a title line.
fn budget_table(
    out: &mut String,
    title: &str,
    inits: &[&String],
    budgets: &[usize],
    cell: impl Fn(&str, usize) -> String,
) {
    let _ = write!(out, "\n{title}:\n\n| budget |");
    for i in inits {
        let _ = write!(out, " {i} |");
    }
    out.push_str("\n|---:|");
    out.push_str(&"---|".repeat(inits.len()));
    out.push('\n');
    for &b in budgets {
        let _ = write!(out, "| {b} |");
        for i in inits {
            let _ = write!(out, " {} |", cell(i, b));
        }
        out.push('\n');
    }
}

/// Full-horizon errors pooled over cells.
fn full_values(cs: &[&CellResult]) -> Vec<f64> {
    cs.iter()
        .flat_map(|c| c.full_per_trajectory.iter().copied())
        .collect()
}

/// `report.md`.
pub fn report_md(info: &SweepInfo, cells: &[CellResult]) -> String {
    let mut out = String::from("# Sweep report\n\n");
    let _ = writeln!(
        out,
        "{} of {} cells finished. Environments {};{} initializers {}; budgets {:?} episodes; {} repetitions{}{}.\n",
        cells.len(),
        info.cells,
        info.envs.join(", "),
        if has_methods(info) {
            format!(
                " methods {};",
                info.methods
                    .iter()
                    .map(|m| m.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        } else {
            String::new()
        },
        info.inits.join(", "),
        info.episodes,
        info.repetitions,
        if info.extra_keys.is_empty() {
            String::new()
        } else {
            format!("; also swept: {}", info.extra_keys.join(", "))
        },
        if info.full_loop {
            "; full MB-NS loop per cell"
        } else {
            ""
        }
    );
    if !cells.iter().any(|c| c.model_based()) {
        return out;
    }
    out.push_str(
        "Prediction errors of the model trained on each initializer's data, on the shared test \
         trajectories: n-step errors are mean ± std of the absolute per-dimension error pooled over \
         dimensions, start times, trajectories and repetitions; `full` is the Euclidean error after \
         the whole trajectory, mean ± std over trajectories and repetitions. `n` is the number of \
         repetitions finished.\n\n",
    );
    for ((env, label), cs) in groups(cells) {
        let _ = writeln!(out, "## {env}{}\n", label_suffix(&label));
        let inits = inits_present(&info.inits, &cs);
        let horizons: Vec<String> = cs
            .first()
            .map(|c| c.horizons.iter().map(|h| h.horizon.clone()).collect())
            .unwrap_or_default();
        let _ = write!(out, "| budget | horizon |");
        for i in &inits {
            let _ = write!(out, " {i} |");
        }
        out.push_str("\n|---:|---:|");
        out.push_str(&"---|".repeat(inits.len()));
        out.push('\n');
        let sel = |i: &str, b: usize| -> Vec<&CellResult> {
            cs.iter()
                .copied()
                .filter(|c| c.init == i && c.episodes == b)
                .collect()
        };
        for &b in &info.episodes {
            for h in &horizons {
                let _ = write!(out, "| {b} | {h} |");
                for i in &inits {
                    let s = sel(i, b);
                    let txt = if s.is_empty() {
                        "—".to_string()
                    } else if h == "full" {
                        let st = Stats::of(&full_values(&s));
                        format!("{} (n={})", fmt_pm(st.mean, st.std), s.len())
                    } else {
                        let parts: Vec<(usize, f64, f64)> = s
                            .iter()
                            .filter_map(|c| c.horizons.iter().find(|x| &x.horizon == h))
                            .map(|x| (x.count, x.mean, x.std))
                            .collect();
                        let (m, sd) = pooled(&parts);
                        format!("{} (n={})", fmt_pm(m, sd), s.len())
                    };
                    let _ = write!(out, " {txt} |");
                }
                out.push('\n');
            }
        }
        budget_table(
            &mut out,
            "Median full-horizon error over trajectories and repetitions",
            &inits,
            &info.episodes,
            |i, b| {
                let s = sel(i, b);
                if s.is_empty() {
                    "—".into()
                } else {
                    sig(Stats::of(&full_values(&s)).median)
                }
            },
        );
        if info.full_loop {
            type Pick = fn(&super::sweep::LoopResult) -> Option<f64>;
            let tables: [(&str, Pick); 3] = [
                ("Final real-archive coverage", |l| l.coverage.last().copied()),
                (
                    "Final model-vs-real descriptor error of the transferred individuals (median)",
                    |l| l.bd_error_median.last().copied(),
                ),
                (
                    "Final model-vs-real descriptor error on the fixed test set (median)",
                    |l| l.test_bd_error_median.last().copied(),
                ),
            ];
            for (title, pick) in tables {
                let finite = |c: &&CellResult| c.full_loop.as_ref().and_then(pick).filter(|x| x.is_finite());
                if !cs.iter().any(|c| finite(c).is_some()) {
                    continue;
                }
                budget_table(
                    &mut out,
                    &format!("{title} (mean over repetitions)"),
                    &inits,
                    &info.episodes,
                    |i, b| {
                        let v: Vec<f64> = sel(i, b).iter().filter_map(&finite).collect();
                        let st = Stats::of(&v);
                        fmt_pm(st.mean, st.std)
                    },
                );
            }
        }
        let stem = file_stem(&env, &label);
        out.push_str("\nPlots: ");
        let mut names = vec!["descriptors", "actions", "error_along"];
        if info.full_loop {
            names.extend(["coverage", "archives"]);
        }
        let links: Vec<String> = names
            .iter()
            .map(|n| format!("[{n}](plots/{stem}_{n}.png)"))
            .collect();
        out.push_str(&links.join(", "));
        out.push_str("\n\n");
    }
    out
}

fn init_color(info: &SweepInfo, init: &str) -> usize {
    info.inits.iter().position(|i| i == init).unwrap_or(0)
}

/// Draws every plot of the report into `dir/plots/`; returns the files.
pub fn plots(dir: &Path, info: &SweepInfo, cells: &[CellResult]) -> Result<Vec<PathBuf>> {
    let pd = dir.join("plots");
    std::fs::create_dir_all(&pd).map_err(|e| Error::io(&pd, e))?;
    let mut files = vec![];
    for ((env, label), cs) in groups(cells) {
        let stem = file_stem(&env, &label);
        let suffix = label_suffix(&label);
        let inits = inits_present(&info.inits, &cs);
        let of = |i: &str| -> Vec<&CellResult> { cs.iter().copied().filter(|c| c.init == i).collect() };

        // Training data on each descriptor dimension: one row of panels per budget, summed over
        // repetitions.
        let first = cs[0];
        let Some(fh) = first.hist.as_ref() else {
            continue;
        };
        let d = fh.bd.len();
        let axes = ["x", "y", "z"];
        let mut panels = vec![];
        for &b in &info.episodes {
            if !cs.iter().any(|c| c.episodes == b) {
                continue;
            }
            for k in 0..d {
                let [lo, hi] = fh.bd_bounds[k];
                let series = inits
                    .iter()
                    .map(|i| {
                        let mut counts = vec![0.0; fh.bins];
                        for h in of(i)
                            .iter()
                            .filter(|c| c.episodes == b)
                            .filter_map(|c| c.hist.as_ref())
                        {
                            for (j, v) in h.bd[k].iter().enumerate() {
                                if j < counts.len() {
                                    counts[j] += *v as f64;
                                }
                            }
                        }
                        Series {
                            name: i.to_string(),
                            color: init_color(info, i),
                            points: plots::density(&counts, lo, hi),
                        }
                    })
                    .collect();
                panels.push(Panel {
                    title: format!("{b} episodes: descriptor {}", axes.get(k).copied().unwrap_or("?")),
                    x_label: "descriptor value".into(),
                    y_label: "density".into(),
                    series,
                    x_range: Some([lo, hi]),
                    y_range: None,
                });
            }
        }
        let p = pd.join(format!("{stem}_descriptors.png"));
        plots::draw(
            &p,
            &format!("{env}{suffix}: training data in descriptor space"),
            &panels,
            Style::Lines,
            d,
        )?;
        files.push(p);

        // Actions.
        let series = inits
            .iter()
            .map(|i| {
                let mut counts = vec![0.0; fh.bins];
                for h in of(i).iter().filter_map(|c| c.hist.as_ref()) {
                    for (j, v) in h.actions.iter().enumerate() {
                        if j < counts.len() {
                            counts[j] += *v as f64;
                        }
                    }
                }
                Series {
                    name: i.to_string(),
                    color: init_color(info, i),
                    points: plots::density(&counts, -1.0, 1.0),
                }
            })
            .collect();
        let panel = Panel {
            title: "every action component".into(),
            x_label: "action".into(),
            y_label: "density".into(),
            series,
            x_range: Some([-1.0, 1.0]),
            y_range: None,
        };
        let p = pd.join(format!("{stem}_actions.png"));
        plots::draw(
            &p,
            &format!("{env}{suffix}: actions of the training data"),
            &[panel],
            Style::Lines,
            1,
        )?;
        files.push(p);

        // Error along the trajectory, one panel per budget.
        let mut panels = vec![];
        for &b in &info.episodes {
            let series: Vec<Series> = inits
                .iter()
                .filter_map(|i| {
                    let rows: Vec<&Vec<f64>> = of(i)
                        .into_iter()
                        .filter(|c| c.episodes == b)
                        .map(|c| &c.along)
                        .collect();
                    let t = rows.iter().map(|r| r.len()).max()?;
                    let points = (0..t)
                        .map(|k| {
                            let v: Vec<f64> = rows.iter().filter_map(|r| r.get(k).copied()).collect();
                            (k as f64, v.iter().sum::<f64>() / v.len().max(1) as f64)
                        })
                        .collect();
                    Some(Series {
                        name: i.to_string(),
                        color: init_color(info, i),
                        points,
                    })
                })
                .collect();
            if !series.is_empty() {
                panels.push(Panel {
                    title: format!("{b} episodes"),
                    x_label: "step".into(),
                    y_label: "mean error |ŝ_t − s_t|".into(),
                    series,
                    x_range: None,
                    y_range: None,
                });
            }
        }
        let p = pd.join(format!("{stem}_error_along.png"));
        plots::draw(
            &p,
            &format!("{env}{suffix}: prediction error along the trajectory"),
            &panels,
            Style::LogLines,
            2,
        )?;
        files.push(p);

        if info.full_loop {
            let mut series = vec![];
            let mut scatter = vec![];
            for i in &inits {
                for (n, c) in of(i).iter().enumerate() {
                    let Some(l) = &c.full_loop else { continue };
                    series.push(Series {
                        name: if n == 0 { i.to_string() } else { String::new() },
                        color: init_color(info, i),
                        points: l
                            .real_evaluations
                            .iter()
                            .zip(&l.coverage)
                            .map(|(&e, &v)| (e as f64, v))
                            .collect(),
                    });
                }
                let pts: Vec<(f64, f64)> = of(i)
                    .iter()
                    .filter_map(|c| c.full_loop.as_ref())
                    .flat_map(|l| {
                        l.archive_bd
                            .chunks_exact(l.bd_dim.max(1))
                            .map(|r| (r[0], r.get(1).copied().unwrap_or(0.0)))
                            .collect::<Vec<_>>()
                    })
                    .collect();
                scatter.push(Panel {
                    title: i.to_string(),
                    x_label: "descriptor x".into(),
                    y_label: "descriptor y".into(),
                    series: vec![Series {
                        name: String::new(),
                        color: init_color(info, i),
                        points: pts,
                    }],
                    x_range: Some(fh.bd_bounds[0]),
                    y_range: fh.bd_bounds.get(1).copied(),
                });
            }
            let p = pd.join(format!("{stem}_coverage.png"));
            let panel = Panel {
                title: "every cell".into(),
                x_label: "real evaluations".into(),
                y_label: "real-archive coverage".into(),
                series,
                x_range: None,
                y_range: None,
            };
            plots::draw(
                &p,
                &format!("{env}{suffix}: coverage of the real archive"),
                &[panel],
                Style::Lines,
                1,
            )?;
            files.push(p);
            let p = pd.join(format!("{stem}_archives.png"));
            plots::draw(
                &p,
                &format!("{env}{suffix}: final real archives"),
                &scatter,
                Style::Scatter,
                3,
            )?;
            files.push(p);
        }
    }
    Ok(files)
}

/// Writes `results.csv`, `report.md` and the plots for the sweep in `dir`.
///
/// Nothing is half-made on failure: every file is first written into a temporary folder in
/// `dir`, and renamed into place only once all of them (plots included) exist; the targets are
/// checked before the first rename.
pub fn report(dir: &Path, with_plots: bool) -> Result<ReportOutcome> {
    let (info, cells) = load(dir)?;
    if cells.is_empty() {
        return Err(Error::bad_file(dir, "no finished cells (cells/*/result.json)"));
    }
    let eff = efficiency::efficiency(&info, &cells);
    let warnings: Vec<String> = kernel_warning(&cells).into_iter().collect();
    let mut md = report_md(&info, &cells);
    for w in &warnings {
        // After the first paragraph (the grid's description), before the tables.
        let at = md.find("\n\n").map_or(md.len(), |i| i + 2);
        md.insert_str(at, &format!("> **Warning:** {w}.\n\n"));
    }
    let stage = tempfile::Builder::new()
        .prefix(".report-")
        .tempdir_in(dir)
        .map_err(|e| Error::io(dir, e))?;
    let sd = stage.path();
    let mut texts = vec![
        ("results.csv", results_csv(&info, &cells)),
        ("report.md", md + &efficiency::efficiency_md(&info, &eff)),
    ];
    if !eff.is_empty() {
        texts.push(("efficiency.csv", efficiency::efficiency_csv(&info, &eff)));
        if eff.ratios.iter().any(|r| !r.is_empty()) {
            texts.push(("ratios.csv", efficiency::ratios_csv(&info, &eff)));
        }
    }
    let mut staged: Vec<PathBuf> = vec![];
    for (name, text) in &texts {
        let p = sd.join(name);
        write_atomic(&p, |w| std::io::Write::write_all(w, text.as_bytes()))?;
        staged.push(PathBuf::from(name));
    }
    if with_plots {
        for f in plots(sd, &info, &cells)? {
            staged.push(PathBuf::from("plots").join(f.file_name().unwrap_or_default()));
        }
        if !eff.is_empty() {
            let pd = sd.join("plots");
            std::fs::create_dir_all(&pd).map_err(|e| Error::io(&pd, e))?;
            for f in efficiency::plots(&pd, &eff)? {
                staged.push(PathBuf::from("plots").join(f.file_name().unwrap_or_default()));
            }
        }
    }
    // Every target must be replaceable before the first is replaced.
    if with_plots {
        let pd = dir.join("plots");
        std::fs::create_dir_all(&pd).map_err(|e| Error::io(&pd, e))?;
    }
    for rel in &staged {
        crate::data::npz::check_output(&dir.join(rel))?;
    }
    let mut files = vec![];
    for rel in &staged {
        let to = dir.join(rel);
        std::fs::rename(sd.join(rel), &to).map_err(|e| Error::io(&to, e))?;
        files.push(to);
    }
    Ok(ReportOutcome {
        cells: cells.len(),
        expected: info.cells,
        files,
        warnings,
    })
}

/// Whether the sweep lists `methods` other than the default `["model"]`.
fn has_methods(info: &SweepInfo) -> bool {
    !(info.methods.len() == 1 && info.methods[0].name == "model" && info.methods[0].model_based())
}

/// The sweep's initializers that have cells in `cs`, in the sweep's order.
fn inits_present<'a>(inits: &'a [String], cs: &[&CellResult]) -> Vec<&'a String> {
    inits
        .iter()
        .filter(|i| cs.iter().any(|c| &c.init == *i))
        .collect()
}

/// ` (label)` for a group of other swept keys, empty when there are none.
fn label_suffix(label: &str) -> String {
    if label.is_empty() {
        String::new()
    } else {
        format!(" ({label})")
    }
}
