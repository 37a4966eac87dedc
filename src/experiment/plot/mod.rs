//! `mbns plot DIR`: PNG figures of one run folder (`mbns run`) or NS folder (`mbns ns`, the
//! example archives), so a search can be looked at.
//!
//! A folder is read into a typed [`PlotInput`] first; every figure draws from that, and every
//! input (the compared folders included) is read and checked before anything is written. The
//! figures, written into `DIR/plots/` unless told otherwise:
//!
//! - `coverage.png`: coverage of the descriptor grid (`eval.coverage_cells`) against real
//!   evaluations, with the `--compare` folders on the same axes ([`coverage`]);
//! - `descriptor_map.png`: every evaluated descriptor coloured by iteration (generation for NS)
//!   on the environment's layout, the coverage grid faint behind ([`descriptor_map`]);
//! - `imagination_gap.png` (runs): predicted → real descriptor of every transferred individual,
//!   coloured by ensemble disagreement, and the median error per iteration ([`gap`]);
//! - `learning.png` (runs): holdout loss per epoch of each training and the prediction errors
//!   per iteration, transferred and fixed test set ([`learning`]);
//! - `behaviour.png`: a few archive members spread over descriptor space, drawn along their
//!   trajectories ([`behaviour`]).
//!
//! A folder of `mbns ns --model` holds the model's predictions, not real evaluations, and every
//! figure of it says so. What a folder lacks (older runs record neither the transferred
//! individuals' predictions nor per-epoch losses) is left out or replaced by what it has, and the
//! figure's title says which.

pub mod behaviour;
pub mod coverage;
pub mod descriptor_map;
mod draw;
pub mod gap;
pub mod learning;

use std::path::{Path, PathBuf};

use crate::data::npz::Npz;
use crate::env::{Env, Layout};
use crate::{Error, Result};

/// What wrote a folder.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// `mbns run`: the model-based loop; descriptors are real evaluations.
    Run,
    /// `mbns ns`; `model` when the search ran on a learned model (its descriptors are predictions).
    Ns { model: bool },
}

/// Descriptors evaluated by a search, in evaluation order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Evaluations {
    /// `(n, bd_dim)` row-major.
    pub bd: Vec<f64>,
    /// The iteration of each row (runs; −1 for the initializer's episodes) or the generation (NS).
    pub iteration: Vec<i64>,
}

/// The transferred individuals of a run: what the model predicted and what the real system gave.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Transfers {
    pub iteration: Vec<i64>,
    /// `(n, bd_dim)`: the descriptor the model predicted.
    pub predicted: Vec<f64>,
    /// `(n, bd_dim)`: the descriptor of the real rollout.
    pub real: Vec<f64>,
    /// Mean ensemble disagreement along each individual's model trajectory.
    pub disagreement: Vec<f64>,
}

/// One training of a run's model: holdout loss after each epoch.
#[derive(Debug, Clone, PartialEq)]
pub struct Training {
    /// The iteration whose search used the model (0: the bootstrap model).
    pub iteration: usize,
    pub holdout_loss: Vec<f64>,
}

/// The per-iteration figures of a run's `metrics.jsonl` that plots use (NaN where `null`).
#[derive(Debug, Clone, PartialEq)]
pub struct IterationRecord {
    pub iteration: usize,
    pub real_evaluations: usize,
    /// Descriptor error of the transferred individuals: (q1, median, q3).
    pub bd_error: [f64; 3],
    /// Descriptor error on the fixed test set: (q1, median, q3).
    pub test_bd_error: [f64; 3],
    /// Median prediction error per horizon (`"1"`, `"20"`, `"full"`, ...), transferred.
    pub prediction_errors: Vec<(String, f64)>,
    /// The same on the fixed test set (empty without one).
    pub test_prediction_errors: Vec<(String, f64)>,
    pub train_epochs: usize,
    pub train_holdout_loss: f64,
}

