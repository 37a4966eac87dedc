//! Sweeps (`mbns sweep CONFIG.toml`): a grid of independent, seeded runs comparing initializers.
//!
//! A sweep file is a run configuration ([`RunConfig`], the base of every cell) plus a `[sweep]`
//! table:
//!
//! ```toml
//! seed = 0                      # base seed
//! [model]
//! hidden = [500, 500]
//! [sweep]
//! envs = ["redundant_arm"]
//! inits = ["random-actions", "random-policies", "rarph"]
//! episodes = [5, 10, 15, 20]    # budgets
//! repetitions = 10              # a count
//! full_loop = false             # true: the whole `mbns run` loop per cell
//! bins = 40                     # histogram bins of the stored data summaries
//! "model.hidden" = [[200, 200], [500, 500]]   # any other config key: a list of values
//! [sweep.test]
//! n = 50                        # test trajectories per environment
//! generations = 100             # NS generations on the real environment
//! redundant_arm = "mine.npz"    # or: a user's file for an environment
//! ```
//!
//! Cells are the product `envs × inits × episodes × <other keys, in key order> × repetitions`,
//! numbered in that order (the last varies fastest). A cell's seed is
//! `derive_seed(seed, fnv1a(coordinates))` where the coordinates are the cell's values written
//! out (`env=..;init=..;episodes=..;rep=..;key=value..`): adding a value to a list does not
//! reseed the other cells, but adding a new swept key does (its value joins every cell's
//! coordinates).
//!
//! Each cell gathers its initializer's data with `derive_seed(cell seed, 1)`, trains with
//! `derive_seed(derive_seed(cell seed, 2), 0)` — the streams `mbns run` uses for its bootstrap,
//! so a full-loop cell starts from the same model — and measures the study's prediction errors
//! on the environment's shared test trajectories. Results go to `DIR/cells/<id>/result.json`,
//! written atomically; a rerun skips cells whose result exists.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::config::{CheckedRunConfig, RunConfig, apply_sets, own_init_options, set_dotted};
use crate::data::npz::{Array, Npz, write_atomic, write_npz};
use crate::data::{TestTrajectories, Transitions, trajectory_arrays};
use crate::env::Env;
use crate::eval::{ModelClosedLoop, prediction_errors};
use crate::model::EnsembleModel;
use crate::ns::EnvEvaluator;
use crate::policy::{Trajectories, rollout};
use crate::rng::{Stream, derive_seed};
use crate::{Error, Result};

/// Keys of `[sweep]` with a meaning of their own; any other key is a swept config key.
const OWN_KEYS: [&str; 7] = [
    "envs",
    "inits",
    "episodes",
    "repetitions",
    "full_loop",
    "bins",
    "test",
];

/// Keys of `[sweep.test]` that are options; any other key names an environment's file.
const TEST_KEYS: [&str; 3] = ["n", "generations", "seed"];

/// How the shared test trajectories are made.
#[derive(Debug, Clone, PartialEq)]
pub struct TestSpec {
    /// Trajectories per environment, chosen spread over descriptor space from the NS archive.
    pub n: usize,
    /// NS generations on the real environment (default: the base config's `ns.generations`).
    pub generations: usize,
    /// Seed of the NS run (default: the base seed); the environment's name is mixed in.
    pub seed: u64,
    /// User files per environment (rollout or study layout), instead of NS.
    pub files: BTreeMap<String, PathBuf>,
}

/// One cell of the grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Cell {
    /// Position in the grid order.
    pub index: usize,
    /// Folder name under `cells/`.
    pub id: String,
    /// Environment name.
    pub env: String,
    /// Initializer name.
    pub init: String,
    /// Budget: episodes of initial data.
    pub episodes: usize,
    /// Repetition, `0..repetitions`.
    pub repetition: usize,
    /// The other swept keys with this cell's value, in key order.
    pub extras: Vec<(String, toml::Value)>,
    /// The cell's run seed.
    pub seed: u64,
}

/// A parsed, validated sweep.
#[derive(Debug, Clone)]
pub struct Sweep {
    /// The run configuration without `[sweep]`.
    pub base: toml::Table,
    /// The base seed (`seed` of the base).
    pub seed: u64,
    /// `sweep.envs` (default: the base's `env.name`).
    pub envs: Vec<String>,
    /// `sweep.inits` (default: the base's `init.method`).
    pub inits: Vec<String>,
    /// `sweep.episodes`, the budgets (default: the base's `init.episodes`).
    pub episodes: Vec<usize>,
    /// `sweep.repetitions` (default 1).
    pub repetitions: usize,
    /// Other swept keys (dotted paths) and their values, in key order.
    pub extras: Vec<(String, Vec<toml::Value>)>,
    /// Run the whole model-based NS loop in each cell.
    pub full_loop: bool,
    /// Histogram bins of the data summaries stored per cell.
    pub bins: usize,
    pub test: TestSpec,
    /// Every cell, in index order.
    pub cells: Vec<Cell>,
}

/// Inline TOML of a value, as used in coordinates and CSV columns (`[200, 200]`, `"mean"`, `3`).
pub fn value_text(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        other => {
            let mut t = toml::Table::new();
            t.insert("v".into(), other.clone());
            let s = toml::to_string(&t).unwrap_or_default();
            s.trim().strip_prefix("v = ").unwrap_or(s.trim()).to_string()
        }
    }
}

fn slug(s: &str) -> String {
    let mut out = String::new();
    for ch in s.chars() {
        if ch.is_ascii_alphanumeric() || ch == '-' || ch == '.' {
            out.push(ch);
        } else if !out.ends_with('_') {
            out.push('_');
        }
    }
    out.trim_matches('_').to_string()
}

