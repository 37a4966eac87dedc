//! The configuration of a model-based NS run (`mbns run CONFIG.toml`).
//!
//! The serde structs are the unchecked parameters, every field defaulted to the study's setting;
//! [`RunConfig::check`] validates them (naming the key) and resolves what depends on the
//! environment. Unknown keys are errors.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::init::InitParams;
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

/// `[init]`: how the first model's data is gathered.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InitSection {
    /// random-actions, random-policies, rarph, brownian, colored-noise, levy.
    pub method: String,
    /// Episodes of real data (counted as real evaluations).
    pub episodes: usize,
    /// The initializer's parameters (`[init.options]`).
    pub options: InitParams,
}

impl Default for InitSection {
    fn default() -> Self {
        Self {
            method: "random-actions".into(),
            episodes: 10,
            options: InitParams::default(),
        }
    }
}

/// Which individuals of a search on the model go to the real environment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Transfer {
    /// Every member of the model archive.
    Archive,
    /// The `n_transfer` most novel members of the model archive.
    MostNovel,
}

/// `[loop]`: the model-based NS loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LoopSection {
    /// Refinement iterations after the bootstrap search. 0 is the study's setting: bootstrap,
    /// one search on the model, its archive evaluated on the real environment.
    pub iterations: usize,
    /// Which individuals to evaluate for real after each search.
    pub transfer: Transfer,
    /// How many for `most-novel`.
    pub n_transfer: usize,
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
}

impl Default for LoopSection {
    fn default() -> Self {
        Self {
            iterations: 0,
            transfer: Transfer::Archive,
            n_transfer: 50,
            retrain_every: 1,
            warm_start: false,
            real_budget: None,
            propagation: Propagation::Mean,
            model_termination: false,
            model_projection: false,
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
}

impl Default for EvalSection {
    fn default() -> Self {
        Self {
            horizons: vec![1, 20],
            test: None,
        }
    }
}

/// A configuration that passed [`RunConfig::check`].
#[derive(Debug, Clone, PartialEq)]
pub struct CheckedRunConfig {
    pub cfg: RunConfig,
    pub ns: crate::ns::CheckedNsConfig,
    pub train: crate::model::CheckedTrainConfig,
}

impl RunConfig {
    /// Reads and parses `path`; errors name the file and the key.
    /// Relative file names in it (`eval.test`) are resolved against the file's folder.
    pub fn from_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let mut cfg = Self::from_toml(&text).map_err(|msg| Error::bad_file(path, msg))?;
        if let Some(t) = &cfg.eval.test
            && t.is_relative()
        {
            let joined = path.parent().unwrap_or(Path::new(".")).join(t);
            cfg.eval.test = Some(std::path::absolute(&joined).unwrap_or(joined));
        }
        Ok(cfg)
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
        let env = crate::env::make(&self.env.name).map_err(|e| Error::invalid("env.name", e.to_string()))?;
        // Option errors name their key in this file's terms (`init.options.beta`), not the method.
        self.init.options.check().map_err(|e| match e {
            Error::Invalid { what, msg } => Error::invalid(what.replacen("init.", "init.options.", 1), msg),
            e => e,
        })?;
        crate::init::make(&self.init.method, &self.init.options)
            .map_err(|e| Error::invalid("init.method", e.to_string()))?;
        if self.init.episodes == 0 {
            return Err(Error::invalid("init.episodes", "must be at least 1"));
        }
        let train = self.model.check()?;
        let ns = self.ns.check(env.bd_dim())?;
        let l = &self.loop_;
        if l.retrain_every == 0 {
            return Err(Error::invalid("loop.retrain_every", "must be at least 1"));
        }
        if l.transfer == Transfer::MostNovel && l.n_transfer == 0 {
            return Err(Error::invalid(
                "loop.n_transfer",
                "must be at least 1 with transfer = \"most-novel\"",
            ));
        }
        if let Some(b) = l.real_budget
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
            super::run::read_test_set(p, env.as_ref())
                .map_err(|e| Error::invalid("eval.test", e.to_string()))?;
        }
        Ok(CheckedRunConfig {
            cfg: self.clone(),
            ns,
            train,
        })
    }

    /// The configuration as TOML, every default written out.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_else(|e| format!("# cannot serialise the configuration: {e}\n"))
    }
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
                "# Initializer parameters: repeat (random actions hold), rarph_fraction, beta (coloured noise), ...",
            ),
            "[model]" => Some("# The probabilistic ensemble and its training (protocol.md defaults)."),
            "[ns]" => Some(
                "# Novelty Search on the model: mu, lambda, generations per search, k, archive, mutation.",
            ),
            "[loop]" => Some(
                "# The MB-NS loop: iterations = 0 is the study (bootstrap, search on the model, evaluate the archive).",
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
                "# real_budget = 400         # unset: no cap on real evaluations",
            )),
            "[eval]" => Some((
                "test",
                "# test = \"../archives/redundant_arm/archive.npz\"   # fixed real test trajectories; unset: none",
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
