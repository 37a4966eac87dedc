//! Random policies: a controller with every parameter uniform in `[-5, 5]` (configurable), run
//! closed loop for one episode. The parameters are stored in the trajectories.

use rand::RngExt;

use super::{InitParams, Initializer};
use crate::Result;
use crate::env::Env;
use crate::policy::{Controller, Trajectories, rollout};
use crate::rng::{Rng, task_rng};

/// Registry name.
pub const NAME: &str = "random-policies";

/// Random controllers, closed loop.
#[derive(Debug, Clone)]
pub struct RandomPolicies {
    bounds: [f64; 2],
}

impl RandomPolicies {
    /// From the `policy_bounds` parameter.
    pub fn new(p: &InitParams) -> Self {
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
        let tr = RandomPolicies::new(&InitParams::default())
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
        let narrow = InitParams {
            policy_bounds: [-0.5, 0.25],
            ..InitParams::default()
        };
        let tr = RandomPolicies::new(&narrow).gather(env.as_ref(), 3, 9).unwrap();
        assert!(tr.params.iter().all(|w| (-0.5..=0.25).contains(w)));
    }
}