/// FNV-1a, 64 bits: a stable hash of a string (the cell coordinates).
pub fn fnv1a(s: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in s.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// Flattens nested tables of `[sweep]` (an unquoted `model.hidden = ...`) into dotted keys.
fn flatten(prefix: &str, t: &toml::Table, out: &mut Vec<(String, toml::Value)>) {
    for (k, v) in t {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Table(sub) => flatten(&key, sub, out),
            other => out.push((key, other.clone())),
        }
    }
}

fn strings(what: &str, v: &toml::Value) -> Result<Vec<String>> {
    let arr = v
        .as_array()
        .ok_or_else(|| Error::invalid(what, "must be a list of names"))?;
    let out: Option<Vec<String>> = arr.iter().map(|x| x.as_str().map(str::to_string)).collect();
    let out = out.ok_or_else(|| Error::invalid(what, "must be a list of names"))?;
    if out.is_empty() {
        return Err(Error::invalid(what, "must not be empty"));
    }
    Ok(out)
}

fn count(what: &str, v: &toml::Value) -> Result<usize> {
    match v.as_integer() {
        Some(i) if i >= 1 => Ok(i as usize),
        _ => Err(Error::invalid(what, "must be an integer of at least 1")),
    }
}

impl Sweep {
    /// Reads and validates a sweep file; errors name the key. Relative test files are resolved
    /// against the file's folder.
    pub fn from_file(path: &Path) -> Result<Self> {
        Self::from_file_with(path, &[])
    }

