//! A run's fixed real test set (`eval.test`): real trajectories and their real descriptors, read
//! once and checked against the environment.

use std::path::Path;

use crate::data::TestTrajectories;
use crate::env::Env;
use crate::{Error, Result};

/// The fixed test set of a run (`eval.test`): real trajectories and their real descriptors.
pub struct TestSet {
    pub traj: TestTrajectories,
    pub bd: Vec<f64>,
}

/// Reads `eval.test` and checks it against `env` and its controller.
pub fn read_test_set(path: &Path, env: &dyn Env) -> Result<TestSet> {
    let traj = TestTrajectories::read(path)?;
    let p = crate::policy::Controller::new(env.obs_dim(), env.act_dim()).n_params();
    if traj.obs_dim != env.obs_dim() || traj.n_params != p {
        return Err(Error::bad_file(
            path,
            format!(
                "{} observations and {} parameters per policy, but {} has {} and {p}",
                traj.obs_dim,
                traj.n_params,
                env.name(),
                env.obs_dim()
            ),
        ));
    }
    if traj.n == 0 {
        return Err(Error::bad_file(path, "holds no trajectories"));
    }
    let (o, d) = (traj.obs_dim, env.bd_dim());
    let mut bd = vec![0.0; traj.n * d];
    for i in 0..traj.n {
        let last = &traj.states_of(i)[traj.steps[i] * o..(traj.steps[i] + 1) * o];
        env.descriptor(last, &mut bd[i * d..(i + 1) * d]);
    }
    Ok(TestSet { traj, bd })
}
