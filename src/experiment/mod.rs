//! Experiments: run configurations and the model-based NS loop with checkpoints.

pub mod config;
pub(crate) mod nullable;
pub mod plot;
pub mod plots;
pub mod report;
pub mod run;
pub mod sweep;

pub use config::{CheckedRunConfig, RunConfig, Transfer};
pub use run::{IterationMetrics, RunProgress, Silent, Summary, run};