    /// [`Sweep::from_file`] with `--set key=value` overrides applied to the file's table first
    /// (run keys and `sweep.*` keys alike: `--set sweep.repetitions=1` replaces the list).
    pub fn from_file_with(path: &Path, sets: &[String]) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let dir = path.parent().unwrap_or(Path::new("."));
        let text = if sets.is_empty() {
            text
        } else {
            let mut t: toml::Table = toml::from_str(&text).map_err(|e| Error::bad_file(path, e.message()))?;
            apply_sets(&mut t, sets)?;
            toml::to_string(&t).map_err(|e| Error::invalid("--set", e.to_string()))?
        };
        Self::from_toml(&text, dir).map_err(|e| match e {
            Error::Invalid { what, msg } => Error::bad_file(path, format!("{what}: {msg}")),
            other => other,
        })
    }

    /// Parses and validates sweep TOML text; relative test paths are resolved against `dir`.
    pub fn from_toml(text: &str, dir: &Path) -> Result<Self> {
        let mut base: toml::Table =
            toml::from_str(text).map_err(|e| Error::invalid("sweep file", e.message()))?;
        let sw = match base.remove("sweep") {
            Some(toml::Value::Table(t)) => t,
            Some(_) => return Err(Error::invalid("sweep", "must be a table")),
            None => {
                return Err(Error::invalid(
                    "sweep",
                    "missing: a sweep file needs a [sweep] table",
                ));
            }
        };
        // A run's fixed test set, like the sweep's own files, is relative to the sweep file.
        if let Some(toml::Value::Table(ev)) = base.get_mut("eval")
            && let Some(toml::Value::String(t)) = ev.get_mut("test")
            && Path::new(t.as_str()).is_relative()
        {
            let joined = dir.join(t.as_str());
            *t = std::path::absolute(&joined)
                .unwrap_or(joined)
                .display()
                .to_string();
        }
        // The base must be a valid run configuration by itself.
        let base_cfg: RunConfig = toml::Value::Table(own_init_options(base.clone()))
            .try_into()
            .map_err(|e: toml::de::Error| Error::invalid("base configuration", e.message()))?;
        let seed = base_cfg.seed;

        let get = |k: &str| sw.get(k);
        let envs = match get("envs") {
            Some(v) => strings("sweep.envs", v)?,
            None => vec![base_cfg.env.name.clone()],
        };
        let inits = match get("inits") {
            Some(v) => strings("sweep.inits", v)?,
            None => vec![base_cfg.init.method.name().to_string()],
        };
        let episodes = match get("episodes") {
            Some(v) => {
                let arr = v
                    .as_array()
                    .ok_or_else(|| Error::invalid("sweep.episodes", "must be a list of budgets"))?;
                let e: Option<Vec<usize>> = arr
                    .iter()
                    .map(|x| x.as_integer().filter(|&i| i >= 1).map(|i| i as usize))
                    .collect();
                let e = e.ok_or_else(|| {
                    Error::invalid("sweep.episodes", "every budget must be an integer of at least 1")
                })?;
                if e.is_empty() {
                    return Err(Error::invalid("sweep.episodes", "must not be empty"));
                }
                e
            }
            None => vec![base_cfg.init.episodes],
        };
        for m in &inits {
            crate::init::InitMethod::from_parts(m, &toml::Table::new())
                .map_err(|e| Error::invalid("sweep.inits", e.to_string()))?;
        }
        // `[init.options]` may hold the options of any of the inits (each cell keeps its own).
        if let Some(opts) = base
            .get("init")
            .and_then(|i| i.get("options"))
            .and_then(|o| o.as_table())
        {
            for k in opts.keys() {
                let ok = inits.iter().any(|m| {
                    crate::init::InitMethod::from_parts(m, &toml::Table::new())
                        .is_ok_and(|d| d.options_table().contains_key(k))
                });
                if !ok {
                    return Err(Error::invalid(
                        format!("init.options.{k}"),
                        format!("not an option of the sweep's initializers ({})", inits.join(", ")),
                    ));
                }
            }
        }
        for (what, list) in [("sweep.envs", &envs), ("sweep.inits", &inits)] {
            let set: BTreeSet<&String> = list.iter().collect();
            if set.len() != list.len() {
                return Err(Error::invalid(what, "lists a value twice"));
            }
        }
        let repetitions = get("repetitions").map_or(Ok(1), |v| count("sweep.repetitions", v))?;
        let full_loop = match get("full_loop") {
            None => false,
            Some(v) => v
                .as_bool()
                .ok_or_else(|| Error::invalid("sweep.full_loop", "must be true or false"))?,
        };
        let bins = get("bins").map_or(Ok(40), |v| count("sweep.bins", v))?;

        // Test trajectories.
        let mut test = TestSpec {
            n: 50,
            generations: base_cfg.ns.generations,
            seed,
            files: BTreeMap::new(),
        };
        if let Some(t) = get("test") {
            let t = t
                .as_table()
                .ok_or_else(|| Error::invalid("sweep.test", "must be a table"))?;
            for (k, v) in t {
                let what = format!("sweep.test.{k}");
                match k.as_str() {
                    "n" => test.n = count(&what, v)?,
                    "generations" => test.generations = count(&what, v)?,
                    "seed" => {
                        test.seed = v
                            .as_integer()
                            .filter(|&i| i >= 0)
                            .ok_or_else(|| Error::invalid(&what, "must be a non-negative integer"))?
                            as u64
                    }
                    env if envs.iter().any(|e| e == env) => {
                        let p = v
                            .as_str()
                            .ok_or_else(|| Error::invalid(&what, "must be a file path"))?;
                        let p = dir.join(p);
                        if !p.is_file() {
                            return Err(Error::invalid(&what, format!("{}: no such file", p.display())));
                        }
                        test.files.insert(env.to_string(), p);
                    }
                    _ => {
                        return Err(Error::invalid(
                            &what,
                            format!(
                                "unknown key: expected {} or an environment of sweep.envs",
                                TEST_KEYS.join(", ")
                            ),
                        ));
                    }
                }
            }
        }

        // Other swept keys.
        let mut rest = toml::Table::new();
        for (k, v) in &sw {
            if !OWN_KEYS.contains(&k.as_str()) {
                rest.insert(k.clone(), v.clone());
            }
        }
        let mut flat = vec![];
        flatten("", &rest, &mut flat);
        let mut extras = vec![];
        for (k, v) in flat {
            let what = format!("sweep.\"{k}\"");
            if !k.contains('.') && k != "seed" {
                return Err(Error::invalid(
                    &what,
                    format!(
                        "unknown key: expected {} or a dotted config key such as \"model.hidden\"",
                        OWN_KEYS.join(", ")
                    ),
                ));
            }
            if ["seed", "env.name", "init.method", "init.episodes"].contains(&k.as_str()) {
                return Err(Error::invalid(
                    &what,
                    "is set by the sweep itself (envs, inits, episodes, repetitions)",
                ));
            }
            let vals = match v {
                toml::Value::Array(a) if !a.is_empty() => a,
                _ => return Err(Error::invalid(&what, "must be a non-empty list of values")),
            };
            for (i, val) in vals.iter().enumerate() {
                let mut t = base.clone();
                set_dotted(&mut t, &k, val.clone()).map_err(|m| Error::invalid(&what, m))?;
                let cfg: RunConfig = toml::Value::Table(own_init_options(t))
                    .try_into()
                    .map_err(|e: toml::de::Error| Error::invalid(format!("{what}[{i}]"), e.message()))?;
                cfg.check()
                    .map_err(|e| Error::invalid(format!("{what}[{i}]"), e.to_string()))?;
            }
            extras.push((k, vals));
        }

        let mut sweep = Sweep {
            base,
            seed,
            envs,
            inits,
            episodes,
            repetitions,
            extras,
            full_loop,
            bins,
            test,
            cells: vec![],
        };
        sweep.cells = sweep.enumerate();
        // Every cell's configuration must check (a budget against loop.real_budget, an env
        // against a horizon, ...): the first failure names the swept key.
        let mut seen = BTreeSet::new();
        for c in &sweep.cells {
            let key = (
                c.env.clone(),
                c.init.clone(),
                c.episodes,
                format!("{:?}", c.extras),
            );
            if seen.insert(key) {
                sweep.cell_config(c)?;
            }
        }
        Ok(sweep)
    }

    fn enumerate(&self) -> Vec<Cell> {
        // Cartesian product of the extras.
        let mut combos: Vec<Vec<(String, toml::Value)>> = vec![vec![]];
        for (k, vals) in &self.extras {
            let mut next = vec![];
            for c in &combos {
                for v in vals {
                    let mut c = c.clone();
                    c.push((k.clone(), v.clone()));
                    next.push(c);
                }
            }
            combos = next;
        }
        let mut cells = vec![];
        for env in &self.envs {
            for init in &self.inits {
                for &ep in &self.episodes {
                    for combo in &combos {
                        for rep in 0..self.repetitions {
                            let mut coord = format!("env={env};init={init};episodes={ep};rep={rep}");
                            let mut id = format!("{}-{}-e{ep}", slug(env), slug(init));
                            for (k, v) in combo {
                                coord.push_str(&format!(";{k}={}", value_text(v)));
                                id.push_str(&format!("-{}", slug(&format!("{k}={}", value_text(v)))));
                            }
                            id.push_str(&format!("-r{rep}"));
                            cells.push(Cell {
                                index: cells.len(),
                                id,
                                env: env.clone(),
                                init: init.clone(),
                                episodes: ep,
                                repetition: rep,
                                extras: combo.clone(),
                                seed: derive_seed(self.seed, fnv1a(&coord)),
                            });
                        }
                    }
                }
            }
        }
        cells
    }

    /// The checked run configuration of a cell (the base with the cell's values and seed).
    pub fn cell_config(&self, c: &Cell) -> Result<CheckedRunConfig> {
        let mut t = self.base.clone();
        let what = || format!("cell {} ({})", c.index, c.id);
        let mut set =
            |k: &str, v: toml::Value| set_dotted(&mut t, k, v).map_err(|m| Error::invalid(what(), m));
        set("env.name", toml::Value::String(c.env.clone()))?;
        set("init.method", toml::Value::String(c.init.clone()))?;
        set("init.episodes", toml::Value::Integer(c.episodes as i64))?;
        for (k, v) in &c.extras {
            set(k, v.clone())?;
        }
        let mut cfg: RunConfig = toml::Value::Table(own_init_options(t))
            .try_into()
            .map_err(|e: toml::de::Error| Error::invalid(what(), e.message()))?;
        cfg.seed = c.seed;
        cfg.check().map_err(|e| {
            let m = e.to_string();
            let key = if m.starts_with("env.name") {
                "sweep.envs"
            } else if m.starts_with("init.method") {
                "sweep.inits"
            } else if m.starts_with("init.episodes") || m.starts_with("loop.real_budget") {
                "sweep.episodes"
            } else {
                "sweep"
            };
            Error::invalid(key, format!("{m} (cell {})", c.id))
        })
    }

    /// The swept keys beyond env/init/episodes/repetition, in column order.
    pub fn extra_keys(&self) -> Vec<String> {
        self.extras.iter().map(|(k, _)| k.clone()).collect()
    }
}

