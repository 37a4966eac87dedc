//! What a run reports: one [`IterationMetrics`] line per iteration (`metrics.jsonl`) and the
//! [`Summary`] (`summary.json`), with the small statistics they are made of.

use serde::{Deserialize, Serialize};

/// One line of `metrics.jsonl`, written after each iteration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IterationMetrics {
    pub iteration: usize,
    /// Real episodes run so far, the initial data included.
    pub real_evaluations: usize,
    pub real_archive_size: usize,
    pub real_archive_coverage: f64,
    /// Individuals sent to the real environment this iteration.
    pub transferred: usize,
    /// Euclidean distance between model and real descriptors of the transferred individuals.
    #[serde(with = "super::nullable")]
    pub bd_error_median: f64,
    #[serde(with = "super::nullable")]
    pub bd_error_q1: f64,
    #[serde(with = "super::nullable")]
    pub bd_error_q3: f64,
    /// The current model's prediction errors on the transferred individuals' real trajectories.
    pub prediction_errors: Vec<HorizonSummary>,
    /// The same descriptor error for the fixed test set (`eval.test`): the model that ran this
    /// iteration's search, evaluated as the search evaluates, against the test policies' real
    /// descriptors. `null` without a test set.
    #[serde(with = "super::nullable")]
    pub test_bd_error_median: f64,
    #[serde(with = "super::nullable")]
    pub test_bd_error_q1: f64,
    #[serde(with = "super::nullable")]
    pub test_bd_error_q3: f64,
    /// The study's prediction errors on the test set (empty without one).
    pub test_prediction_errors: Vec<HorizonSummary>,
    /// Mean ensemble disagreement along the transferred individuals' model trajectories
    /// (`null` for the model-free methods).
    #[serde(with = "super::nullable")]
    pub disagreement: f64,
    /// Confusion counts: "novel" means the descriptor falls into a coverage cell the real
    /// archive did not hold before this iteration (on the model: the predicted descriptor).
    pub novel_model_and_real: usize,
    pub novel_model_only: usize,
    pub novel_real_only: usize,
    pub novel_neither: usize,
    /// Coverage of the last search's model archive (its own predicted descriptors).
    pub model_archive_coverage: f64,
    pub model_archive_size: usize,
    /// Transitions in the training data.
    pub transitions: usize,
    /// Training epochs of the model used in this iteration's search (0 if it was not retrained).
    pub train_epochs: usize,
    #[serde(with = "super::nullable")]
    pub train_holdout_loss: f64,
    pub train_seconds: f64,
    pub search_seconds: f64,
    pub real_eval_seconds: f64,
    /// Measuring the test set.
    pub test_seconds: f64,
    /// Coverage of every real evaluation so far (initial data included) on the
    /// `eval.coverage_cells` grid: the figure every method is compared on.
    pub real_coverage: f64,
}

/// Mean, std and median of one horizon's prediction error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HorizonSummary {
    pub horizon: String,
    #[serde(with = "super::nullable")]
    pub mean: f64,
    #[serde(with = "super::nullable")]
    pub std: f64,
    #[serde(with = "super::nullable")]
    pub median: f64,
}

/// The headline figures of a run (`summary.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub env: String,
    pub init: String,
    pub seed: u64,
    pub iterations: usize,
    pub real_evaluations: usize,
    pub real_archive_size: usize,
    pub real_archive_coverage: f64,
    #[serde(with = "super::nullable")]
    pub final_bd_error_median: f64,
    pub final_prediction_errors: Vec<HorizonSummary>,
    /// The last iteration's descriptor error on the fixed test set (`null` without one).
    #[serde(with = "super::nullable")]
    pub final_test_bd_error_median: f64,
    pub final_test_prediction_errors: Vec<HorizonSummary>,
    /// `loop.method`.
    pub method: String,
    /// The last iteration's `real_coverage`.
    pub real_coverage: f64,
}

/// Euclidean distance between the rows of two `n × d` descriptor arrays.
pub fn bd_distances(a: &[f64], b: &[f64], d: usize) -> Vec<f64> {
    a.chunks_exact(d)
        .zip(b.chunks_exact(d))
        .map(|(x, y)| {
            x.iter()
                .zip(y)
                .map(|(p, q)| (p - q) * (p - q))
                .sum::<f64>()
                .sqrt()
        })
        .collect()
}

/// Quartiles `(q1, median, q3)` (linear interpolation), NaN for an empty sample.
pub fn quartiles(xs: &[f64]) -> (f64, f64, f64) {
    if xs.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let q = |p: f64| {
        let pos = p * (v.len() - 1) as f64;
        let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
        v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
    };
    (q(0.25), q(0.5), q(0.75))
}

/// The mean, std and median of each horizon.
pub fn summaries(h: &[crate::eval::HorizonError]) -> Vec<HorizonSummary> {
    h.iter()
        .map(|h| HorizonSummary {
            horizon: h.horizon.clone(),
            mean: h.stats.mean,
            std: h.stats.std,
            median: h.stats.median,
        })
        .collect()
}