/// Trajectories of archive members: states in the rollout layout.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Members {
    pub n: usize,
    /// States per trajectory (horizon + 1).
    pub steps: usize,
    pub obs_dim: usize,
    /// `(n, steps, obs_dim)`.
    pub states: Vec<f64>,
    /// Steps taken by each trajectory (its states are `0..=length`).
    pub lengths: Vec<usize>,
    /// `(n, bd_dim)`.
    pub bd: Vec<f64>,
}

impl Members {
    /// The states `0..=length` of member `i`, `obs_dim` values each.
    pub fn states_of(&self, i: usize) -> &[f64] {
        let o = self.obs_dim;
        let start = i * self.steps * o;
        let len = (self.lengths[i] + 1).min(self.steps);
        &self.states[start..start + len * o]
    }
}

/// Everything the figures draw from one folder.
pub struct PlotInput {
    pub dir: PathBuf,
    /// A short name for legends (the folder's name).
    pub label: String,
    pub source: Source,
    /// The environment's name as given to the run (e.g. `redundant_arm:7`).
    pub env_name: String,
    pub env: Box<dyn Env>,
    pub layout: Layout,
    /// Coverage grid cells per descriptor dimension.
    pub cells: usize,
    /// Every evaluated descriptor (for runs: every real episode, the initial data included).
    pub evaluations: Evaluations,
    /// How the evaluations were obtained, when not from `evaluated.npz` (shown in titles).
    pub evaluations_note: Option<String>,
    /// Per-iteration metrics (runs; empty for NS).
    pub iterations: Vec<IterationRecord>,
    /// Transferred individuals (runs that record them).
    pub transfers: Option<Transfers>,
    /// Per-epoch holdout losses (runs that record them; empty otherwise).
    pub training: Vec<Training>,
    /// The archive's trajectories (for runs: the real trajectories of the transferred ones).
    pub members: Members,
}

impl std::fmt::Debug for PlotInput {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PlotInput")
            .field("dir", &self.dir)
            .field("source", &self.source)
            .field("env_name", &self.env_name)
            .field("cells", &self.cells)
            .field("evaluations", &self.evaluations.iteration.len())
            .finish_non_exhaustive()
    }
}

impl PlotInput {
    /// Length of a descriptor.
    pub fn bd_dim(&self) -> usize {
        self.env.bd_dim()
    }

    /// Whether the descriptors are the model's predictions (`mbns ns --model`).
    pub fn predicted(&self) -> bool {
        self.source == Source::Ns { model: true }
    }

    /// What the descriptors are, for titles: "real evaluations" or "model predictions".
    pub fn what(&self) -> &'static str {
        if self.predicted() {
            "model predictions, not real evaluations"
        } else {
            "real evaluations"
        }
    }

    /// The label for legends, with "(model)" for predictions.
    pub fn legend(&self) -> String {
        match self.source {
            Source::Run => format!("{} (MB-NS run)", self.label),
            Source::Ns { model: false } => format!("{} (NS, real)", self.label),
            Source::Ns { model: true } => format!("{} (NS on model: predicted)", self.label),
        }
    }

    /// Coverage after each iteration (generation): `(evaluations so far, covered fraction)`,
    /// starting after the initial data (runs) or the first generation (NS).
    pub fn coverage_curve(&self, cells: usize) -> Vec<(f64, f64)> {
        let d = self.bd_dim();
        let mut grid = crate::ns::CoverageGrid::new(self.env.bd_bounds(), cells.max(1));
        let ev = &self.evaluations;
        let mut out = vec![];
        let mut i = 0;
        while i < ev.iteration.len() {
            let it = ev.iteration[i];
            let mut j = i;
            while j < ev.iteration.len() && ev.iteration[j] == it {
                j += 1;
            }
            grid.insert(&ev.bd[i * d..j * d]);
            out.push((j as f64, grid.coverage()));
            i = j;
        }
        out
    }
}

/// The default number of coverage cells per dimension (`eval.coverage_cells` unset): 10 for the
/// 2-D arms, 5 for 3-D ball in cup.
pub fn default_cells(bd_dim: usize) -> usize {
    if bd_dim <= 2 { 10 } else { 5 }
}