/// `--shard I/N`: only cells with `index % N == I`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// `I`, in `0..N`.
    pub index: usize,
    /// `N`, at least 1.
    pub count: usize,
}

impl std::str::FromStr for Shard {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        let bad = || Error::invalid("--shard", format!("'{s}': expected I/N with 0 <= I < N"));
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let (index, count): (usize, usize) = (
            i.trim().parse().map_err(|_| bad())?,
            n.trim().parse().map_err(|_| bad())?,
        );
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }
}

/// A cell's prediction error at one horizon.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HorizonResult {
    /// `"1"`, `"20"`, `"full"`.
    pub horizon: String,
    #[serde(with = "super::nullable")]
    pub mean: f64,
    #[serde(with = "super::nullable")]
    pub std: f64,
    #[serde(with = "super::nullable")]
    pub median: f64,
    /// Pooled values (dimensions × start times × trajectories; trajectories for `full`).
    pub count: usize,
}

/// Histograms of a cell's training data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DataHistograms {
    /// Bins per histogram.
    pub bins: usize,
    /// Descriptor bounds (the range of each descriptor histogram).
    pub bd_bounds: Vec<[f64; 2]>,
    /// Per descriptor dimension, counts of every gathered state's descriptor.
    pub bd: Vec<Vec<u64>>,
    /// States whose descriptor falls outside the bounds (or is not finite).
    pub bd_outside: u64,
    /// Counts of every executed action component over `[-1, 1]`, all dimensions pooled.
    pub actions: Vec<u64>,
}

/// What a full-loop cell adds: the real archive's growth and its final descriptors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LoopResult {
    /// Real evaluations after each iteration (the initial episodes included).
    pub real_evaluations: Vec<usize>,
    /// Real-archive coverage after each iteration.
    pub coverage: Vec<f64>,
    /// Model-vs-real descriptor error (median) of each iteration's transferred individuals.
    #[serde(default, with = "super::nullable::vec")]
    pub bd_error_median: Vec<f64>,
    /// The same on the run's fixed test set (`eval.test`; NaN without one).
    #[serde(default, with = "super::nullable::vec")]
    pub test_bd_error_median: Vec<f64>,
    pub bd_dim: usize,
    /// Final real archive descriptors, `n × bd_dim`.
    #[serde(with = "super::nullable::vec")]
    pub archive_bd: Vec<f64>,
}

/// `cells/<id>/result.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellResult {
    pub index: usize,
    pub id: String,
    pub seed: u64,
    pub env: String,
    pub init: String,
    pub episodes: usize,
    pub repetition: usize,
    /// Other swept keys and this cell's value as inline TOML.
    pub extras: Vec<(String, String)>,
    /// Transitions in the initial data.
    pub transitions: usize,
    pub train_epochs: usize,
    #[serde(with = "super::nullable")]
    pub train_holdout_loss: f64,
    /// Test trajectories the errors are measured on.
    pub test_trajectories: usize,
    pub horizons: Vec<HorizonResult>,
    /// Full-horizon error of each test trajectory.
    #[serde(with = "super::nullable::vec")]
    pub full_per_trajectory: Vec<f64>,
    /// Mean error along the full-horizon rollout, `t = 0..=T`.
    #[serde(with = "super::nullable::vec")]
    pub along: Vec<f64>,
    pub hist: DataHistograms,
    pub full_loop: Option<LoopResult>,
    /// Wall-clock seconds of the cell (not part of results.csv), and of its phases: gathering,
    /// training (the whole loop with `full_loop`), prediction errors.
    pub seconds: f64,
    #[serde(default)]
    pub gather_seconds: f64,
    #[serde(default)]
    pub train_seconds: f64,
    #[serde(default)]
    pub eval_seconds: f64,
    /// What the cell was computed with ([`cell_identity`]): a cell whose identity no longer
    /// matches the sweep (its base configuration, mbns or the environment changed) is rerun.
    #[serde(default)]
    pub identity: String,
}

/// The identity of a cell's result: mbns version, environment revision and a CRC-32 of the
/// cell's resolved configuration.
pub fn cell_identity(sw: &Sweep, cell: &Cell) -> Result<String> {
    let cfg = sw.cell_config(cell)?;
    let env = crate::env::make(&cfg.cfg.env.name)?;
    Ok(format!(
        "mbns {}, {} revision {}, config crc32 {:08x}",
        env!("CARGO_PKG_VERSION"),
        env.name(),
        env.revision(),
        crc32fast::hash(cfg.cfg.to_toml().as_bytes())
    ))
}

