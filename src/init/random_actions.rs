//! Random actions: every `R` steps a new action uniform in `[-1, 1]^act_dim`, held for `R` steps
//! (`R = 5` in the study, so 50 distinct actions over the arm's 250 steps).

use rand::RngExt;

use serde::{Deserialize, Serialize};

use super::{InitOptions, Initializer, check_repeat, open_loop};
use crate::Result;
use crate::env::Env;
use crate::policy::Trajectories;
use crate::rng::Rng;

/// Registry name.
pub const NAME: &str = "random-actions";

/// `[init.options]` of random actions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Options {
    /// A new action every `repeat` steps, held for `repeat` steps (`R`, ≥ 1).
    pub repeat: usize,
}

impl Default for Options {
    fn default() -> Self {
        Options { repeat: 5 }
    }
}

impl InitOptions for Options {
    fn check(&self) -> Result<()> {
        check_repeat(self.repeat)
    }
    fn build(&self) -> Box<dyn Initializer> {
        Box::new(RandomActions::new(self))
    }
}

/// Uniform random actions, each held for `repeat` steps.
#[derive(Debug, Clone)]
pub struct RandomActions {
    repeat: usize,
}

impl RandomActions {
    /// From the `repeat` parameter.
    pub fn new(p: &Options) -> Self {
        RandomActions {
            repeat: p.repeat.max(1),
        }
    }
}

/// Writes one episode's actions (`rows × act_dim`): a uniform draw in `[-1, 1]^act_dim` at every
/// row that is a multiple of `repeat`, copied to the following rows of its block. The last block
/// is shorter when `repeat` does not divide the horizon.
pub fn sequence(rng: &mut Rng, repeat: usize, act_dim: usize, out: &mut [f64]) {
    for block in out.chunks_mut(repeat * act_dim) {
        let (first, rest) = block.split_at_mut(act_dim);
        for a in first.iter_mut() {
            *a = rng.random_range(-1.0..=1.0);
        }
        for row in rest.chunks_exact_mut(act_dim) {
            row.copy_from_slice(first);
        }
    }
}

impl Initializer for RandomActions {
    fn name(&self) -> &str {
        NAME
    }

    fn gather(&self, env: &dyn Env, episodes: usize, seed: u64) -> Result<Trajectories> {
        super::check_episodes(env, episodes)?;
        let (r, a) = (self.repeat, env.act_dim());
        Ok(open_loop(env, episodes, seed, |rng, seq| {
            sequence(rng, r, a, seq)
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env;
    use crate::init::test_util::{check_layout, executed_actions};

    #[test]
    fn actions_are_held_for_r_steps_and_cover_the_range() {
        let env = env::make("redundant_arm_no_walls").unwrap();
        for repeat in [1, 5, 7] {
            let init = RandomActions::new(&Options { repeat });
            let tr = init.gather(env.as_ref(), 8, 3).unwrap();
            check_layout(env.as_ref(), &tr, 8);
            let a = tr.act_dim;
            let mut blocks = 0;
            for i in 0..tr.n {
                let acts = tr.actions_of(i);
                for t in 0..tr.lengths[i] {
                    let start = t / repeat * repeat;
                    let row = &acts[t * a..(t + 1) * a];
                    if t == start {
                        blocks += 1;
                        if t > 0 {
                            assert_ne!(row, &acts[(t - 1) * a..t * a], "a new draw at t = {t}");
                        }
                    } else {
                        assert_eq!(row, &acts[start * a..(start + 1) * a], "held at t = {t}");
                    }
                }
            }
            assert!(blocks > 8, "{blocks}");
        }
        // Uniform on [-1, 1]: mean ≈ 0, both ends reached, variance ≈ 1/3.
        let tr = RandomActions::new(&Options::default())
            .gather(env.as_ref(), 20, 5)
            .unwrap();
        let xs: Vec<f64> = executed_actions(&tr).step_by(5).flatten().copied().collect();
        let n = xs.len() as f64;
        let mean = xs.iter().sum::<f64>() / n;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        assert!(n > 1000.0);
        assert!(
            mean.abs() < 0.05 && (var - 1.0 / 3.0).abs() < 0.03,
            "{mean} {var}"
        );
        assert!(xs.iter().any(|&x| x > 0.99) && xs.iter().any(|&x| x < -0.99));
    }

    #[test]
    fn sequence_blocks_by_hand() {
        let mut rng = crate::rng::task_rng(0, 0);
        let mut out = vec![0.0; 7 * 2];
        sequence(&mut rng, 3, 2, &mut out);
        // Rows 0-2 equal, 3-5 equal, 6 alone.
        assert!(out[0..2] == out[2..4] && out[2..4] == out[4..6]);
        assert!(out[6..8] == out[8..10] && out[8..10] == out[10..12]);
        assert!(out[0..2] != out[6..8] && out[6..8] != out[12..14]);
    }
}
