//! Novelty Search: archive, novelty scorer, emitter, evaluators, the loop, and its outputs.
//!
//! Data enters as a configuration ([`NsConfig`]), an environment (dimensions, descriptor bounds)
//! and an [`Evaluator`] (the real environment or a learned model); it leaves as an [`NsResult`]
//! (archive and final population with their trajectories, per-generation records, every
//! evaluated descriptor), which [`write_outputs`] writes to a directory.
//!
//! Kept apart as in pyribs: [`archive`] decides who is stored, [`novelty`] scores, [`emitter`]
//! makes offspring, an [`Evaluator`] (defined in [`crate::policy`], so that the model can
//! implement it as [`crate::model::ModelEvaluator`]) runs them, [`search`] owns the loop.
//!
//! ```no_run
//! use mbns::ns::{EnvEvaluator, NsConfig, run, write_outputs};
//! let env = mbns::env::make("redundant_arm")?;
//! let mut ev = EnvEvaluator::new(env.as_ref());
//! let res = run(env.as_ref(), &mut ev, &NsConfig::default(), 0, &mut |r| eprintln!("{}", r.csv_row()))?;
//! write_outputs(std::path::Path::new("out/ns"), &res)?;
//! # Ok::<(), mbns::Error>(())
//! ```

pub mod archive;
pub mod emitter;
pub mod imagine;
pub mod novelty;
pub mod output;
pub mod search;
pub mod traj;
pub mod transfer_select;

pub use crate::policy::evaluator::{EnvEvaluator, Evaluation, Evaluator, MemberDescriptors};
pub use archive::{AddStrategy, Archive};
pub use emitter::{Emitter, Mutation};
pub use novelty::Aggregation;
pub use output::write_outputs;
pub use search::{
    CheckedNsConfig, CoverageGrid, Generation, GenerationRecord, GenerationView, NsConfig, NsResult,
    Observer, Population, Search, coverage, run, run_observed,
};

#[cfg(test)]
mod tests;