/// The grid description written to `DIR/sweep.json` (identical for every shard).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepInfo {
    pub cells: usize,
    pub envs: Vec<String>,
    pub inits: Vec<String>,
    pub episodes: Vec<usize>,
    pub repetitions: usize,
    /// Other swept keys, in column order.
    pub extra_keys: Vec<String>,
    pub full_loop: bool,
    /// Every cell's id, in index order: `report` keeps only these (a folder may hold results of
    /// values since removed from the lists).
    pub cell_ids: Vec<String>,
}

/// Progress of a sweep, for the CLI's bar. Called from worker threads.
pub trait SweepProgress: Sync {
    /// Cells about to run, and cells of the shard already finished.
    fn begin(&self, pending: usize, finished: usize);
    /// Free-form status (test trajectories being made).
    fn message(&self, msg: &str);
    /// A cell finished.
    fn cell(&self, r: &CellResult);
}

/// A [`SweepProgress`] that ignores everything.
pub struct QuietSweep;

impl SweepProgress for QuietSweep {
    fn begin(&self, _: usize, _: usize) {}
    fn message(&self, _: &str) {}
    fn cell(&self, _: &CellResult) {}
}

/// What a sweep call did.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepOutcome {
    /// Cells of the shard.
    pub selected: usize,
    /// Of those, finished before this call.
    pub skipped: usize,
    /// Run by this call.
    pub ran: usize,
}

/// The result file of a cell.
pub fn result_path(dir: &Path, cell_id: &str) -> PathBuf {
    dir.join("cells").join(cell_id).join("result.json")
}

/// Reads a cell result; `None` if absent or unreadable (the cell is run again).
pub fn read_result(path: &Path) -> Option<CellResult> {
    let text = std::fs::read_to_string(path).ok()?;
    serde_json::from_str(&text).ok()
}

fn write_json<T: Serialize>(path: &Path, v: &T) -> Result<()> {
    let js = serde_json::to_string_pretty(v).map_err(|e| Error::invalid("json", e.to_string()))?;
    write_atomic(path, |w| std::io::Write::write_all(w, js.as_bytes()))
}

/// Picks `n` of the `bd` rows (`m × d`) spread over descriptor space: farthest-point sampling
/// in coordinates scaled to the bounds, from row 0, ties to the lower index. Sorted indices.
pub fn farthest_points(bd: &[f64], d: usize, bounds: &[[f64; 2]], n: usize) -> Vec<usize> {
    let m = bd.len() / d.max(1);
    if m == 0 || n == 0 {
        return vec![];
    }
    let scaled: Vec<f64> = bd
        .chunks_exact(d)
        .flat_map(|r| {
            r.iter().zip(bounds).map(|(x, [lo, hi])| {
                let v = (x - lo) / (hi - lo);
                if v.is_finite() { v } else { 0.0 }
            })
        })
        .collect();
    let dist = |a: usize, b: usize| -> f64 {
        (0..d)
            .map(|k| (scaled[a * d + k] - scaled[b * d + k]).powi(2))
            .sum()
    };
    let mut chosen = vec![0usize];
    let mut near: Vec<f64> = (0..m).map(|i| dist(i, 0)).collect();
    while chosen.len() < n.min(m) {
        let mut best = usize::MAX;
        for i in 0..m {
            if near[i] > 0.0 && (best == usize::MAX || near[i] > near[best]) {
                best = i;
            }
        }
        if best == usize::MAX {
            break; // every remaining row duplicates a chosen one
        }
        chosen.push(best);
        for (i, v) in near.iter_mut().enumerate() {
            *v = v.min(dist(i, best));
        }
    }
    chosen.sort_unstable();
    chosen
}

/// Makes the test trajectories of `env`: NS on the real environment, then `n` archive members
/// spread over descriptor space, re-run on the real environment (rollout layout).
pub fn make_test_trajectories(sw: &Sweep, env_name: &str) -> Result<Trajectories> {
    let env = crate::env::make(env_name)?;
    let env = env.as_ref();
    let mut t = sw.base.clone();
    set_dotted(&mut t, "env.name", toml::Value::String(env_name.into()))
        .map_err(|m| Error::invalid("env", m))?;
    let cfg: RunConfig = toml::Value::Table(own_init_options(t))
        .try_into()
        .map_err(|e: toml::de::Error| Error::invalid("base configuration", e.message()))?;
    let mut ns = cfg.ns.clone();
    ns.generations = sw.test.generations;
    ns.check(env.bd_dim())?;
    let seed = derive_seed(sw.test.seed, fnv1a(&format!("test:{env_name}")));
    let res = crate::ns::run(env, &mut EnvEvaluator::new(env), &ns, seed, &mut |_| {})?;
    let archive = res.archive.trajectories();
    let rows = farthest_points(&archive.bd, env.bd_dim(), env.bd_bounds(), sw.test.n);
    let p = archive.n_params;
    let params: Vec<f64> = rows
        .iter()
        .flat_map(|&r| archive.params[r * p..(r + 1) * p].iter().copied())
        .collect();
    Ok(rollout(env, &params))
}

/// The test trajectories of `env` for the sweep in `dir`: the user's file, else
/// `DIR/test/<env>.npz`, made (atomically) if missing.
pub fn test_set(
    sw: &Sweep,
    dir: &Path,
    env_name: &str,
    progress: &dyn SweepProgress,
) -> Result<TestTrajectories> {
    if let Some(p) = sw.test.files.get(env_name) {
        let t = TestTrajectories::read(p)?;
        let env = crate::env::make(env_name)?;
        let np = crate::policy::Controller::new(env.obs_dim(), env.act_dim()).n_params();
        if t.obs_dim != env.obs_dim() || t.n_params != np || t.n == 0 {
            return Err(Error::bad_file(
                p,
                format!(
                    "{} trajectories of {}-D states with {} parameters; {env_name} needs {}-D states and {np}",
                    t.n,
                    t.obs_dim,
                    t.n_params,
                    env.obs_dim()
                ),
            ));
        }
        return Ok(t);
    }
    let path = dir.join("test").join(format!("{env_name}.npz"));
    if !path.is_file() {
        progress.message(&format!(
            "test trajectories for {env_name}: NS on the real environment, {} generations",
            sw.test.generations
        ));
        let tr = make_test_trajectories(sw, env_name)?;
        let mut arrays = trajectory_arrays(&tr);
        arrays.push(("env", Array::string(env_name)));
        write_npz(&path, &arrays)?;
    }
    TestTrajectories::read(&path)
}