fn bad(dir: &Path, msg: impl Into<String>) -> Error {
    Error::bad_file(dir, msg)
}

fn read_toml(path: &Path) -> Result<toml::Table> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    text.parse::<toml::Table>()
        .map_err(|e| Error::bad_file(path, format!("not valid TOML: {}", e.message())))
}

fn f64_field(v: &serde_json::Value, key: &str) -> f64 {
    v.get(key).and_then(serde_json::Value::as_f64).unwrap_or(f64::NAN)
}

fn usize_field(v: &serde_json::Value, key: &str) -> usize {
    v.get(key).and_then(serde_json::Value::as_u64).unwrap_or(0) as usize
}

fn horizons(v: &serde_json::Value, key: &str) -> Vec<(String, f64)> {
    v.get(key)
        .and_then(serde_json::Value::as_array)
        .map(|a| {
            a.iter()
                .filter_map(|h| Some((h.get("horizon")?.as_str()?.to_string(), f64_field(h, "median"))))
                .collect()
        })
        .unwrap_or_default()
}

fn read_metrics(path: &Path) -> Result<Vec<IterationRecord>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .enumerate()
        .map(|(i, l)| {
            let v: serde_json::Value =
                serde_json::from_str(l).map_err(|e| Error::bad_file(path, format!("line {}: {e}", i + 1)))?;
            if v.get("iteration").and_then(serde_json::Value::as_u64).is_none() {
                return Err(Error::bad_file(path, format!("line {}: no 'iteration'", i + 1)));
            }
            let q = |p: &str| {
                [
                    f64_field(&v, &format!("{p}_q1")),
                    f64_field(&v, &format!("{p}_median")),
                    f64_field(&v, &format!("{p}_q3")),
                ]
            };
            Ok(IterationRecord {
                iteration: usize_field(&v, "iteration"),
                real_evaluations: usize_field(&v, "real_evaluations"),
                bd_error: q("bd_error"),
                test_bd_error: q("test_bd_error"),
                prediction_errors: horizons(&v, "prediction_errors"),
                test_prediction_errors: horizons(&v, "test_prediction_errors"),
                train_epochs: usize_field(&v, "train_epochs"),
                train_holdout_loss: f64_field(&v, "train_holdout_loss"),
            })
        })
        .collect()
}

/// `(n, d)` floats of `name`, checked against `d`.
fn rows(f: &Npz, path: &Path, name: &str, d: usize) -> Result<(usize, Vec<f64>)> {
    let (s, v) = f.floats(name)?;
    if s.len() != 2 || s[1] != d {
        return Err(Error::bad_file(
            path,
            format!("array '{name}' has shape {s:?}, expected (n, {d})"),
        ));
    }
    Ok((s[0], v))
}

fn ints_n(f: &Npz, path: &Path, name: &str, n: usize) -> Result<Vec<i64>> {
    let (s, v) = f.ints(name)?;
    if s != [n] {
        return Err(Error::bad_file(
            path,
            format!("array '{name}' has shape {s:?}, expected ({n},)"),
        ));
    }
    Ok(v)
}

fn read_members(path: &Path, env: &dyn Env) -> Result<(Members, Vec<i64>)> {
    let f = Npz::read(path)?;
    let d = env.bd_dim();
    let (n, bd) = rows(&f, path, "bd", d)?;
    let (s, states) = f.floats("states")?;
    if s.len() != 3 || s[0] != n || s[2] != env.obs_dim() || s[1] == 0 {
        return Err(Error::bad_file(
            path,
            format!(
                "array 'states' has shape {s:?}, expected ({n}, steps, {}) for {}",
                env.obs_dim(),
                env.name()
            ),
        ));
    }
    let lengths = ints_n(&f, path, "lengths", n)?
        .into_iter()
        .map(|l| usize::try_from(l).unwrap_or(0).min(s[1] - 1))
        .collect();
    let tag = if f.has("iteration") {
        ints_n(&f, path, "iteration", n)?
    } else if f.has("generation") {
        ints_n(&f, path, "generation", n)?
    } else {
        vec![0; n]
    };
    Ok((
        Members {
            n,
            steps: s[1],
            obs_dim: s[2],
            states,
            lengths,
            bd,
        },
        tag,
    ))
}

