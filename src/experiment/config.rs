//! The configuration of a model-based NS run (`mbns run CONFIG.toml`).
//!
//! The serde structs are the unchecked parameters, every field defaulted to the study's setting;
//! [`RunConfig::check`] validates them (naming the key) and resolves what depends on the
//! environment. Unknown keys are errors.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::init::InitMethod;
use crate::model::{Propagation, TrainConfig};
use crate::ns::NsConfig;
use crate::{Error, Result};

/// Everything a run needs.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunConfig {
    /// The run seed; every component derives its own from it.
    pub seed: u64,
    pub env: EnvSection,
    pub init: InitSection,
    /// The ensemble and its training (protocol.md defaults).
    pub model: TrainConfig,
    /// Novelty Search on the model; `ns.generations` is the number of generations of each search.
    pub ns: NsConfig,
    #[serde(rename = "loop")]
    pub loop_: LoopSection,
    pub eval: EvalSection,
}

/// `[env]`
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EnvSection {
    /// Registry name (`mbns envs`).
    pub name: String,
}

impl Default for EnvSection {
    fn default() -> Self {
        Self {
            name: "redundant_arm".into(),
        }
    }
}

/// `[init]`: how the first model's data is gathered. In TOML, `method = "<name>"` with the
/// method's own options in `[init.options]` (an option of another method is an error).
#[derive(Debug, Clone, PartialEq)]
pub struct InitSection {
    /// The initializer and its options (`method`, `[init.options]`).
    pub method: InitMethod,
    /// Episodes of real data (counted as real evaluations).
    pub episodes: usize,
}

impl Default for InitSection {
    fn default() -> Self {
        Self {
            method: InitMethod::default(),
            episodes: 10,
        }
    }
}

/// `[init]` as written: the method's name and its options as a table.
#[derive(Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
struct InitToml {
    method: String,
    episodes: usize,
    options: toml::Table,
}

impl Default for InitToml {
    fn default() -> Self {
        let d = InitSection::default();
        Self {
            method: d.method.name().into(),
            episodes: d.episodes,
            options: toml::Table::new(),
        }
    }
}

impl Serialize for InitSection {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        InitToml {
            method: self.method.name().into(),
            episodes: self.episodes,
            options: self.method.options_table(),
        }
        .serialize(s)
    }
}

impl<'de> Deserialize<'de> for InitSection {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let raw = InitToml::deserialize(d)?;
        let method = InitMethod::from_parts(&raw.method, &raw.options).map_err(|e| {
            serde::de::Error::custom(match e {
                // Keys in this file's terms: `init.options.beta`.
                Error::Invalid { what, msg } => {
                    format!("{}: {msg}", what.replacen("init.", "init.options.", 1))
                }
                e => format!("init.method: {e}"),
            })
        })?;
        Ok(Self {
            method,
            episodes: raw.episodes,
        })
    }
}

/// Which individuals of a search on the model go to the real environment; each names one
/// [`TransferRule`](super::transfer::TransferRule) implementation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Transfer {
    /// Every member of the model archive.
    Archive,
    /// The `n_transfer` most novel members of the model archive.
    MostNovel,
    /// `n_transfer` candidates picked one at a time, each the most novel against every real
    /// evaluation so far plus the earlier picks (DA-QD's choice, aimed at the real gaps).
    Greedy,
    /// `n_transfer` candidates, one per cell of the real coverage grid that no real evaluation
    /// reached yet, surest cells first (see [`EmptyCells`](super::transfer::EmptyCells)).
    EmptyCells,
}

/// Where each search on the model starts and what its novelty is measured against
/// (`loop.search`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Search {
    /// The study's: Novelty Search on the model from uniform genomes, its own archive.
    #[default]
    Ns,
    /// DA-QD's imagination: the population starts as the real controllers (the most novel of
    /// them), novelty is scored against every real descriptor plus what was imagined, and the
    /// `loop.imagine_add` most novel offspring of each generation become transfer candidates.
    /// Uses `ns.mu`, `ns.lambda`, `ns.generations`, `ns.k` and `ns.mutation`.
    Imagine,
}

