//! RARPH, the study's hybrid: part of the budget with random actions, the rest with random
//! policies. By default half and half; an odd budget gives the extra episode to random actions.
//!
//! Episodes `0..n_ra` are random actions and `n_ra..n` random policies, episode `i` seeded with
//! `task_rng(seed, i)` as everywhere, so the random-action rows equal what `random-actions` gives
//! for a budget of `n_ra` with the same seed. The trajectories carry the controller's
//! `n_params`; the rows of random-action episodes hold NaN parameters (they have none).

use super::random_actions;
use super::random_policies;
use serde::{Deserialize, Serialize};

use super::{InitOptions, Initializer, check_policy_bounds, check_repeat, clip, in_range};
use crate::Result;
use crate::env::Env;
use crate::policy::{Controller, Trajectories, rollout::fill};
use crate::rng::task_rng;

/// Registry name.
pub const NAME: &str = "rarph";

/// `[init.options]` of RARPH: its fraction, and the options of its two halves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Options {
    /// The fraction of the budget run with random actions, in `[0, 1]`; the rest runs random
    /// policies. The count is rounded half up, so an odd budget at 0.5 gives the extra episode
    /// to random actions.
    pub rarph_fraction: f64,
    /// Random-action episodes: a new action every `repeat` steps (≥ 1).
    pub repeat: usize,
    /// Random-policy episodes: every controller parameter uniform in `[lo, hi]`.
    pub policy_bounds: [f64; 2],
}

impl Default for Options {
    fn default() -> Self {
        Options {
            rarph_fraction: 0.5,
            repeat: random_actions::Options::default().repeat,
            policy_bounds: random_policies::Options::default().policy_bounds,
        }
    }
}

impl InitOptions for Options {
    fn check(&self) -> Result<()> {
        let f = self.rarph_fraction;
        in_range("rarph_fraction", f, (0.0..=1.0).contains(&f), "[0, 1]")?;
        check_repeat(self.repeat)?;
        check_policy_bounds(self.policy_bounds)
    }
    fn build(&self) -> Box<dyn Initializer> {
        Box::new(Rarph::new(self))
    }
}

/// Random actions for a fraction of the budget, random policies for the rest.
#[derive(Debug, Clone)]
pub struct Rarph {
    fraction: f64,
    repeat: usize,
    bounds: [f64; 2],
}

impl Rarph {
    /// From `rarph_fraction`, and the parameters of the two halves (`repeat`, `policy_bounds`).
    pub fn new(p: &Options) -> Self {
        Rarph {
            fraction: p.rarph_fraction,
            repeat: p.repeat.max(1),
            bounds: p.policy_bounds,
        }
    }

    /// How many of `episodes` run random actions: `episodes · fraction` rounded half up
    /// (5 at 0.5 → 3), never more than `episodes`.
    pub fn n_random_actions(&self, episodes: usize) -> usize {
        ((episodes as f64 * self.fraction + 0.5).floor() as usize).min(episodes)
    }
}

impl Initializer for Rarph {
    fn name(&self) -> &str {
        NAME
    }

    fn gather(&self, env: &dyn Env, episodes: usize, seed: u64) -> Result<Trajectories> {
        super::check_episodes(env, episodes)?;
        let (h, a) = (env.horizon(), env.act_dim());
        let ctrl = Controller::new(env.obs_dim(), a);
        let p = ctrl.n_params();
        let n_ra = self.n_random_actions(episodes);
        let mut tr = Trajectories::empty(env, episodes, p);
        let mut seqs = vec![0.0; n_ra * h * a];
        for i in 0..episodes {
            let mut rng = task_rng(seed, i as u64);
            if i < n_ra {
                let seq = &mut seqs[i * h * a..(i + 1) * h * a];
                random_actions::sequence(&mut rng, self.repeat, a, seq);
                clip(seq);
                tr.params[i * p..(i + 1) * p].fill(f64::NAN);
            } else {
                random_policies::draw(&mut rng, self.bounds, &mut tr.params[i * p..(i + 1) * p]);
            }
        }
        let params = std::mem::take(&mut tr.params);
        fill(env, &mut tr, |i, t, obs, act| {
            if i < n_ra {
                act.copy_from_slice(&seqs[(i * h + t) * a..(i * h + t + 1) * a]);
            } else {
                ctrl.act(&params[i * p..(i + 1) * p], obs, act);
            }
        });
        tr.params = params;
        Ok(tr)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env;
    use crate::init::random_actions::RandomActions;
    use crate::init::test_util::check_layout;
    use crate::policy::rollout;

    #[test]
    fn split_counts() {
        let r = Rarph::new(&Options::default());
        let counts: Vec<usize> = [0, 1, 2, 5, 10, 15, 20, 21]
            .iter()
            .map(|&n| r.n_random_actions(n))
            .collect();
        assert_eq!(counts, [0, 1, 1, 3, 5, 8, 10, 11]);
        let r = Rarph::new(&Options {
            rarph_fraction: 0.3,
            ..Options::default()
        });
        assert_eq!(
            r.n_random_actions(10),
            3,
            "10 · 0.3 is 3.0000000000000004, still 3"
        );
        let r = Rarph::new(&Options {
            rarph_fraction: 1.0,
            ..Options::default()
        });
        assert_eq!(r.n_random_actions(7), 7);
        let r = Rarph::new(&Options {
            rarph_fraction: 0.0,
            ..Options::default()
        });
        assert_eq!(r.n_random_actions(7), 0);
    }

    #[test]
    fn odd_budget_gives_the_extra_episode_to_random_actions() {
        let env = env::make("redundant_arm").unwrap();
        let params = Options::default();
        let tr = Rarph::new(&params).gather(env.as_ref(), 5, 11).unwrap();
        check_layout(env.as_ref(), &tr, 5);
        assert_eq!(tr.n_params, 560);
        let is_ra: Vec<bool> = (0..5)
            .map(|i| tr.params_of(i).iter().all(|w| w.is_nan()))
            .collect();
        assert_eq!(is_ra, [true, true, true, false, false]);
        for i in 3..5 {
            assert!(tr.params_of(i).iter().all(|w| (-5.0..=5.0).contains(w)));
        }
        // The random-action rows are exactly `random-actions` with a budget of 3.
        let ra = RandomActions::new(&random_actions::Options::default())
            .gather(env.as_ref(), 3, 11)
            .unwrap();
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        for i in 0..3 {
            assert_eq!(bits(tr.states_of(i)), bits(ra.states_of(i)));
            assert_eq!(bits(tr.actions_of(i)), bits(ra.actions_of(i)));
        }
        // The random-policy rows replay from their stored parameters.
        let rp = rollout(env.as_ref(), &tr.params[3 * 560..]);
        for (j, i) in (3..5).enumerate() {
            assert_eq!(bits(tr.states_of(i)), bits(rp.states_of(j)));
            assert_eq!(tr.lengths[i], rp.lengths[j]);
        }
    }
}