/// Descriptors of the episodes in a run's `data.npz` (from each episode's last state), for runs
/// written before `evaluated.npz`.
fn episodes_from_data(path: &Path, env: &dyn Env) -> Result<Vec<f64>> {
    let t = crate::data::read_transitions(path)?;
    if t.obs_dim != env.obs_dim() {
        return Err(Error::bad_file(
            path,
            format!(
                "{} observations per row, {} has {}",
                t.obs_dim,
                env.name(),
                env.obs_dim()
            ),
        ));
    }
    let (o, d) = (t.obs_dim, env.bd_dim());
    let mut bd = vec![0.0; t.lengths.len() * d];
    let mut end = 0usize;
    for (e, &len) in t.lengths.iter().enumerate() {
        end += len as usize;
        if len == 0 || end > t.len() {
            return Err(Error::bad_file(
                path,
                "episode lengths do not match the transitions",
            ));
        }
        env.descriptor(&t.next_obs[(end - 1) * o..end * o], &mut bd[e * d..(e + 1) * d]);
    }
    Ok(bd)
}

fn env_of(dir: &Path, name: &str) -> Result<(Box<dyn Env>, Layout)> {
    let env = crate::env::make(name).map_err(|e| bad(dir, e.to_string()))?;
    let layout = env
        .layout()
        .ok_or_else(|| bad(dir, format!("no layout to draw environment '{name}'")))?;
    Ok((env, layout))
}

fn label_of(dir: &Path) -> String {
    let canon = dir.canonicalize().unwrap_or_else(|_| dir.to_path_buf());
    canon
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| dir.display().to_string())
}

fn load_run(dir: &Path) -> Result<PlotInput> {
    let cfg = read_toml(&dir.join("config.toml"))?;
    let env_name = cfg
        .get("env")
        .and_then(|e| e.get("name"))
        .and_then(toml::Value::as_str)
        .ok_or_else(|| bad(&dir.join("config.toml"), "no [env] name"))?
        .to_string();
    let (env, layout) = env_of(dir, &env_name)?;
    let d = env.bd_dim();
    let cells = cfg
        .get("eval")
        .and_then(|e| e.get("coverage_cells"))
        .and_then(toml::Value::as_integer)
        .and_then(|c| usize::try_from(c).ok())
        .filter(|&c| c > 0)
        .unwrap_or_else(|| default_cells(d));
    let iterations = read_metrics(&dir.join("metrics.jsonl"))?;
    let ap = dir.join("archive.npz");
    let (members, member_iter) = read_members(&ap, env.as_ref())?;

    let ep = dir.join("evaluated.npz");
    let (evaluations, evaluations_note) = if ep.exists() {
        let f = Npz::read(&ep)?;
        let (n, bd) = rows(&f, &ep, "bd", d)?;
        let iteration = ints_n(&f, &ep, "iteration", n)?;
        (Evaluations { bd, iteration }, None)
    } else {
        // Older runs: the real episodes are in data.npz (initial data first, then each
        // transfer in order), their iterations in archive.npz.
        let mut bd = episodes_from_data(&dir.join("data.npz"), env.as_ref())?;
        let n_ep = bd.len() / d;
        let mut iteration = vec![-1; n_ep.saturating_sub(members.n)];
        iteration.extend(member_iter.iter().copied().take(n_ep - iteration.len()));
        bd.truncate(iteration.len() * d);
        (
            Evaluations { bd, iteration },
            Some("no evaluated.npz: real episodes from data.npz".to_string()),
        )
    };

    let tp = dir.join("transfers.npz");
    let transfers = if tp.exists() {
        let f = Npz::read(&tp)?;
        let (n, predicted) = rows(&f, &tp, "predicted_bd", d)?;
        let (m, real) = rows(&f, &tp, "bd", d)?;
        let iteration = ints_n(&f, &tp, "iteration", n)?;
        let (ds, disagreement) = f.floats("disagreement")?;
        if m != n || ds != [n] {
            return Err(bad(&tp, "arrays of different lengths"));
        }
        Some(Transfers {
            iteration,
            predicted,
            real,
            disagreement,
        })
    } else {
        None
    };

    let lp = dir.join("training.jsonl");
    let training = if lp.exists() {
        let text = std::fs::read_to_string(&lp).map_err(|e| Error::io(&lp, e))?;
        text.lines()
            .filter(|l| !l.trim().is_empty())
            .map(|l| {
                let v: serde_json::Value =
                    serde_json::from_str(l).map_err(|e| Error::bad_file(&lp, e.to_string()))?;
                let holdout_loss = v
                    .get("holdout_loss")
                    .and_then(serde_json::Value::as_array)
                    .ok_or_else(|| bad(&lp, "a line without 'holdout_loss'"))?
                    .iter()
                    .map(|x| x.as_f64().unwrap_or(f64::NAN))
                    .collect();
                Ok(Training {
                    iteration: usize_field(&v, "iteration"),
                    holdout_loss,
                })
            })
            .collect::<Result<Vec<_>>>()?
    } else {
        vec![]
    };

    Ok(PlotInput {
        dir: dir.to_path_buf(),
        label: label_of(dir),
        source: Source::Run,
        env_name,
        env,
        layout,
        cells,
        evaluations,
        evaluations_note,
        iterations,
        transfers,
        training,
        members,
    })
}