/// How a run spends its real evaluations (`loop.method`); every method runs on the same engine
/// and produces the same outputs and metrics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Model-based NS: bootstrap, search on the model, transfer, retrain.
    #[default]
    Model,
    /// Novelty Search on the real system (`[ns]` settings); one generation per iteration.
    RealNs,
    /// `loop.batch` fresh random controllers per iteration.
    RandomPolicies,
    /// `loop.batch` fresh random action sequences per iteration.
    RandomActions,
}

impl Method {
    /// The name used in configurations.
    pub fn name(self) -> &'static str {
        match self {
            Method::Model => "model",
            Method::RealNs => "real-ns",
            Method::RandomPolicies => "random-policies",
            Method::RandomActions => "random-actions",
        }
    }

    /// Whether the method learns a model (and uses `[init]`, `[model]` and the transfer rule).
    pub fn is_model_based(self) -> bool {
        self == Method::Model
    }
}

/// `[loop]`: the model-based NS loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LoopSection {
    /// How real evaluations are spent: `model`, `real-ns`, `random-policies`, `random-actions`.
    pub method: Method,
    /// Refinement iterations after the bootstrap search. 0 is the study's setting: bootstrap,
    /// one search on the model, its archive evaluated on the real environment.
    pub iterations: usize,
    /// Which individuals to evaluate for real after each search.
    pub transfer: Transfer,
    /// How many for `most-novel` and `greedy`.
    pub n_transfer: usize,
    /// Nearest neighbours in `greedy`'s novelty.
    pub transfer_k: usize,
    /// How each search on the model starts: `ns` (the study's) or `imagine`.
    pub search: Search,
    /// Offspring of each generation of an `imagine` search that become candidates.
    pub imagine_add: usize,
    /// `imagine` only: correct each predicted descriptor by the model's error on the real
    /// controller its lineage started from (`model(child) + real(ancestor) − model(ancestor)`).
    pub anchor: bool,
    /// Leave out of the training data the last transition of an episode that ended before the
    /// horizon on a move refused outright (next observation = observation: the arm stayed where
    /// it was): it shows the termination rule, which the search applies itself
    /// (`model_termination`), not the dynamics. Catches and half-done moves stay.
    pub drop_refused_end: bool,
    /// Leave out the last transition of *every* episode that ended before the horizon (implies
    /// `drop_refused_end`): the arm's moves refused at their second substep are half moves, which
    /// a model of the arm's second differences (`model.history`) cannot fit.
    pub drop_early_end: bool,
    /// Retrain every this many iterations (1: after every iteration).
    pub retrain_every: usize,
    /// Warm-start retraining from the current weights instead of from scratch.
    pub warm_start: bool,
    /// Cap on real evaluations (episodes, including the initial data); `None`: no cap.
    pub real_budget: Option<usize>,
    /// How the ensemble predicts the next state during the search.
    pub propagation: Propagation,
    /// Stop rollouts on the model where the environment's termination rules, applied to the
    /// predicted observations, would stop the real system (an illegal arm move, a catch).
    pub model_termination: bool,
    /// Repair each predicted observation where the environment knows how its entries are tied
    /// (the arm: the end effector recomputed from the predicted joint angles), during the search.
    pub model_projection: bool,
    /// Real evaluations per iteration of the random methods.
    pub batch: usize,
    /// Checkpoint every this many iterations (and after the last); unset: every iteration for
    /// `model`, and for the model-free methods (whose iterations are cheap next to writing their
    /// archive) whenever the time since the last checkpoint is at least 20 times what writing it
    /// took, so that writing stays under 5 % of the run ([`CheckpointRule::TimeShare`]).
    pub checkpoint_every: Option<usize>,
}

impl LoopSection {
    /// Which episode ends the training data leaves out.
    pub fn end_drop(&self) -> crate::data::EndDrop {
        use crate::data::EndDrop;
        if self.drop_early_end {
            EndDrop::Early
        } else if self.drop_refused_end {
            EndDrop::Refused
        } else {
            EndDrop::Keep
        }
    }
}