fn histograms(env: &dyn Env, tr: &Trajectories, bins: usize) -> DataHistograms {
    let d = env.bd_dim();
    let bounds = env.bd_bounds().to_vec();
    let mut bd_h = vec![vec![0u64; bins]; d];
    let mut outside = 0;
    let mut act_h = vec![0u64; bins];
    let bin = |x: f64, lo: f64, hi: f64| -> Option<usize> {
        if !(x.is_finite() && x >= lo && x <= hi) {
            return None;
        }
        Some((((x - lo) / (hi - lo) * bins as f64) as usize).min(bins - 1))
    };
    let mut bd = vec![0.0; d];
    for i in 0..tr.n {
        let st = tr.states_of(i);
        for s in st.chunks_exact(tr.obs_dim).take(tr.lengths[i] + 1) {
            env.descriptor(s, &mut bd);
            let b: Option<Vec<usize>> = bd
                .iter()
                .zip(&bounds)
                .map(|(&x, &[lo, hi])| bin(x, lo, hi))
                .collect();
            match b {
                Some(b) => b.iter().enumerate().for_each(|(k, &j)| bd_h[k][j] += 1),
                None => outside += 1,
            }
        }
        for &a in &tr.actions_of(i)[..tr.lengths[i] * tr.act_dim] {
            if let Some(j) = bin(a, -1.0, 1.0) {
                act_h[j] += 1;
            }
        }
    }
    DataHistograms {
        bins,
        bd_bounds: bounds,
        bd: bd_h,
        bd_outside: outside,
        actions: act_h,
    }
}

fn read_loop(run_dir: &Path, env: &dyn Env) -> Result<LoopResult> {
    let mp = run_dir.join("metrics.jsonl");
    let text = std::fs::read_to_string(&mp).map_err(|e| Error::io(&mp, e))?;
    let mut real_evaluations = vec![];
    let mut coverage = vec![];
    let (mut bd_error_median, mut test_bd_error_median) = (vec![], vec![]);
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        let m: super::IterationMetrics =
            serde_json::from_str(line).map_err(|e| Error::bad_file(&mp, e.to_string()))?;
        real_evaluations.push(m.real_evaluations);
        coverage.push(m.real_archive_coverage);
        bd_error_median.push(m.bd_error_median);
        test_bd_error_median.push(m.test_bd_error_median);
    }
    let (_, bd) = Npz::read(run_dir.join("archive.npz"))?.floats("bd")?;
    Ok(LoopResult {
        real_evaluations,
        coverage,
        bd_error_median,
        test_bd_error_median,
        bd_dim: env.bd_dim(),
        archive_bd: bd,
    })
}

/// Notes when the bootstrap's gathering ended (the cell's gather time).
struct Timed<'a> {
    t0: Instant,
    at: Option<f64>,
    inner: &'a mut CellObserver,
}

impl super::RunProgress for Timed<'_> {
    fn phase(&mut self, _: usize, _: &str, _: u64) {}
    fn tick(&mut self, _: &str) {}
    fn iteration(&mut self, _: &super::IterationMetrics) {}
    fn gathered(&mut self, tr: &Trajectories) {
        self.at = Some(self.t0.elapsed().as_secs_f64());
        self.inner.gathered(tr);
    }
}

/// Keeps a histogram of the bootstrap's episodes and their transition count.
struct CellObserver {
    bins: usize,
    env: Box<dyn Env>,
    seen: Option<(DataHistograms, usize)>,
}

impl super::RunProgress for CellObserver {
    fn phase(&mut self, _: usize, _: &str, _: u64) {}
    fn tick(&mut self, _: &str) {}
    fn iteration(&mut self, _: &super::IterationMetrics) {}
    fn gathered(&mut self, tr: &Trajectories) {
        let mut data = Transitions::new(tr.obs_dim, tr.act_dim);
        data.extend_from(tr);
        self.seen = Some((histograms(self.env.as_ref(), tr, self.bins), data.len()));
    }
}

