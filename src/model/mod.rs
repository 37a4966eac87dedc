//! The learned dynamics model: a probabilistic ensemble of MLPs predicting the distribution of the
//! state difference `s' - s`, hand-written on faer in f32.
//!
//! Data enters as [`Transitions`](crate::data::Transitions) (f64) in [`train::train`], which fits
//! the [`normalizer::Normalizer`] and the [`network::Ensemble`] and returns an [`EnsembleModel`].
//! States leave through [`propagate`] (batched one-step prediction, closed-loop rollouts of
//! controllers) in f64. [`io`] saves and loads the model file.

pub mod bench;
pub mod io;
pub mod network;
pub mod normalizer;
pub mod propagate;
mod simd;
pub mod train;

pub use network::{Arch, Ensemble, LogStdBounds};
pub use normalizer::Normalizer;
pub use propagate::{Propagation, Propagator, rollout};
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