impl Default for LoopSection {
    fn default() -> Self {
        Self {
            iterations: 0,
            transfer: Transfer::Archive,
            n_transfer: 50,
            transfer_k: 1,
            search: Search::Ns,
            imagine_add: 10,
            anchor: false,
            drop_refused_end: false,
            drop_early_end: false,
            retrain_every: 1,
            warm_start: false,
            real_budget: None,
            propagation: Propagation::Mean,
            model_termination: false,
            model_projection: false,
            method: Method::Model,
            batch: 10,
            checkpoint_every: None,
        }
    }
}

/// `[eval]`: prediction errors reported per iteration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalSection {
    /// n-step horizons (the full horizon is always added).
    pub horizons: Vec<usize>,
    /// A fixed set of real test trajectories (rollout or study layout, e.g. a real NS archive
    /// from `mbns ns`), relative to the configuration file. Each iteration's model is measured on
    /// them too, the same policies every time: descriptor error and prediction errors, free of
    /// the selection effect of measuring on what the search just chose. Not counted as real
    /// evaluations; unset: no test set.
    pub test: Option<PathBuf>,
    /// Cells per descriptor dimension of the grid `real_coverage` (coverage of every real
    /// evaluation so far) is measured on; unset: 10 in 2-D (the arms), 5 in 3-D (ball in cup).
    /// Coarser than `ns.coverage_cells`, so that it means something at small budgets.
    pub coverage_cells: Option<usize>,
}

impl Default for EvalSection {
    fn default() -> Self {
        Self {
            horizons: vec![1, 20],
            test: None,
            coverage_cells: None,
        }
    }
}

/// A configuration that passed [`RunConfig::check`].
#[derive(Debug, Clone, PartialEq)]
pub struct CheckedRunConfig {
    pub cfg: RunConfig,
    pub ns: crate::ns::CheckedNsConfig,
    pub train: crate::model::CheckedTrainConfig,
    /// `eval.coverage_cells`, resolved.
    pub eval_cells: usize,
    /// `loop.checkpoint_every`, resolved.
    pub checkpoint_every: CheckpointRule,
}

/// When a run writes a checkpoint (besides after its last iteration).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CheckpointRule {
    /// After every this many iterations.
    Every(usize),
    /// Once the time since the last checkpoint is at least [`CheckpointRule::SHARE`] times what
    /// writing it took: writing then takes at most 1 / (1 + SHARE) ≈ 4.8 % of the run. Where the
    /// checkpoints fall depends on timing, what a resume gives does not.
    TimeShare,
}

impl CheckpointRule {
    /// Work per unit of checkpoint writing under [`CheckpointRule::TimeShare`].
    pub const SHARE: u32 = 20;

    /// Whether a checkpoint is due after `done` finished iterations, `since` the last one was
    /// written, which took `took` (`None`: none written yet).
    pub fn due(self, done: usize, since: std::time::Duration, took: Option<std::time::Duration>) -> bool {
        match self {
            CheckpointRule::Every(k) => done.is_multiple_of(k),
            CheckpointRule::TimeShare => took.is_none_or(|w| since >= w * Self::SHARE),
        }
    }
}

/// Default `eval.coverage_cells` for descriptors of `bd_dim` dimensions.
pub fn default_eval_cells(bd_dim: usize) -> usize {
    match bd_dim {
        1 => 20,
        2 => 10,
        _ => 5,
    }
}

impl RunConfig {
    /// Reads and parses `path`; errors name the file and the key.
    /// Relative file names in it (`eval.test`) are resolved against the file's folder.
    pub fn from_file(path: &Path) -> Result<Self> {
        Self::from_file_with(path, &[])
    }

