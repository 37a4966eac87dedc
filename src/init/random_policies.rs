//! Random policies: a controller with every parameter uniform in `[-5, 5]` (configurable), run
//! closed loop for one episode. The parameters are stored in the trajectories.

use rand::RngExt;

use serde::{Deserialize, Serialize};

use super::{InitOptions, Initializer, check_policy_bounds};
use crate::Result;
use crate::env::Env;
use crate::policy::{Controller, PARAM_BOUNDS, Trajectories, rollout};
use crate::rng::{Rng, task_rng};

/// Registry name.
pub const NAME: &str = "random-policies";

/// `[init.options]` of random policies.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Options {
    /// Every controller parameter is uniform in `[lo, hi]`.
    pub policy_bounds: [f64; 2],
}

impl Default for Options {
    fn default() -> Self {
        Options {
            policy_bounds: PARAM_BOUNDS,
        }
    }
}

impl InitOptions for Options {
    fn check(&self) -> Result<()> {
        check_policy_bounds(self.policy_bounds)
    }
    fn build(&self) -> Box<dyn Initializer> {
        Box::new(RandomPolicies::new(self))
    }
}

/// Random controllers, closed loop.
#[derive(Debug, Clone)]
pub struct RandomPolicies {
    bounds: [f64; 2],
}

impl RandomPolicies {
    /// From the `policy_bounds` parameter.
    pub fn new(p: &Options) -> Self {
        RandomPolicies {
            bounds: p.policy_bounds,
        }
    }
}

/// Draws one controller's parameters, each uniform in `[lo, hi]`.
pub fn draw(rng: &mut Rng, [lo, hi]: [f64; 2], out: &mut [f64]) {
    for w in out {
        *w = rng.random_range(lo..=hi);
    }
}

impl Initializer for RandomPolicies {
    fn name(&self) -> &str {
        NAME
    }

    fn gather(&self, env: &dyn Env, episodes: usize, seed: u64) -> Result<Trajectories> {
        super::check_episodes(env, episodes)?;
        let p = Controller::new(env.obs_dim(), env.act_dim()).n_params();
        let mut params = vec![0.0; episodes * p];
        for (i, row) in params.chunks_exact_mut(p).enumerate() {
            draw(&mut task_rng(seed, i as u64), self.bounds, row);
        }
        Ok(rollout(env, &params))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env;
    use crate::init::test_util::check_layout;

    #[test]
    fn params_in_bounds_stored_and_replayed() {
        let env = env::make("redundant_arm").unwrap();
        let tr = RandomPolicies::new(&Options::default())
            .gather(env.as_ref(), 10, 9)
            .unwrap();
        check_layout(env.as_ref(), &tr, 10);
        assert_eq!(tr.n_params, 560);
        assert!(tr.params.iter().all(|w| (-5.0..=5.0).contains(w)));
        assert!(tr.params.iter().any(|&w| w > 4.9) && tr.params.iter().any(|&w| w < -4.9));
        // The stored parameters reproduce the trajectories.
        let again = rollout(env.as_ref(), &tr.params);
        assert_eq!(again.lengths, tr.lengths);
        for i in 0..tr.n {
            let l = (tr.lengths[i] + 1) * tr.obs_dim;
            assert_eq!(&again.states_of(i)[..l], &tr.states_of(i)[..l]);
        }
        let narrow = Options {
            policy_bounds: [-0.5, 0.25],
        };
        let tr = RandomPolicies::new(&narrow).gather(env.as_ref(), 3, 9).unwrap();
        assert!(tr.params.iter().all(|w| (-0.5..=0.25).contains(w)));
    }
}
