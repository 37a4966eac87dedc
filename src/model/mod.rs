//! The learned dynamics model: a probabilistic ensemble of MLPs predicting the distribution of the
//! state difference `s' - s`, hand-written on faer in f32.
//!
//! Data enters as [`Transitions`](crate::data::Transitions) (f64) in [`train()`], which fits
//! the [`Normalizer`] and the [`Ensemble`] and returns an [`EnsembleModel`]. States leave through
//! [`propagate`] in f64: [`Propagator`] (batched one-step prediction in any [`Propagation`] mode,
//! disagreement) and [`rollout()`] (closed-loop rollouts of controllers, the hot loop of Novelty
//! Search on the model). [`ModelEvaluator`] is the model as an environment: it answers the same
//! [`Evaluator`](crate::policy::Evaluator) calls as the real system. [`EnsembleModel::save`] / [`EnsembleModel::load`] handle the model file
//! ([`io`]). The benchmark harnesses live with `mbns bench` (`cli/bench/`).
//!
//! ```no_run
//! # fn demo(data: &mbns::data::Transitions) -> mbns::Result<()> {
//! use mbns::model::{EnsembleModel, RolloutSpec, TrainConfig, rollout, train};
//! let cfg = TrainConfig::default().check()?;
//! let model = train(data, "redundant_arm", &cfg, 0, None, &mut |e| {
//!     eprintln!("epoch {} holdout {:.4}", e.epoch, e.holdout_loss)
//! })?;
//! model.save("model.mbns")?;
//! let model = EnsembleModel::load("model.mbns")?;
//! let ctrl = mbns::policy::Controller::new(model.obs_dim, model.act_dim);
//! # let (params, init) = (vec![0.0; ctrl.n_params()], vec![0.0; model.obs_dim]);
//! let mut fin = vec![0.0; init.len()];
//! rollout(&model, &RolloutSpec::new(&ctrl, &params, &init, 250), &mut fin, None);
//! # Ok(()) }
//! ```
//!
//! Parallelism is over members in training and over chunks of particles in propagation, with
//! single-threaded matmuls inside (measured faster on 2 cores than parallel matmuls); results
//! are bit-identical for any number of threads.

pub mod aligned;
pub mod evaluator;
pub mod io;
pub mod kernels;
pub mod network;
pub mod normalizer;
pub mod propagate;
mod simd;
pub mod train;

pub use evaluator::ModelEvaluator;
pub use network::{Arch, Ensemble, LogStdBounds, Precision};
pub use normalizer::Normalizer;
pub use propagate::{BatchPrev, Projection, Propagation, Propagator, RolloutSpec, rollout};
pub use train::{CheckedTrainConfig, EpochStats, TrainConfig, TrainSummary, train};

/// A trained model: network, normaliser, and how it was made.
#[derive(Debug, Clone, PartialEq)]
pub struct EnsembleModel {
    /// Environment the data came from.
    pub env: String,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub net: Ensemble,
    pub norm: Normalizer,
    pub bounds: LogStdBounds,
    /// The configuration it was trained with.
    pub config: TrainConfig,
    pub summary: TrainSummary,
}

impl EnsembleModel {
    /// Number of members.
    pub fn members(&self) -> usize {
        self.net.arch.members
    }
}