    /// [`RunConfig::from_file`], then the `--set key=value` overrides `sets` applied in order
    /// (see [`apply_set`]), each validated as the file is: an unknown key or a bad value is an
    /// error naming it.
    pub fn from_file_with(path: &Path, sets: &[String]) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let mut cfg = Self::from_toml(&text).map_err(|msg| Error::bad_file(path, msg))?;
        if !sets.is_empty() {
            let mut t: toml::Table = toml::from_str(&text).map_err(|e| Error::bad_file(path, e.message()))?;
            apply_sets(&mut t, sets)?;
            cfg = toml::Value::Table(t)
                .try_into()
                .map_err(|e: toml::de::Error| Error::bad_file(path, e.message()))?;
        }
        if let Some(t) = &cfg.eval.test
            && t.is_relative()
        {
            let joined = path.parent().unwrap_or(Path::new(".")).join(t);
            cfg.eval.test = Some(std::path::absolute(&joined).unwrap_or(joined));
        }
        Ok(cfg)
    }

    /// The configuration a run folder's `config.toml` records. Folders written before the
    /// initializer's options were typed list every initializer's options; each keeps its own
    /// method's ([`own_init_options`]), as a sweep cell does.
    pub fn from_run_folder(dir: &Path) -> Result<Self> {
        let path = dir.join("config.toml");
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
        if let Ok(cfg) = Self::from_toml(&text) {
            return Ok(cfg);
        }
        let t: toml::Table = toml::from_str(&text).map_err(|e| Error::bad_file(&path, e.message()))?;
        toml::Value::Table(own_init_options(t))
            .try_into()
            .map_err(|e: toml::de::Error| Error::bad_file(&path, e.message()))
    }

    /// Parses TOML text; the error message names the key (and line) at fault.
    pub fn from_toml(text: &str) -> std::result::Result<Self, String> {
        toml::from_str(text).map_err(|e| {
            let Some(span) = e.span() else {
                return e.message().to_string();
            };
            let start = span.start.min(text.len());
            let line_no = text[..start].matches('\n').count() + 1;
            // The section and key the error points at, e.g. `ns.mu`.
            let section = text[..start]
                .lines()
                .rev()
                .find_map(|l| l.trim().strip_prefix('[').and_then(|l| l.strip_suffix(']')))
                .map(|s| format!("{s}."))
                .unwrap_or_default();
            let key = text
                .lines()
                .nth(line_no - 1)
                .and_then(|l| l.split_once('='))
                .map(|(k, _)| k.trim());
            match key {
                Some(k) if !k.starts_with('[') => format!("line {line_no}: {section}{k}: {}", e.message()),
                _ => format!("line {line_no}: {}", e.message()),
            }
        })
    }

    /// Validates every value against the environment; errors name the key.
    pub fn check(&self) -> Result<CheckedRunConfig> {
        let env = crate::env::make(&self.env.name).map_err(|e| Error::context("env.name", e))?;
        // Option errors name their key in this file's terms (`init.options.beta`), not the method.
        self.init.method.check().map_err(|e| match e {
            Error::Invalid { what, msg } => Error::invalid(what.replacen("init.", "init.options.", 1), msg),
            e => e,
        })?;
        if self.init.episodes == 0 {
            return Err(Error::invalid("init.episodes", "must be at least 1"));
        }
        let train = self.model.check()?;
        let ns = self.ns.check(env.bd_dim())?;
        let l = &self.loop_;
        if l.retrain_every == 0 {
            return Err(Error::invalid("loop.retrain_every", "must be at least 1"));
        }
        if matches!(
            l.transfer,
            Transfer::MostNovel | Transfer::Greedy | Transfer::EmptyCells
        ) && l.n_transfer == 0
        {
            return Err(Error::invalid(
                "loop.n_transfer",
                "must be at least 1 with transfer = \"most-novel\", \"greedy\" or \"empty-cells\"",
            ));
        }
        if l.transfer_k == 0 {
            return Err(Error::invalid("loop.transfer_k", "must be at least 1"));
        }
        if l.search == Search::Imagine && l.imagine_add == 0 {
            return Err(Error::invalid("loop.imagine_add", "must be at least 1"));
        }
        if l.anchor && l.search != Search::Imagine {
            return Err(Error::invalid(
                "loop.anchor",
                "needs search = \"imagine\" (a lineage needs a real ancestor)",
            ));
        }
        if l.batch == 0 {
            return Err(Error::invalid("loop.batch", "must be at least 1"));
        }
        if l.checkpoint_every == Some(0) {
            return Err(Error::invalid("loop.checkpoint_every", "must be at least 1"));
        }
        if l.method == Method::RealNs
            && let Some(b) = l.real_budget
            && b < self.ns.mu
        {
            return Err(Error::invalid(
                "loop.real_budget",
                format!(
                    "{b} is less than the initial population of real-ns (ns.mu = {})",
                    self.ns.mu
                ),
            ));
        }
        if l.method.is_model_based()
            && let Some(b) = l.real_budget
            && b <= self.init.episodes
        {
            return Err(Error::invalid(
                "loop.real_budget",
                format!(
                    "{b} leaves nothing after the {} initial episodes",
                    self.init.episodes
                ),
            ));
        }
        if self.eval.horizons.iter().any(|&h| h == 0 || h > env.horizon()) {
            return Err(Error::invalid(
                "eval.horizons",
                format!("{:?}: each must be in 1..={}", self.eval.horizons, env.horizon()),
            ));
        }
        if let Some(p) = &self.eval.test {
            super::test_set::read_test_set(p, env.as_ref()).map_err(|e| Error::context("eval.test", e))?;
        }
        let eval_cells = match self.eval.coverage_cells {
            Some(0) => return Err(Error::invalid("eval.coverage_cells", "must be at least 1")),
            Some(c) if (c as f64).powi(env.bd_dim() as i32) > 1e8 => {
                return Err(Error::invalid(
                    "eval.coverage_cells",
                    format!("{c}^{} cells is too many", env.bd_dim()),
                ));
            }
            Some(c) => c,
            None => default_eval_cells(env.bd_dim()),
        };
        let checkpoint_every = match l.checkpoint_every {
            Some(k) => CheckpointRule::Every(k),
            None if l.method.is_model_based() => CheckpointRule::Every(1),
            None => CheckpointRule::TimeShare,
        };
        Ok(CheckedRunConfig {
            cfg: self.clone(),
            ns,
            train,
            eval_cells,
            checkpoint_every,
        })
    }

    /// The configuration as TOML, every default written out.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_else(|e| format!("# cannot serialise the configuration: {e}\n"))
    }
}