/// Runs one cell into `dir/cells/<id>/` and returns its result (not yet written).
///
/// A cell is its resolved run configuration on the engine: a full-loop cell is the whole run
/// (in `cells/<id>/run/`), a prediction-error cell the run's bootstrap alone (gather and the
/// first training, no search), then the study's prediction errors of the final model on the
/// shared test trajectories.
pub fn run_cell(sw: &Sweep, cell: &Cell, dir: &Path, test: &TestTrajectories) -> Result<CellResult> {
    let t0 = Instant::now();
    let cfg = sw.cell_config(cell)?;
    let c = &cfg.cfg;
    let env = crate::env::make(&c.env.name)?;
    let env = env.as_ref();
    let mut obs = CellObserver {
        bins: sw.bins,
        env: crate::env::make(&c.env.name)?,
        seen: None,
    };
    let ctx = super::engine::Ctx {
        cfg: &cfg,
        env,
        test: None,
        budget: c.loop_.real_budget.unwrap_or(usize::MAX),
    };
    let p = crate::policy::Controller::new(env.obs_dim(), env.act_dim()).n_params();
    let mut core = super::engine::Core {
        done: 0,
        real_evaluations: 0,
        metrics: vec![],
        log: super::evaluated::EvalLog::new(env.bd_bounds(), p, cfg.eval_cells),
    };
    let (model, full_loop, gather_seconds) = if sw.full_loop {
        let rd = dir.join("cells").join(&cell.id).join("run");
        super::run(&cfg, &rd, true, &mut obs)?;
        if obs.seen.is_none() {
            // A resumed run gathered before it was stopped: its bootstrap is gathered again for
            // the histograms, with the same stream.
            super::methods::model::bootstrap(&ctx, &mut core, &mut obs)?;
        }
        let model = EnsembleModel::load(rd.join("model.mbns"))?;
        (model, Some(read_loop(&rd, env)?), 0.0)
    } else {
        let mut timer = Timed {
            t0,
            at: None,
            inner: &mut obs,
        };
        let (_, _, model, _, _) = super::methods::model::bootstrap(&ctx, &mut core, &mut timer)?;
        let g = timer.at.unwrap_or(0.0);
        (model, None, g)
    };
    let (hist, transitions) = obs
        .seen
        .take()
        .ok_or_else(|| Error::invalid(format!("cell {}", cell.id), "the bootstrap gathered nothing"))?;
    let train_seconds = t0.elapsed().as_secs_f64() - gather_seconds;
    let cl = ModelClosedLoop::new(&model, c.loop_.propagation, Stream::CellTest.seed(c.seed));
    let pe = prediction_errors(&cl, test, &c.eval.horizons)?;
    let eval_seconds = t0.elapsed().as_secs_f64() - gather_seconds - train_seconds;
    let s = &model.summary;
    Ok(CellResult {
        index: cell.index,
        id: cell.id.clone(),
        seed: cell.seed,
        env: cell.env.clone(),
        init: cell.init.clone(),
        episodes: cell.episodes,
        repetition: cell.repetition,
        extras: cell
            .extras
            .iter()
            .map(|(k, v)| (k.clone(), value_text(v)))
            .collect(),
        transitions,
        train_epochs: s.epochs,
        train_holdout_loss: s.holdout_loss,
        test_trajectories: test.n,
        horizons: pe
            .horizons
            .iter()
            .map(|h| HorizonResult {
                horizon: h.horizon.clone(),
                mean: h.stats.mean,
                std: h.stats.std,
                median: h.stats.median,
                count: h.stats.count,
            })
            .collect(),
        full_per_trajectory: pe.full_per_trajectory,
        along: pe.along,
        hist,
        full_loop,
        seconds: t0.elapsed().as_secs_f64(),
        gather_seconds,
        train_seconds,
        eval_seconds,
        identity: cell_identity(sw, cell)?,
    })
}

/// The grid description of `sw`.
pub fn info(sw: &Sweep) -> SweepInfo {
    SweepInfo {
        cells: sw.cells.len(),
        envs: sw.envs.clone(),
        inits: sw.inits.clone(),
        episodes: sw.episodes.clone(),
        repetitions: sw.repetitions,
        extra_keys: sw.extra_keys(),
        full_loop: sw.full_loop,
        cell_ids: sw.cells.iter().map(|c| c.id.clone()).collect(),
    }
}

/// Runs the cells of `shard` (all without) that have no result yet, in parallel, into `dir`.
///
/// Creates `dir/sweep.json`, the shared test trajectories the cells need, and
/// `dir/cells/<id>/result.json` per finished cell. A failing cell does not stop the others; the
/// first error is returned at the end.
pub fn run(
    sw: &Sweep,
    dir: &Path,
    shard: Option<Shard>,
    progress: &dyn SweepProgress,
) -> Result<SweepOutcome> {
    for sub in ["cells", "test"] {
        let p = dir.join(sub);
        std::fs::create_dir_all(&p).map_err(|e| Error::io(&p, e))?;
    }
    write_json(&dir.join("sweep.json"), &info(sw))?;
    let selected: Vec<&Cell> = sw
        .cells
        .iter()
        .filter(|c| shard.is_none_or(|s| c.index % s.count == s.index))
        .collect();
    let mut pending: Vec<&Cell> = Vec::new();
    for c in selected.iter().copied() {
        let identity = cell_identity(sw, c)?;
        match read_result(&result_path(dir, &c.id)) {
            Some(r) if r.index == c.index && r.seed == c.seed && r.identity == identity => {}
            Some(_) => {
                // Computed with another configuration (or a stale copy): redone from scratch,
                // its run folder too, so results never mix two configurations.
                let cell_dir = dir.join("cells").join(&c.id);
                std::fs::remove_dir_all(&cell_dir).map_err(|e| Error::io(&cell_dir, e))?;
                pending.push(c);
            }
            None => pending.push(c),
        }
    }
    let skipped = selected.len() - pending.len();
    let mut tests = BTreeMap::new();
    for c in &pending {
        if !tests.contains_key(&c.env) {
            tests.insert(c.env.clone(), test_set(sw, dir, &c.env, progress)?);
        }
    }
    progress.begin(pending.len(), skipped);
    let errors: Vec<Error> = pending
        .par_iter()
        .with_max_len(1)
        .filter_map(|c| {
            let r = (|| {
                let r = run_cell(sw, c, dir, &tests[&c.env])?;
                let p = result_path(dir, &c.id);
                let folder = p.parent().unwrap_or(dir);
                std::fs::create_dir_all(folder).map_err(|e| Error::io(folder, e))?;
                write_json(&p, &r)?;
                progress.cell(&r);
                Ok::<_, Error>(())
            })();
            r.err()
                .map(|e| Error::invalid(format!("cell {} ({})", c.index, c.id), e.to_string()))
        })
        .collect();
    if let Some(e) = errors.into_iter().next() {
        return Err(e);
    }
    Ok(SweepOutcome {
        selected: selected.len(),
        skipped,
        ran: pending.len(),
    })
}

/// Quotes `s` for a POSIX shell (single quotes; embedded quotes closed, escaped and reopened).
fn shell_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', "'\\''"))
}

