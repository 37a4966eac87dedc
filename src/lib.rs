//! mbns: model-based Novelty Search.
//!
//! Data flows one way through the modules:
//! `env` → `policy` → `init` → `data` → `model` → `ns` → `eval` → `experiment` → `cli`.
//! No module uses one that comes after it in that list.

pub mod cli;
pub mod data;
pub mod env;
pub mod error;
pub mod eval;
pub mod experiment;
pub mod init;
pub mod limits;
pub mod model;
pub mod ns;
pub mod policy;
pub mod rng;

pub use error::{Error, Result};