/// Sets the dotted `key` of `t` to `v`, creating tables on the way.
pub fn set_dotted(t: &mut toml::Table, key: &str, v: toml::Value) -> std::result::Result<(), String> {
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err("an empty part in the key".into());
    }
    let mut cur = t;
    for p in &parts[..parts.len() - 1] {
        let e = cur
            .entry(p.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        cur = e.as_table_mut().ok_or_else(|| format!("'{p}' is not a table"))?;
    }
    cur.insert(parts[parts.len() - 1].to_string(), v);
    Ok(())
}

/// `t` with `[init.options]` cut to the options of `t`'s `init.method` (its default when unset):
/// a sweep's base holds the options of all its `inits`, and each cell keeps its own method's.
/// Keys that are no initializer's option stay, for the parse to refuse them by name.
pub fn own_init_options(mut t: toml::Table) -> toml::Table {
    let Some(toml::Value::Table(init)) = t.get_mut("init") else {
        return t;
    };
    let name = match init.get("method") {
        Some(toml::Value::String(m)) => m.clone(),
        _ => InitMethod::default().name().to_string(),
    };
    let Some(own) = crate::init::REGISTRY
        .iter()
        .find(|e| e.name == name)
        .map(|e| (e.default)().options_table())
    else {
        return t;
    };
    if let Some(toml::Value::Table(opts)) = init.get_mut("options") {
        opts.retain(|k, _| own.contains_key(k) || !is_init_option(k));
    }
    t
}

/// Whether `key` is an option of some initializer.
pub fn is_init_option(key: &str) -> bool {
    crate::init::REGISTRY
        .iter()
        .any(|e| (e.default)().options_table().contains_key(key))
}