fn load_ns(dir: &Path) -> Result<PlotInput> {
    let cp = dir.join("config.toml");
    let text = std::fs::read_to_string(&cp).map_err(|e| Error::io(&cp, e))?;
    // `# mbns ns: seed = S, evaluator = env:NAME` (or `model:NAME`).
    let evaluator = text
        .lines()
        .next()
        .and_then(|l| l.strip_prefix("# mbns ns:"))
        .and_then(|l| l.split("evaluator =").nth(1))
        .map(str::trim)
        .ok_or_else(|| {
            bad(
                &cp,
                "not written by mbns ns (no '# mbns ns: ... evaluator = ...' line)",
            )
        })?;
    let (kind, env_name) = evaluator
        .split_once(':')
        .ok_or_else(|| bad(&cp, format!("evaluator '{evaluator}' names no environment")))?;
    let model = kind == "model";
    let (env, layout) = env_of(dir, env_name)?;
    let d = env.bd_dim();
    let ap = dir.join("archive.npz");
    let (members, member_gen) = read_members(&ap, env.as_ref())?;
    let ep = dir.join("evaluated.npz");
    let (evaluations, evaluations_note) = if ep.exists() {
        let f = Npz::read(&ep)?;
        let (n, bd) = rows(&f, &ep, "bd", d)?;
        let iteration = ints_n(&f, &ep, "generation", n)?;
        (Evaluations { bd, iteration }, None)
    } else {
        let mut order: Vec<usize> = (0..members.n).collect();
        order.sort_by_key(|&i| member_gen[i]);
        let bd = order
            .iter()
            .flat_map(|&i| members.bd[i * d..(i + 1) * d].to_vec())
            .collect();
        let iteration = order.iter().map(|&i| member_gen[i]).collect();
        (
            Evaluations { bd, iteration },
            Some("no evaluated.npz: archive members only".to_string()),
        )
    };
    Ok(PlotInput {
        dir: dir.to_path_buf(),
        label: label_of(dir),
        source: Source::Ns { model },
        env_name: env_name.to_string(),
        env,
        layout,
        cells: default_cells(d),
        evaluations,
        evaluations_note,
        iterations: vec![],
        transfers: None,
        training: vec![],
        members,
    })
}

