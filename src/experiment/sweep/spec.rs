//! The sweep file: `[sweep]` parsed and validated into a [`Sweep`].

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use super::grid::Cell;
use crate::experiment::config::{Method, RunConfig, apply_sets, own_init_options, set_dotted};
use crate::{Error, Result};

/// Keys of `[sweep]` with a meaning of their own; any other key is a swept config key.
const OWN_KEYS: [&str; 9] = [
    "envs",
    "methods",
    "inits",
    "episodes",
    "repetitions",
    "full_loop",
    "keep_checkpoints",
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

/// Keys a sweep sets itself in every cell: neither swept nor set by a method entry.
const SWEEP_SET: [&str; 5] = ["seed", "env.name", "init.method", "init.episodes", "loop.method"];

/// One entry of `sweep.methods`: a named way of spending real evaluations, with run-config keys
/// of its own.
#[derive(Debug, Clone, PartialEq)]
pub struct MethodEntry {
    /// The entry's name (cell ids, report rows); unique in the list.
    pub name: String,
    /// The engine's method (`loop.method` of its cells).
    pub method: Method,
    /// Dotted run-config keys and values applied to this entry's cells, after the base and
    /// before the cell's own values.
    pub set: Vec<(String, toml::Value)>,
}

impl MethodEntry {
    /// The default entry: the base's `loop.method` under its own name, setting nothing.
    pub fn plain(method: Method) -> Self {
        Self {
            name: method.name().to_string(),
            method,
            set: vec![],
        }
    }

    /// Whether this is the entry of a sweep without `methods` (its cells keep the ids, seeds and
    /// coordinates a sweep had before `methods` existed).
    pub fn is_plain_model(&self) -> bool {
        self.method == Method::Model && self.name == "model"
    }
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
    /// `sweep.repetitions` (default 1). Repetition `r` of every method entry is paired with
    /// repetition `r` of the others (the efficiency ratio compares them).
    pub repetitions: usize,
    /// `sweep.methods` (default: the base's `loop.method`, i.e. `["model"]`).
    pub methods: Vec<MethodEntry>,
    /// Other swept keys (dotted paths) and their values, in key order.
    pub extras: Vec<(String, Vec<toml::Value>)>,
    /// Run the whole model-based NS loop in each cell.
    pub full_loop: bool,
    /// Keep each finished cell's `run/checkpoints/` (default false: a cell with its
    /// `result.json` is never resumed, and its checkpoints are most of its folder).
    pub keep_checkpoints: bool,
    /// Histogram bins of the data summaries stored per cell.
    pub bins: usize,
    pub test: TestSpec,
    /// Per environment, what its model cells' test trajectories are ([`super::test_spec`], or
    /// the CRC-32 of the user's file): part of those cells' identity, so a changed test set
    /// reruns them instead of mixing.
    pub test_ids: BTreeMap<String, String>,
    /// Every cell, in index order.
    pub cells: Vec<Cell>,
    /// Whether some cell's model runs in bf16 (found while checking the cells' configurations).
    pub any_bf16: bool,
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
            e @ Error::Context { .. } => Error::context(path.display().to_string(), e),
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
        let keep_checkpoints = match get("keep_checkpoints") {
            None => false,
            Some(v) => v
                .as_bool()
                .ok_or_else(|| Error::invalid("sweep.keep_checkpoints", "must be true or false"))?,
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
            if SWEEP_SET.contains(&k.as_str()) {
                return Err(Error::invalid(
                    &what,
                    "is set by the sweep itself (envs, methods, inits, episodes, repetitions)",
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
                    .map_err(|e| Error::context(format!("{what}[{i}]"), e))?;
            }
            extras.push((k, vals));
        }
        let methods = match get("methods") {
            Some(v) => parse_methods(v, &base, &extras)?,
            None => vec![MethodEntry::plain(base_cfg.loop_.method)],
        };
        check_grid_size(&methods, &envs, &inits, &episodes, &extras, repetitions, bins)?;

        let mut sweep = Sweep {
            base,
            seed,
            envs,
            inits,
            episodes,
            repetitions,
            methods,
            extras,
            full_loop,
            keep_checkpoints,
            bins,
            test,
            test_ids: BTreeMap::new(),
            cells: vec![],
            any_bf16: false,
        };
        sweep.cells = sweep.enumerate();
        // Every cell's configuration must check (a budget against loop.real_budget, an env
        // against a horizon, ...): the first failure names the swept key.
        let mut seen = BTreeSet::new();
        for c in &sweep.cells {
            let key = (
                c.method_index,
                c.env.clone(),
                c.init.clone(),
                c.episodes,
                format!("{:?}", c.extras),
            );
            // The key holds everything a configuration depends on but the seed.
            if seen.insert(key) {
                let k = sweep.cell_config(c)?;
                sweep.any_bf16 |= k.cfg.model.precision == crate::model::Precision::Bf16;
            }
        }
        if sweep.methods.iter().any(|m| m.method.is_model_based()) {
            for env in &sweep.envs {
                let id = match sweep.test.files.get(env) {
                    Some(p) => format!(
                        "file crc32 {:08x}",
                        crc32fast::hash(&crate::limits::read_file(p)?)
                    ),
                    None => super::test_spec(&sweep, env)?,
                };
                sweep.test_ids.insert(env.clone(), id);
            }
        }
        let mut ids = BTreeSet::new();
        for c in &sweep.cells {
            if !ids.insert(c.id.as_str()) {
                return Err(Error::invalid(
                    "sweep.methods",
                    format!("two cells are named '{}': rename a method entry", c.id),
                ));
            }
        }
        Ok(sweep)
    }
}

/// Parses `sweep.methods`: a non-empty list of method names (`"model"`, `"real-ns"`,
/// `"random-policies"`, `"random-actions"`) or tables `{ name = "...", method = "...", set = {
/// "ns.mu" = 10, ... } }`. Each `set` key is applied to the base alone, in order, and the result
/// checked as `--set` would be, so an unknown key or a bad value names that key.
fn parse_methods(
    v: &toml::Value,
    base: &toml::Table,
    extras: &[(String, Vec<toml::Value>)],
) -> Result<Vec<MethodEntry>> {
    let arr = v
        .as_array()
        .ok_or_else(|| Error::invalid("sweep.methods", "must be a list of method names or tables"))?;
    if arr.is_empty() {
        return Err(Error::invalid("sweep.methods", "must not be empty"));
    }
    let method_of = |what: &str, v: &toml::Value| -> Result<Method> {
        v.clone().try_into().map_err(|_| {
            Error::invalid(
                what,
                format!(
                    "'{}' is not a method: expected model, real-ns, random-policies or random-actions",
                    super::value_text(v)
                ),
            )
        })
    };
    let mut out: Vec<MethodEntry> = Vec::new();
    for (i, item) in arr.iter().enumerate() {
        let what = format!("sweep.methods[{i}]");
        let entry = match item {
            toml::Value::String(_) => MethodEntry::plain(method_of(&what, item)?),
            toml::Value::Table(t) => {
                for k in t.keys() {
                    if !["name", "method", "set"].contains(&k.as_str()) {
                        return Err(Error::invalid(
                            format!("{what}.{k}"),
                            "unknown key: expected name, method, set",
                        ));
                    }
                }
                let name = match t.get("name") {
                    Some(n) => n
                        .as_str()
                        .ok_or_else(|| Error::invalid(format!("{what}.name"), "must be a string"))?
                        .to_string(),
                    None => String::new(),
                };
                let method = match t.get("method") {
                    Some(m) => method_of(&format!("{what}.method"), m)?,
                    None => method_of(&format!("{what}.method"), &toml::Value::String(name.clone()))
                        .map_err(|_| Error::invalid(format!("{what}.method"), "missing"))?,
                };
                let name = if name.is_empty() {
                    method.name().to_string()
                } else {
                    name
                };
                let mut set = vec![];
                match t.get("set") {
                    None => {}
                    Some(toml::Value::Table(st)) => flatten("", st, &mut set),
                    Some(_) => {
                        return Err(Error::invalid(
                            format!("{what}.set"),
                            "must be a table of dotted run-config keys",
                        ));
                    }
                }
                MethodEntry { name, method, set }
            }
            _ => {
                return Err(Error::invalid(
                    &what,
                    "must be a method name or a table { name, method, set }",
                ));
            }
        };
        let label = format!("{what} ({})", entry.name);
        if entry.name.is_empty()
            || !entry
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.')
        {
            return Err(Error::invalid(
                format!("{what}.name"),
                format!("'{}': use letters, digits, '-', '_' or '.'", entry.name),
            ));
        }
        if out.iter().any(|e| e.name == entry.name) {
            return Err(Error::invalid(
                &label,
                "names an entry twice (give each a distinct `name`)",
            ));
        }
        // Applied one key at a time, so the error names the key at fault.
        let mut t = base.clone();
        for (k, val) in &entry.set {
            let kw = format!("{label}: set.\"{k}\"");
            if SWEEP_SET.contains(&k.as_str()) {
                return Err(Error::invalid(
                    kw,
                    "is set by the sweep itself (envs, methods, inits, episodes, repetitions)",
                ));
            }
            if entry.method.is_model_based() && extras.iter().any(|(x, _)| x == k) {
                return Err(Error::invalid(
                    kw,
                    "is swept in [sweep]: the swept values would replace it",
                ));
            }
            set_dotted(&mut t, k, val.clone()).map_err(|m| Error::invalid(&kw, m))?;
            let _: RunConfig = toml::Value::Table(own_init_options(t.clone()))
                .try_into()
                .map_err(|e: toml::de::Error| Error::invalid(&kw, e.message()))?;
        }
        out.push(entry);
    }
    Ok(out)
}

/// Refuses a grid whose cells (or their data summaries) would not fit in memory, before any is
/// enumerated: an absurd `repetitions` or `bins` is a one-line error naming the key.
fn check_grid_size(
    methods: &[MethodEntry],
    envs: &[String],
    inits: &[String],
    episodes: &[usize],
    extras: &[(String, Vec<toml::Value>)],
    repetitions: usize,
    bins: usize,
) -> Result<()> {
    use crate::limits;
    let combos = limits::product(
        "sweep",
        &extras.iter().map(|(_, v)| v.len() as u64).collect::<Vec<_>>(),
    )?;
    let model_entries = methods.iter().filter(|m| m.method.is_model_based()).count() as u64;
    let free_entries = methods.len() as u64 - model_entries;
    let per_rep = limits::product(
        "sweep",
        &[model_entries, inits.len() as u64, episodes.len() as u64, combos],
    )?
    .checked_add(free_entries)
    .ok_or_else(|| Error::invalid("sweep", "the grid is absurdly large"))?;
    let per_rep = limits::product("sweep", &[per_rep, envs.len() as u64])?;
    // A cell in memory: its coordinates, id and values (a few hundred bytes), and its id again in
    // `sweep.json`.
    let cells = limits::product("sweep.repetitions", &[per_rep, repetitions as u64])?;
    limits::check_product("sweep.repetitions", &[cells, 512])?;
    // Histograms: (descriptor dimensions + actions) × bins counts per model cell, held by every
    // running cell, written as JSON (about 12 bytes a count) and read back whole by `report`.
    let per_count = limits::sum(&[
        limits::product("sweep.bins", &[cells, 8])?,
        limits::product("sweep.bins", &[rayon::current_num_threads() as u64, 20])?,
    ]);
    limits::check_product("sweep.bins", &[bins as u64, 4, per_count])?;
    Ok(())
}