/// Applies the `--set` overrides `sets` to a configuration table in order, each validated as
/// the file is (a sweep file's `[sweep]` table aside): an unknown key or a bad value is an error
/// naming the `--set` that made it.
pub fn apply_sets(t: &mut toml::Table, sets: &[String]) -> Result<()> {
    for set in sets {
        let key = apply_set(t, set)?;
        let mut run = t.clone();
        // A sweep file's base is a run configuration once its own `[sweep]` table is aside.
        if run.remove("sweep").is_some() {
            run = own_init_options(run);
        }
        toml::Value::Table(run).try_into::<RunConfig>().map_err(|e| {
            // Errors of `[init]` already name their key.
            let m = e.message();
            let m = m.strip_prefix(&format!("{key}: ")).unwrap_or(m);
            Error::invalid(format!("--set {key}"), m)
        })?;
    }
    Ok(())
}

/// Applies one `--set key=value` to a configuration table and returns the key. The value is
/// TOML (`7`, `[200, 200]`, `"real-ns"`, `true`); a bare word that is not TOML is read as a
/// string (`loop.method=real-ns`).
pub fn apply_set(t: &mut toml::Table, set: &str) -> Result<String> {
    let (key, value) = set
        .split_once('=')
        .ok_or_else(|| Error::invalid(format!("--set '{set}'"), "expected KEY=VALUE"))?;
    let (key, value) = (key.trim(), value.trim());
    if key.is_empty()
        || !key
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '.' || c == '-')
    {
        return Err(Error::invalid(
            format!("--set '{set}'"),
            "expected KEY=VALUE with a dotted key",
        ));
    }
    let v = match toml::from_str::<toml::Table>(&format!("v = {value}")) {
        Ok(mut one) => one.remove("v").unwrap_or(toml::Value::String(value.into())),
        Err(_) if !value.is_empty() && !value.contains(['"', '\'', '[', ']', '{', '}', '=']) => {
            toml::Value::String(value.into())
        }
        Err(e) => {
            return Err(Error::invalid(
                format!("--set {key}"),
                format!("'{value}' is not a TOML value: {}", e.message()),
            ));
        }
    };
    set_dotted(t, key, v).map_err(|m| Error::invalid(format!("--set {key}"), m))?;
    Ok(key.to_string())
}

/// The default configuration with a comment per section, for `mbns run --print-config`.
pub fn annotated(cfg: &RunConfig) -> String {
    let body = cfg.to_toml();
    let mut out = String::from(
        "# mbns run configuration. Every key is shown with its value; delete what you keep at default.\n\
         # seed: the run seed; every component derives its own seed from it.\n",
    );
    for line in body.lines() {
        let note = match line.trim() {
            "[env]" => Some("# The real environment (`mbns envs` lists them)."),
            "[init]" => Some(
                "# The initializer that gathers the first model's data; episodes count as real evaluations.",
            ),
            "[init.options]" => Some(
                "# The method's own options (`mbns gather --opt` takes the same keys); another method's is an error.",
            ),
            "[model]" => Some("# The probabilistic ensemble and its training (protocol.md defaults)."),
            "[ns]" => Some(
                "# Novelty Search on the model: mu, lambda, generations per search, k, archive, mutation.",
            ),
            "[loop]" => Some(
                "# The loop: method = model (MB-NS), real-ns, random-policies or random-actions (batch per iteration);\n\
                 # iterations = 0 is the study (bootstrap, search on the model, evaluate the archive).",
            ),
            "[eval]" => Some(
                "# Prediction-error horizons reported each iteration (the full horizon is always added).",
            ),
            _ => None,
        };
        if let Some(n) = note {
            out.push('\n');
            out.push_str(n);
            out.push('\n');
        }
        out.push_str(line);
        out.push('\n');
        // Optional keys have no TOML value when unset: show them commented out.
        let optional = match line.trim() {
            "[model]" => Some((
                "max_epochs",
                "# max_epochs = 100          # unset: no cap on epochs",
            )),
            "[ns]" => Some((
                "coverage_cells",
                "# coverage_cells = 50       # unset: 50 per dimension in 2-D, 20 in 3-D",
            )),
            "[loop]" => Some((
                "real_budget",
                "# real_budget = 400         # unset: no cap on real evaluations\n\
                 # checkpoint_every = 10     # unset: 1 for method = \"model\"; model-free: writing kept under 5 % of the run",
            )),
            "[eval]" => Some((
                "test",
                "# test = \"../archives/redundant_arm/archive.npz\"   # fixed real test trajectories; unset: none\n\
                 # coverage_cells = 10       # real_coverage grid; unset: 10 per dimension in 2-D, 5 in 3-D",
            )),
            _ => None,
        };
        if let Some((key, text)) = optional
            && !body
                .lines()
                .any(|l| l.trim_start().starts_with(&format!("{key} =")))
        {
            out.push_str(text);
            out.push('\n');
        }
    }
    out
}

