//! Brownian-motion actions: per action dimension a Gaussian random walk started at 0,
//! `a_t = clip(a_{t-1} + sigma · N(0, 1), -1, 1)` with `a_{-1} = 0`. The walk itself is clipped, so
//! it stays in the action box and leaves a bound as soon as a step points back inside.

use rand_distr::{Distribution, StandardNormal};

use serde::{Deserialize, Serialize};

use super::{InitOptions, Initializer, in_range, open_loop};
use crate::Result;
use crate::env::Env;
use crate::policy::Trajectories;
use crate::rng::Rng;

/// Registry name.
pub const NAME: &str = "brownian";

/// `[init.options]` of Brownian actions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Options {
    /// Standard deviation (> 0) of the Gaussian increment of each step.
    pub brownian_sigma: f64,
}

impl Default for Options {
    fn default() -> Self {
        Options { brownian_sigma: 0.1 }
    }
}

impl InitOptions for Options {
    fn check(&self) -> Result<()> {
        let s = self.brownian_sigma;
        in_range("brownian_sigma", s, s > 0.0, "(0, inf)")
    }
    fn build(&self) -> Box<dyn Initializer> {
        Box::new(Brownian::new(self))
    }
}

/// Gaussian random-walk actions.
#[derive(Debug, Clone)]
pub struct Brownian {
    sigma: f64,
}

impl Brownian {
    /// From the `brownian_sigma` parameter.
    pub fn new(p: &Options) -> Self {
        Brownian {
            sigma: p.brownian_sigma,
        }
    }
}

/// Writes one episode's actions (`rows × act_dim`): a clipped random walk from 0 whose increments
/// are `step()` for every value, row by row.
pub(crate) fn walk(act_dim: usize, out: &mut [f64], mut step: impl FnMut() -> f64) {
    let mut prev_row: Option<usize> = None;
    for t in 0..out.len() / act_dim {
        for d in 0..act_dim {
            let prev = prev_row.map_or(0.0, |p| out[p * act_dim + d]);
            out[t * act_dim + d] = (prev + step()).clamp(-1.0, 1.0);
        }
        prev_row = Some(t);
    }
}

/// One episode of Brownian actions with increments of standard deviation `sigma`.
pub fn sequence(rng: &mut Rng, sigma: f64, act_dim: usize, out: &mut [f64]) {
    walk(act_dim, out, || {
        let z: f64 = StandardNormal.sample(rng);
        sigma * z
    });
}

impl Initializer for Brownian {
    fn name(&self) -> &str {
        NAME
    }

    fn gather(&self, env: &dyn Env, episodes: usize, seed: u64) -> Result<Trajectories> {
        super::check_episodes(env, episodes)?;
        let (s, a) = (self.sigma, env.act_dim());
        Ok(open_loop(env, episodes, seed, |rng, seq| {
            sequence(rng, s, a, seq)
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn increments_have_standard_deviation_sigma() {
        let mut rng = crate::rng::task_rng(1, 0);
        let (rows, a, sigma) = (400, 20, 0.05);
        let mut out = vec![0.0; rows * a];
        sequence(&mut rng, sigma, a, &mut out);
        assert!(out.iter().all(|x| (-1.0..=1.0).contains(x)));
        // Increments between values strictly inside the box are unclipped Gaussian steps.
        let mut incs = Vec::new();
        for t in 1..rows {
            for d in 0..a {
                let (p, q) = (out[(t - 1) * a + d], out[t * a + d]);
                if q.abs() < 1.0 {
                    incs.push(q - p);
                }
            }
        }
        let n = incs.len() as f64;
        let mean = incs.iter().sum::<f64>() / n;
        let sd = (incs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
        assert!(
            n > 5000.0 && mean.abs() < 0.003 && (sd / sigma - 1.0).abs() < 0.05,
            "{n} {mean} {sd}"
        );
        // A random walk wanders: by the end its spread is far above one step.
        let last = &out[(rows - 1) * a..];
        let spread = (last.iter().map(|x| x * x).sum::<f64>() / a as f64).sqrt();
        assert!(spread > 5.0 * sigma, "{spread}");
        // The first row is one step from 0.
        assert!(out[..a].iter().all(|x| x.abs() < 6.0 * sigma));
    }
}
