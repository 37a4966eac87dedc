//! The grid: cells, their coordinates, ids and seeds, and each cell's resolved run configuration.

use super::spec::Sweep;
use crate::experiment::config::{CheckedRunConfig, RunConfig, own_init_options, set_dotted};
use crate::rng::derive_seed;
use crate::{Error, Result};

/// One cell of the grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Cell {
    /// Position in the grid order.
    pub index: usize,
    /// Folder name under `cells/`.
    pub id: String,
    /// Environment name.
    pub env: String,
    /// The `sweep.methods` entry's name.
    pub method: String,
    /// Position of that entry in `sweep.methods`.
    pub method_index: usize,
    /// Initializer name (`none` for a model-free method's cell).
    pub init: String,
    /// Budget: episodes of initial data (0 for a model-free method's cell).
    pub episodes: usize,
    /// Repetition, `0..repetitions`: cells of one repetition of every method are paired.
    pub repetition: usize,
    /// The other swept keys with this cell's value, in key order (none for a model-free cell).
    pub extras: Vec<(String, toml::Value)>,
    /// The cell's run seed.
    pub seed: u64,
}

impl Cell {
    /// Whether the cell learns a model (its method entry is `model`-based).
    pub fn model_based(&self, sw: &Sweep) -> bool {
        sw.methods[self.method_index].method.is_model_based()
    }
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

impl Sweep {
    pub(super) fn enumerate(&self) -> Vec<Cell> {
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
        for (mi, m) in self.methods.iter().enumerate() {
            for env in &self.envs {
                if !m.method.is_model_based() {
                    // A model-free method has no initializer, budget or model keys: one cell per
                    // repetition.
                    for rep in 0..self.repetitions {
                        let coord = format!("env={env};method={};rep={rep}", m.name);
                        cells.push(Cell {
                            index: cells.len(),
                            id: format!("{}-{}-r{rep}", slug(env), slug(&m.name)),
                            env: env.clone(),
                            method: m.name.clone(),
                            method_index: mi,
                            init: "none".into(),
                            episodes: 0,
                            repetition: rep,
                            extras: vec![],
                            seed: derive_seed(self.seed, fnv1a(&coord)),
                        });
                    }
                    continue;
                }
                // The plain `model` entry keeps the coordinates (so the seeds) and ids of a
                // sweep without `methods`; another model entry adds its name to both.
                let (mcoord, mid) = if m.is_plain_model() {
                    (String::new(), String::new())
                } else {
                    (format!("method={};", m.name), format!("{}-", slug(&m.name)))
                };
                for init in &self.inits {
                    for &ep in &self.episodes {
                        for combo in &combos {
                            for rep in 0..self.repetitions {
                                let mut coord =
                                    format!("env={env};{mcoord}init={init};episodes={ep};rep={rep}");
                                let mut id = format!("{}-{mid}{}-e{ep}", slug(env), slug(init));
                                for (k, v) in combo {
                                    coord.push_str(&format!(";{k}={}", value_text(v)));
                                    id.push_str(&format!("-{}", slug(&format!("{k}={}", value_text(v)))));
                                }
                                id.push_str(&format!("-r{rep}"));
                                cells.push(Cell {
                                    index: cells.len(),
                                    id,
                                    env: env.clone(),
                                    method: m.name.clone(),
                                    method_index: mi,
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
        }
        cells
    }

    /// The checked run configuration of a cell: the base, then its method entry's `set`, then
    /// the cell's environment, method, initializer, budget and swept values, and its seed.
    pub fn cell_config(&self, c: &Cell) -> Result<CheckedRunConfig> {
        self.cell_config_with(c, true)
    }

    /// [`Sweep::cell_config`], with or without the method entry's `set` (to tell whether a
    /// failure comes from it).
    fn cell_config_with(&self, c: &Cell, with_set: bool) -> Result<CheckedRunConfig> {
        let m = &self.methods[c.method_index];
        let mut t = self.base.clone();
        let what = || format!("cell {} ({})", c.index, c.id);
        let mut set =
            |k: &str, v: toml::Value| set_dotted(&mut t, k, v).map_err(|e| Error::invalid(what(), e));
        if with_set {
            for (k, v) in &m.set {
                set(k, v.clone())?;
            }
        }
        set("env.name", toml::Value::String(c.env.clone()))?;
        set("loop.method", toml::Value::String(m.method.name().into()))?;
        if m.method.is_model_based() {
            set("init.method", toml::Value::String(c.init.clone()))?;
            set("init.episodes", toml::Value::Integer(c.episodes as i64))?;
            for (k, v) in &c.extras {
                set(k, v.clone())?;
            }
        }
        let mut cfg: RunConfig = toml::Value::Table(own_init_options(t))
            .try_into()
            .map_err(|e: toml::de::Error| Error::invalid(what(), e.message()))?;
        cfg.seed = c.seed;
        cfg.check().map_err(|e| {
            // Named by the sweep key that gave the offending value.
            let key = match &e {
                Error::Invalid { what, .. } | Error::Context { what, .. } => what.as_str(),
                _ => "",
            };
            let from_set = with_set
                && !m.set.is_empty()
                && (m.set.iter().any(|(k, _)| key.starts_with(k.as_str()))
                    || self.cell_config_with(c, false).is_ok());
            let key = if key.starts_with("env.name") {
                "sweep.envs".to_string()
            } else if from_set {
                format!("sweep.methods[{}] ({})", c.method_index, m.name)
            } else if key.starts_with("init.method") {
                "sweep.inits".to_string()
            } else if key.starts_with("init.episodes") || key.starts_with("loop.real_budget") {
                if m.method.is_model_based() {
                    "sweep.episodes".to_string()
                } else {
                    format!("sweep.methods[{}] ({})", c.method_index, m.name)
                }
            } else {
                "sweep".to_string()
            };
            Error::context(format!("{key} (cell {})", c.id), e)
        })
    }

    /// The swept keys beyond env/init/episodes/repetition, in column order.
    pub fn extra_keys(&self) -> Vec<String> {
        self.extras.iter().map(|(k, _)| k.clone()).collect()
    }
}

/// The identity of a cell's result: mbns version, environment revision, a CRC-32 of the cell's
/// resolved configuration and, for a model cell, what its test trajectories are.
pub fn cell_identity(sw: &Sweep, cell: &Cell) -> Result<String> {
    let cfg = sw.cell_config(cell)?;
    let env = crate::env::make(&cfg.cfg.env.name)?;
    let test = match sw.test_ids.get(&cell.env) {
        Some(t) if cell.model_based(sw) => format!(", test set {t}"),
        _ => String::new(),
    };
    Ok(format!(
        "mbns {}, {} revision {}, config crc32 {:08x}{test}",
        env!("CARGO_PKG_VERSION"),
        env.name(),
        env.revision(),
        crc32fast::hash(cfg.cfg.to_toml().as_bytes())
    ))
}

#[cfg(test)]
mod tests {
    use std::collections::{BTreeMap, BTreeSet};
    use std::path::Path;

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
    fn methods_default_keeps_cells_and_model_free_entries_add_one_cell_per_repetition() {
        let plain = sweep("episodes = [5, 10]\nrepetitions = 2\n\"model.members\" = [2, 3]\n");
        let explicit =
            sweep("episodes = [5, 10]\nrepetitions = 2\n\"model.members\" = [2, 3]\nmethods = [\"model\"]\n");
        assert_eq!(plain.cells, explicit.cells, "ids, seeds and order");
        for c in &plain.cells {
            assert_eq!(plain.cell_config(c).unwrap(), explicit.cell_config(c).unwrap());
            assert_eq!(
                cell_identity(&plain, c).unwrap(),
                cell_identity(&explicit, c).unwrap()
            );
        }
        let m = sweep(
            "episodes = [5, 10]\nrepetitions = 2\n\"model.members\" = [2, 3]\n\
             methods = [\"model\", \"random-policies\", { name = \"ns-10-20\", method = \"real-ns\", \
             set = { \"ns.mu\" = 10, \"ns.lambda\" = 20, \"loop.real_budget\" = 300 } }]\n",
        );
        // Model cells first, unchanged; then 2 repetitions of each model-free entry.
        assert_eq!(m.cells.len(), plain.cells.len() + 4);
        assert_eq!(&m.cells[..plain.cells.len()], &plain.cells[..]);
        let free: Vec<&Cell> = m.cells[plain.cells.len()..].iter().collect();
        let ids: Vec<&str> = free.iter().map(|c| c.id.as_str()).collect();
        assert_eq!(
            ids,
            [
                "redundant_arm-random-policies-r0",
                "redundant_arm-random-policies-r1",
                "redundant_arm-ns-10-20-r0",
                "redundant_arm-ns-10-20-r1"
            ]
        );
        let cfg = m.cell_config(free[2]).unwrap().cfg;
        assert_eq!(cfg.loop_.method, crate::experiment::Method::RealNs);
        assert_eq!(
            (cfg.ns.mu, cfg.ns.lambda, cfg.loop_.real_budget),
            (10, 20, Some(300))
        );
        // The swept model key does not apply to model-free cells: the base's value.
        assert_eq!(cfg.model.members, crate::model::TrainConfig::default().members);
        assert_eq!(free[2].repetition, 0);
        let seeds: BTreeSet<u64> = m.cells.iter().map(|c| c.seed).collect();
        assert_eq!(seeds.len(), m.cells.len(), "distinct seeds");
        // A second model entry is named in its cells' ids and coordinates.
        let two = sweep(
            "methods = [\"model\", { name = \"warm\", method = \"model\", set = { \"loop.warm_start\" = true } }]\n",
        );
        assert_eq!(two.cells.len(), 4);
        assert_eq!(two.cells[2].id, "redundant_arm-warm-random-actions-e10-r0");
        assert_ne!(two.cells[2].seed, two.cells[0].seed);
        assert!(two.cell_config(&two.cells[2]).unwrap().cfg.loop_.warm_start);
        assert!(!two.cell_config(&two.cells[0]).unwrap().cfg.loop_.warm_start);
    }

    #[test]
    fn bad_method_entries_name_the_key() {
        let err = |extra: &str| {
            Sweep::from_toml(&format!("{BASE}{extra}"), Path::new("."))
                .unwrap_err()
                .to_string()
        };
        let e = err("methods = [{ method = \"real-ns\", set = { \"ns.muu\" = 3 } }]\n");
        assert!(e.contains("sweep.methods[0] (real-ns): set.\"ns.muu\""), "{e}");
        let e = err("methods = [\"model\", \"real\"]\n");
        assert!(e.contains("sweep.methods[1]") && e.contains("'real'"), "{e}");
        let e = err("methods = [\"real-ns\", \"real-ns\"]\n");
        assert!(e.contains("twice"), "{e}");
        let e = err("methods = [{ method = \"random-policies\", set = { \"loop.method\" = \"model\" } }]\n");
        assert!(e.contains("set.\"loop.method\""), "{e}");
        let e = err(
            "\"model.members\" = [2]\nmethods = [{ name = \"m\", method = \"model\", set = { \"model.members\" = 3 } }]\n",
        );
        assert!(e.contains("is swept"), "{e}");
        let e = err("methods = [{ name = \"m\", method = \"model\", set = { \"model.hidden\" = [0] } }]\n");
        assert!(e.starts_with("sweep.methods[0] (m)"), "{e}");
        let e = err("methods = [{ method = \"real-ns\", set = { \"loop.real_budget\" = 2 } }]\n");
        assert!(
            e.starts_with("sweep.methods[0] (real-ns)") && e.contains("ns.mu"),
            "{e}"
        );
    }
}