/// Where the outputs of a run go: `--out`, else `runs/<config file stem>`.
pub fn default_out_dir(config_path: &Path) -> PathBuf {
    let stem = config_path.file_stem().and_then(|s| s.to_str()).unwrap_or("run");
    PathBuf::from("runs").join(stem)
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;

    #[test]
    fn a_run_folder_from_before_typed_options_is_read_with_its_own_options() {
        let dir = tempfile::tempdir().unwrap();
        // An older build wrote every initializer's options into the resolved configuration.
        let old = "seed = 3\n[env]\nname = \"redundant_arm\"\n[init]\nmethod = \"random-actions\"\n\
                   [init.options]\nrepeat = 2\nbeta = 1.0\n";
        std::fs::write(dir.path().join("config.toml"), old).unwrap();
        assert!(
            RunConfig::from_toml(old)
                .unwrap_err()
                .contains("init.options.beta")
        );
        let cfg = RunConfig::from_run_folder(dir.path()).unwrap();
        assert_eq!(cfg.seed, 3);
        assert_eq!(cfg.init.method.name(), "random-actions");
        assert!(cfg.to_toml().contains("repeat = 2") && !cfg.to_toml().contains("beta ="));
        // What is wrong for every initializer is still refused by name.
        let bad = old.replace("beta = 1.0", "bogus = 1");
        std::fs::write(dir.path().join("config.toml"), bad).unwrap();
        let e = RunConfig::from_run_folder(dir.path()).unwrap_err().to_string();
        assert!(e.contains("bogus"), "{e}");
    }

    #[test]
    fn checkpoint_rules() {
        let ms = Duration::from_millis;
        let every = CheckpointRule::Every(3);
        assert!(every.due(3, ms(0), Some(ms(1000))) && every.due(6, ms(0), None));
        assert!(!every.due(4, ms(100_000), Some(ms(1))));
        let share = CheckpointRule::TimeShare;
        assert!(share.due(1, ms(0), None), "the first checkpoint is due at once");
        assert!(!share.due(7, ms(199), Some(ms(10))));
        assert!(share.due(7, ms(200), Some(ms(10))));
        // A model-free run of 2000 iterations of 3 ms whose checkpoints cost 25 ms each (the
        // random methods' measured shape): writing stays under 5 % of the whole.
        let (mut total, mut since, mut took, mut writing) = (ms(0), ms(0), None, ms(0));
        for done in 1..=2000 {
            total += ms(3);
            since += ms(3);
            if share.due(done, since, took) {
                let w = ms(25);
                total += w;
                writing += w;
                took = Some(w);
                since = ms(0);
            }
        }
        let f = writing.as_secs_f64() / total.as_secs_f64();
        assert!(f < 0.05 && f > 0.04, "{f}");
    }

    #[test]
    fn checkpoint_default_by_method() {
        let rule = |method: Method, every: Option<usize>| {
            let mut c = RunConfig::default();
            c.loop_.method = method;
            c.loop_.checkpoint_every = every;
            c.check().unwrap().checkpoint_every
        };
        assert_eq!(rule(Method::Model, None), CheckpointRule::Every(1));
        for m in [Method::RealNs, Method::RandomPolicies, Method::RandomActions] {
            assert_eq!(rule(m, None), CheckpointRule::TimeShare);
            assert_eq!(rule(m, Some(7)), CheckpointRule::Every(7));
        }
    }
}