/// Writes a Slurm array script for `shards` shards of the sweep `config` into `out`.
///
/// The script names the `mbns` binary by its path (`binary`), so it runs as emitted on a cluster
/// whose job environment does not have `mbns` on its `PATH`; `sets` are the `--set key=value`
/// overrides the sweep was emitted with, passed on to every task.
pub fn slurm_script(binary: &Path, config: &Path, out_dir: &Path, shards: usize, sets: &[String]) -> String {
    let bin = shell_quote(&binary.display().to_string());
    let set: String = sets
        .iter()
        .map(|kv| format!(" --set {}", shell_quote(kv)))
        .collect();
    let cfg = shell_quote(&config.display().to_string());
    let out_q = shell_quote(&out_dir.display().to_string());
    let out = out_dir.display();
    format!(
        "#!/bin/bash\n\
         #SBATCH --job-name=mbns-sweep\n\
         #SBATCH --array=0-{last}\n\
         #SBATCH --cpus-per-task=2\n\
         #SBATCH --time=24:00:00\n\
         #SBATCH --output={out}/slurm-%A_%a.out\n\
         # Each array task runs every {shards}-th cell; finished cells are skipped on resubmission.\n\
         set -euo pipefail\n\
         export RAYON_NUM_THREADS=${{SLURM_CPUS_PER_TASK:-2}}\n\
         MBNS={bin}\n\
         \"$MBNS\" sweep {cfg} --out {out_q}{set} --shard \"${{SLURM_ARRAY_TASK_ID}}/{shards}\" --quiet\n\
         # When every task has finished: {bin} report {out_q}\n",
        last = shards - 1,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    const BASE: &str =
        "seed = 4\n[sweep]\nenvs = [\"redundant_arm\"]\ninits = [\"random-actions\", \"rarph\"]\n";

    fn sweep(extra: &str) -> Sweep {
        Sweep::from_toml(&format!("{BASE}{extra}"), Path::new(".")).unwrap()
    }

    #[test]
    fn adding_a_value_keeps_the_other_cells_seeds() {
        let a = sweep("episodes = [5, 10]\nrepetitions = 2\n");
        let b = sweep("episodes = [5, 10, 15]\nrepetitions = 3\n");
        assert_eq!(a.cells.len(), 8);
        assert_eq!(b.cells.len(), 18);
        let seeds: BTreeMap<&str, u64> = b.cells.iter().map(|c| (c.id.as_str(), c.seed)).collect();
        for c in &a.cells {
            assert_eq!(seeds[c.id.as_str()], c.seed, "{}", c.id);
        }
        let all: BTreeSet<u64> = b.cells.iter().map(|c| c.seed).collect();
        assert_eq!(all.len(), b.cells.len(), "distinct seeds");
        // Order: env, init, episodes, extras, repetition (fastest).
        assert_eq!(a.cells[1].id, "redundant_arm-random-actions-e5-r1");
        assert_eq!(a.cells[2].id, "redundant_arm-random-actions-e10-r0");
    }

    #[test]
    fn extra_keys_nested_or_quoted_are_the_same() {
        let q = sweep("\"model.members\" = [2, 3]\n");
        let n = sweep("model.members = [2, 3]\n");
        assert_eq!(q.extra_keys(), vec!["model.members".to_string()]);
        assert_eq!(q.cells, n.cells);
        assert_eq!(
            q.cells[1].id,
            "redundant_arm-random-actions-e10-model.members_3-r0"
        );
        let cfg = q.cell_config(&q.cells[1]).unwrap();
        assert_eq!(cfg.cfg.model.members, 3);
        assert_eq!(cfg.cfg.seed, q.cells[1].seed);
        assert_eq!(cfg.cfg.init.method.name(), "random-actions");
    }

    #[test]
    fn farthest_points_spread_and_are_deterministic() {
        // A dense cluster near 0 and three far corners: the corners are picked first.
        let mut bd = vec![];
        for i in 0..20 {
            bd.extend([0.01 * i as f64, 0.0]);
        }
        bd.extend([1.0, 1.0, 0.0, 1.0, 1.0, 0.0]);
        let b = [[0.0, 1.0], [0.0, 1.0]];
        let p = farthest_points(&bd, 2, &b, 4);
        assert_eq!(p, vec![0, 20, 21, 22]);
        assert_eq!(farthest_points(&bd, 2, &b, 100).len(), 23);
        assert_eq!(
            farthest_points(&[0.5, 0.5, 0.5, 0.5], 2, &b, 5),
            vec![0],
            "duplicates once"
        );
    }

    #[test]
    fn slurm_script_names_its_binary_and_quotes_paths() {
        let t = slurm_script(
            Path::new("/opt/it's/mbns"),
            Path::new("/a b/s.toml"),
            Path::new("/o"),
            3,
            &[],
        );
        assert!(t.contains("MBNS='/opt/it'\\''s/mbns'\n"), "{t}");
        assert!(
            t.contains("\"$MBNS\" sweep '/a b/s.toml' --out '/o' --shard \"${SLURM_ARRAY_TASK_ID}/3\""),
            "{t}"
        );
        assert!(t.contains("#SBATCH --array=0-2\n"), "{t}");
        let t = slurm_script(
            Path::new("/m"),
            Path::new("/s.toml"),
            Path::new("/o"),
            2,
            &["sweep.repetitions=1".into(), "ns.mu=3".into()],
        );
        assert!(
            t.contains("--out '/o' --set 'sweep.repetitions=1' --set 'ns.mu=3' --shard"),
            "{t}"
        );
    }

    #[test]
    fn shard_parsing() {
        assert_eq!("1/3".parse::<Shard>().unwrap(), Shard { index: 1, count: 3 });
        for bad in ["3/3", "x/2", "1", "0/0", "-1/2"] {
            assert!(bad.parse::<Shard>().is_err(), "{bad}");
        }
    }
}
