//! Evaluators: who answers "what does this batch of controllers do?".
//!
//! A caller (Novelty Search, the experiment engine) hands a whole batch (`n × P` parameters) to an
//! [`Evaluator`] and gets back the trajectories in the rollout layout, each row with its behaviour
//! descriptor. It never knows whether the real environment ([`EnvEvaluator`]) or a learned model
//! (`model::ModelEvaluator`, the model as an environment) answers. A model evaluator with an
//! ensemble may also return one descriptor per member ([`MemberDescriptors`]), which the novelty
//! can aggregate. The trait lives here, right above the environments, so that every layer that
//! implements or calls it sits below or at its callers.

use super::{Controller, Trajectories, rollout};
use crate::Result;
use crate::env::Env;

/// Per-member behaviour descriptors: `data` is `(members, n, bd_dim)` row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct MemberDescriptors {
    /// Number of ensemble members.
    pub members: usize,
    /// `(members, n, bd_dim)` row-major.
    pub data: Vec<f64>,
}

/// The answer for one batch.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// One row per evaluated controller, with `params` and `bd` filled.
    pub trajectories: Trajectories,
    /// Optional per-member descriptors (model evaluators only).
    pub members: Option<MemberDescriptors>,
}

/// Evaluates batches of controllers.
pub trait Evaluator {
    /// Evaluates every row of `params` (`n × P`) and returns `n` trajectories with descriptors.
    fn evaluate(&mut self, params: &[f64]) -> Result<Evaluation>;
    /// A short name for logs, e.g. `env:redundant_arm`.
    fn name(&self) -> &str;
}

/// Evaluation on the real environment: closed-loop rollouts in parallel ([`rollout()`]),
/// bit-identical for any number of threads. Counts real environment steps.
pub struct EnvEvaluator<'a> {
    env: &'a dyn Env,
    name: String,
    steps: u64,
    episodes: u64,
}

impl<'a> EnvEvaluator<'a> {
    /// An evaluator running controllers on `env`.
    pub fn new(env: &'a dyn Env) -> Self {
        Self {
            env,
            name: format!("env:{}", env.name()),
            steps: 0,
            episodes: 0,
        }
    }

    /// Real environment steps taken so far.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Real episodes run so far.
    pub fn episodes(&self) -> u64 {
        self.episodes
    }
}

impl Evaluator for EnvEvaluator<'_> {
    fn evaluate(&mut self, params: &[f64]) -> Result<Evaluation> {
        let p = Controller::new(self.env.obs_dim(), self.env.act_dim()).n_params();
        if !params.len().is_multiple_of(p) {
            return Err(crate::Error::invalid(
                "evaluator params",
                format!(
                    "{} values is not a whole number of {p}-parameter controllers",
                    params.len()
                ),
            ));
        }
        let tr = rollout(self.env, params);
        self.steps += tr.lengths.iter().map(|&l| l as u64).sum::<u64>();
        self.episodes += tr.n as u64;
        Ok(Evaluation {
            trajectories: tr,
            members: None,
        })
    }

    fn name(&self) -> &str {
        &self.name
    }
}