/// Reads a run folder (`metrics.jsonl`, `archive.npz`, `config.toml`) or an NS folder
/// (`log.csv`, `archive.npz`, `config.toml`).
pub fn load(dir: &Path) -> Result<PlotInput> {
    if !dir.is_dir() {
        return Err(bad(dir, "no such folder"));
    }
    let has = |f: &str| dir.join(f).is_file();
    if has("metrics.jsonl") && has("archive.npz") && has("config.toml") {
        load_run(dir)
    } else if has("log.csv") && has("archive.npz") && has("config.toml") {
        load_ns(dir)
    } else {
        Err(bad(
            dir,
            "not a run folder (metrics.jsonl, archive.npz, config.toml) or an NS folder (log.csv, archive.npz, config.toml)",
        ))
    }
}

/// Reads `dir` and the `compare` folders, and checks that they are of one environment.
pub fn load_all(dir: &Path, compare: &[PathBuf]) -> Result<(PlotInput, Vec<PlotInput>)> {
    let main = load(dir)?;
    let others = compare
        .iter()
        .map(|c| {
            let o = load(c)?;
            let same = o.env.name() == main.env.name() && o.env.obs_dim() == main.env.obs_dim();
            if !same {
                return Err(bad(
                    c,
                    format!(
                        "a folder of {}, but {} is of {}",
                        o.env_name,
                        dir.display(),
                        main.env_name
                    ),
                ));
            }
            Ok(o)
        })
        .collect::<Result<Vec<_>>>()?;
    Ok((main, others))
}

/// Draws every figure for `dir` into `out` (default `dir/plots`), with `compare` on the coverage
/// figure. Everything is read and checked first; figures are drawn beside their targets and
/// renamed into place at the end, so an error leaves nothing behind. Returns the files written.
pub fn plot(dir: &Path, out: Option<&Path>, compare: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let (main, others) = load_all(dir, compare)?;
    let out = out.map_or_else(|| dir.join("plots"), Path::to_path_buf);
    if out.exists() && !out.is_dir() {
        return Err(bad(&out, "exists and is not a folder"));
    }
    let created = !out.exists();
    std::fs::create_dir_all(&out).map_err(|e| Error::io(&out, e))?;
    let mut figs = draw::Pending::new(&out);
    let res = (|| {
        coverage::draw(&main, &others, &mut figs)?;
        descriptor_map::draw(&main, &mut figs)?;
        if main.source == Source::Run {
            gap::draw(&main, &mut figs)?;
            learning::draw(&main, &mut figs)?;
        }
        behaviour::draw(&main, &mut figs)
    })();
    match res {
        Ok(()) => figs.commit(),
        Err(e) => {
            figs.abandon();
            if created {
                // Empty by now; a folder that holds anything else is left alone.
                let _ = std::fs::remove_dir(&out);
            }
            Err(e)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn input(bd: Vec<f64>, iteration: Vec<i64>) -> PlotInput {
        let env = crate::env::make("redundant_arm").unwrap();
        let layout = env.layout().unwrap();
        PlotInput {
            dir: PathBuf::from("x"),
            label: "x".into(),
            source: Source::Run,
            env_name: "redundant_arm".into(),
            env,
            layout,
            cells: 10,
            evaluations: Evaluations { bd, iteration },
            evaluations_note: None,
            iterations: vec![],
            transfers: None,
            training: vec![],
            members: Members::default(),
        }
    }

    #[test]
    fn coverage_grows_per_iteration_block() {
        // Two initial episodes in one cell, then an iteration adding two new cells and a repeat.
        let bd = vec![0.05, 0.05, 0.06, 0.06, 0.55, 0.55, 0.95, 0.05, 0.951, 0.051];
        let p = input(bd, vec![-1, -1, 0, 0, 0]);
        assert_eq!(p.coverage_curve(10), vec![(2.0, 0.01), (5.0, 0.03)]);
        assert_eq!(p.coverage_curve(1), vec![(2.0, 1.0), (5.0, 1.0)]);
        assert!(input(vec![], vec![]).coverage_curve(10).is_empty());
    }

    #[test]
    fn not_a_folder_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let e = load(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("not a run folder") && e.contains(&dir.path().display().to_string()),
            "{e}"
        );
        let e = load(&dir.path().join("gone")).unwrap_err().to_string();
        assert!(e.contains("no such folder"), "{e}");
    }
}
