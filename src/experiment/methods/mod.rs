//! The methods of the engine, one file each: [`model`] (MB-NS), [`real_ns`] (Novelty Search on the
//! real system), [`random`] (random policies or action sequences in batches). Every method
//! spends real evaluations through the engine's [`Core`], so all give the same outputs and are
//! compared like for like.

pub mod model;
pub mod random;
pub mod real_ns;
pub(crate) mod records;

use std::path::Path;

use super::config::Method as Kind;
use super::engine::{Core, Ctx, Method, RunProgress};
use crate::data::npz::{Array, Npz};
use crate::env::Env;
use crate::policy::Trajectories;
use crate::{Error, Result};

/// The method of `loop.method`, at the start of a run (the model method bootstraps here).
pub fn start(ctx: &Ctx, core: &mut Core, progress: &mut dyn RunProgress) -> Result<Box<dyn Method>> {
    Ok(match ctx.cfg.cfg.loop_.method {
        Kind::Model => Box::new(model::ModelMethod::start(ctx, core, progress)?),
        Kind::RealNs => Box::new(real_ns::RealNs::start()),
        Kind::RandomPolicies | Kind::RandomActions => Box::new(random::Random::start(ctx)?),
    })
}

/// The method of `loop.method` as saved in checkpoint folder `dir`.
pub fn load(ctx: &Ctx, core: &Core, dir: &Path) -> Result<Box<dyn Method>> {
    Ok(match ctx.cfg.cfg.loop_.method {
        Kind::Model => Box::new(model::ModelMethod::load(ctx, dir)?),
        Kind::RealNs => Box::new(real_ns::RealNs::load(ctx, core, dir)?),
        Kind::RandomPolicies | Kind::RandomActions => Box::new(random::Random::load(ctx, dir)?),
    })
}

/// Trajectory arrays plus the iteration of each row.
pub(crate) fn traj_arrays(tr: &Trajectories, iteration: &[u64]) -> Vec<(&'static str, Array)> {
    let mut a = crate::data::trajectory_arrays(tr);
    a.push((
        "iteration",
        Array::i64(&[tr.n], iteration.iter().map(|&g| g as i64).collect()),
    ));
    a
}

/// Reads what [`traj_arrays`] wrote.
pub(crate) fn read_traj(path: &Path, env: &dyn Env) -> Result<(Trajectories, Vec<u64>)> {
    let f = Npz::read(path)?;
    let (ss, states) = f.floats("states")?;
    let (_, actions) = f.floats("actions")?;
    let (_, lengths) = f.ints("lengths")?;
    let (sp, params) = f.floats("params")?;
    let (_, bd) = f.floats("bd")?;
    let (_, it) = f.ints("iteration")?;
    let (Some(&n), Some(&p)) = (ss.first(), sp.get(1)) else {
        return Err(Error::bad_file(path, "checkpoint arrays of the wrong rank"));
    };
    let mut tr = Trajectories::empty(env, n, p);
    if tr.states.len() != states.len()
        || tr.params.len() != params.len()
        || tr.bd.len() != bd.len()
        || lengths.len() != n
        || it.len() != n
    {
        return Err(Error::bad_file(
            path,
            "checkpoint arrays do not match the environment",
        ));
    }
    tr.states = states;
    tr.actions = actions;
    tr.lengths = lengths.into_iter().map(|l| l as usize).collect();
    tr.params = params;
    tr.bd = bd;
    Ok((tr, it.into_iter().map(|g| g as u64).collect()))
}

/// Metrics of an iteration of a model-free method: what does not apply is NaN, empty or zero.
pub(crate) fn model_free_metrics(
    k: usize,
    core: &Core,
    archive_size: usize,
    archive_coverage: f64,
    evaluated: usize,
    real_eval_seconds: f64,
) -> super::metrics::IterationMetrics {
    super::metrics::IterationMetrics {
        iteration: k,
        real_evaluations: core.real_evaluations,
        real_archive_size: archive_size,
        real_archive_coverage: archive_coverage,
        transferred: evaluated,
        bd_error_median: f64::NAN,
        bd_error_q1: f64::NAN,
        bd_error_q3: f64::NAN,
        prediction_errors: vec![],
        test_bd_error_median: f64::NAN,
        test_bd_error_q1: f64::NAN,
        test_bd_error_q3: f64::NAN,
        test_prediction_errors: vec![],
        disagreement: f64::NAN,
        novel_model_and_real: 0,
        novel_model_only: 0,
        novel_real_only: 0,
        novel_neither: 0,
        model_archive_coverage: 0.0,
        model_archive_size: 0,
        transitions: 0,
        train_epochs: 0,
        train_holdout_loss: f64::NAN,
        train_seconds: 0.0,
        search_seconds: 0.0,
        real_eval_seconds,
        test_seconds: 0.0,
        real_coverage: f64::NAN,
    }
}
