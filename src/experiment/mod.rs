//! Experiments: run configurations, the engine that runs them with checkpoints, its methods, and
//! sweeps (grids of runs) with their report.
//!
//! - [`config`]: the run configuration (unchecked serde structs, checked by `RunConfig::check`);
//! - [`engine`]: the executor (budget, stop rules, checkpoints, observers, outputs);
//! - [`methods`]: `model`, `real-ns`, `random-policies`, `random-actions`;
//! - [`transfer`]: the transfer rules of the model method;
//! - [`evaluated`]: the log of every real evaluation; [`metrics`]: what a run reports;
//! - [`sweep`], [`report`]: grids of runs and their tables.

pub(crate) mod checkpoint;
pub mod config;
pub mod efficiency;
pub mod engine;
pub mod evaluated;
pub mod methods;
pub mod metrics;
pub(crate) mod nullable;
pub mod plot;
pub mod plots;
pub mod report;
pub mod sweep;
pub mod test_set;
pub mod transfer;

pub use config::{CheckedRunConfig, Method, RunConfig, Transfer};
pub use engine::{RunProgress, Silent, run};
pub use metrics::{IterationMetrics, Summary};
