//! What a sweep writes: `cells/<id>/result.json` and `sweep.json`.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::spec::Sweep;
use crate::data::npz::write_atomic;
use crate::eval::coverage::CoverageCurve;
use crate::{Error, Result};

/// A cell's prediction error at one horizon.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HorizonResult {
    /// `"1"`, `"20"`, `"full"`.
    pub horizon: String,
    #[serde(with = "crate::experiment::nullable")]
    pub mean: f64,
    #[serde(with = "crate::experiment::nullable")]
    pub std: f64,
    #[serde(with = "crate::experiment::nullable")]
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
    #[serde(default, with = "crate::experiment::nullable::vec")]
    pub bd_error_median: Vec<f64>,
    /// The same on the run's fixed test set (`eval.test`; NaN without one).
    #[serde(default, with = "crate::experiment::nullable::vec")]
    pub test_bd_error_median: Vec<f64>,
    pub bd_dim: usize,
    /// Final real archive descriptors, `n × bd_dim`.
    #[serde(with = "crate::experiment::nullable::vec")]
    pub archive_bd: Vec<f64>,
}

/// `cells/<id>/result.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellResult {
    pub index: usize,
    pub id: String,
    pub seed: u64,
    pub env: String,
    /// The `sweep.methods` entry (`model` in a sweep without `methods`).
    #[serde(default = "model_name")]
    pub method: String,
    /// The initializer (`none` for a model-free method).
    pub init: String,
    pub episodes: usize,
    pub repetition: usize,
    /// Other swept keys and this cell's value as inline TOML.
    pub extras: Vec<(String, String)>,
    /// Transitions in the initial data.
    pub transitions: usize,
    pub train_epochs: usize,
    /// Training attempts the retrain rule made (`model.retrain_until_negative_holdout`).
    #[serde(default = "one")]
    pub train_attempts: usize,
    #[serde(with = "crate::experiment::nullable")]
    pub train_holdout_loss: f64,
    /// Test trajectories the errors are measured on.
    pub test_trajectories: usize,
    pub horizons: Vec<HorizonResult>,
    /// Full-horizon error of each test trajectory.
    #[serde(with = "crate::experiment::nullable::vec")]
    pub full_per_trajectory: Vec<f64>,
    /// Mean error along the full-horizon rollout, `t = 0..=T`.
    #[serde(with = "crate::experiment::nullable::vec")]
    pub along: Vec<f64>,
    /// Training-data histograms; `None` for a model-free cell (no initial data).
    pub hist: Option<DataHistograms>,
    pub full_loop: Option<LoopResult>,
    /// Coverage on `eval.coverage_cells` of every real evaluation of the run in order, the
    /// initializer's episodes first (from its `evaluated.npz`): for full-loop and model-free cells.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub real_curve: Option<CoverageCurve>,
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
    /// The matmul path the cell's model was trained on (`TrainSummary::kernel`); empty for a
    /// model-free cell and in results written before it was recorded.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub kernel: String,
}

fn one() -> usize {
    1
}

fn model_name() -> String {
    "model".into()
}

impl CellResult {
    /// Whether the cell learned a model (it has prediction errors and data histograms).
    pub fn model_based(&self) -> bool {
        self.hist.is_some()
    }
}

/// A `sweep.methods` entry as `sweep.json` records it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MethodInfo {
    /// The entry's name.
    pub name: String,
    /// Its engine method (`model`, `real-ns`, `random-policies`, `random-actions`).
    pub method: String,
    /// Its `set` keys as `key = value` (inline TOML values).
    #[serde(default)]
    pub set: Vec<String>,
}

impl MethodInfo {
    /// Whether the method learns a model.
    pub fn model_based(&self) -> bool {
        self.method == "model"
    }
}

fn default_methods() -> Vec<MethodInfo> {
    vec![MethodInfo {
        name: "model".into(),
        method: "model".into(),
        set: vec![],
    }]
}

fn is_default_methods(m: &[MethodInfo]) -> bool {
    m == default_methods().as_slice()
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
    /// `sweep.methods`, in order (left out of the file when it is the default `["model"]`, so a
    /// sweep without methods writes the same `sweep.json` as before).
    #[serde(default = "default_methods", skip_serializing_if = "is_default_methods")]
    pub methods: Vec<MethodInfo>,
    /// Every cell's id, in index order: `report` keeps only these (a folder may hold results of
    /// values since removed from the lists).
    pub cell_ids: Vec<String>,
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
        methods: sw
            .methods
            .iter()
            .map(|m| MethodInfo {
                name: m.name.clone(),
                method: m.method.name().into(),
                set: m
                    .set
                    .iter()
                    .map(|(k, v)| format!("{k} = {}", super::value_text(v)))
                    .collect(),
            })
            .collect(),
        cell_ids: sw.cells.iter().map(|c| c.id.clone()).collect(),
    }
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

pub(crate) fn write_json<T: Serialize>(path: &Path, v: &T) -> Result<()> {
    let js = serde_json::to_string_pretty(v).map_err(|e| Error::json(path, e))?;
    write_atomic(path, |w| std::io::Write::write_all(w, js.as_bytes()))
}
