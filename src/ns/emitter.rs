//! Offspring: parent selection and mutation.
//!
//! Every offspring is a mutated copy of a parent drawn uniformly from the population (no
//! crossover, as in the study). Offspring `i` of generation `g` draws from its own generator,
//! `task_rng(derive_seed(seed, g), i)`, so a batch is the same whatever the number of threads
//! (offspring are made in parallel).

use rand::RngExt;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::rng::{Rng, derive_seed, task_rng};

/// A mutation operator on genomes bounded in `[lo, hi]`.
///
/// In a configuration `kind` may be left out (`[ns.mutation]` with only `eta`, or
/// `--opt mutation.eta=20`): it is then `polynomial`, the default, and every field not given
/// keeps its default.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Mutation {
    /// Deb's polynomial bounded mutation, as DEAP's `mutPolynomialBounded`.
    Polynomial {
        /// Crowding degree: large values give offspring close to their parent.
        #[serde(default = "default_eta")]
        eta: f64,
        /// Probability that each gene is mutated.
        #[serde(default = "default_indpb")]
        indpb: f64,
    },
    /// Gaussian perturbation `x + N(0, sigma)` of each gene with probability `indpb`, clipped to
    /// the bounds. (Not used by the study; `sigma` has no study default.)
    Gaussian {
        /// Standard deviation of the perturbation.
        #[serde(default = "default_sigma")]
        sigma: f64,
        /// Probability that each gene is mutated.
        #[serde(default = "default_indpb")]
        indpb: f64,
    },
}

/// The table as written: every field optional, so a sub-table can set one field alone.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct MutationTable {
    kind: Option<String>,
    eta: Option<f64>,
    indpb: Option<f64>,
    sigma: Option<f64>,
}

impl<'de> Deserialize<'de> for Mutation {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        let t = MutationTable::deserialize(d)?;
        let indpb = t.indpb.unwrap_or_else(default_indpb);
        match t.kind.as_deref().unwrap_or("polynomial") {
            "polynomial" => match t.sigma {
                Some(_) => Err(D::Error::custom(
                    "`sigma` belongs to kind = \"gaussian\", not polynomial",
                )),
                None => Ok(Mutation::Polynomial {
                    eta: t.eta.unwrap_or_else(default_eta),
                    indpb,
                }),
            },
            "gaussian" => match t.eta {
                Some(_) => Err(D::Error::custom(
                    "`eta` belongs to kind = \"polynomial\", not gaussian",
                )),
                None => Ok(Mutation::Gaussian {
                    sigma: t.sigma.unwrap_or_else(default_sigma),
                    indpb,
                }),
            },
            k => Err(D::Error::custom(format!(
                "unknown mutation kind `{k}` (polynomial, gaussian)"
            ))),
        }
    }
}

fn default_eta() -> f64 {
    15.0
}
fn default_indpb() -> f64 {
    0.1
}
fn default_sigma() -> f64 {
    0.5
}

impl Default for Mutation {
    fn default() -> Self {
        Mutation::Polynomial {
            eta: default_eta(),
            indpb: default_indpb(),
        }
    }
}

impl Mutation {
    /// Mutates `genome` in place; every gene stays in `[lo, hi]`.
    pub fn mutate(&self, genome: &mut [f64], lo: f64, hi: f64, rng: &mut Rng) {
        match *self {
            Mutation::Polynomial { eta, indpb } => polynomial_bounded(genome, eta, lo, hi, indpb, rng),
            Mutation::Gaussian { sigma, indpb } => {
                // `sigma > 0` and finite is checked with the configuration.
                let normal = Normal::new(0.0, sigma).unwrap_or_else(|_| Normal::new(0.0, 1.0).unwrap());
                for x in genome.iter_mut() {
                    if rng.random::<f64>() < indpb {
                        *x = (*x + normal.sample(rng)).clamp(lo, hi);
                    }
                }
            }
        }
    }
}

/// Deb's polynomial bounded mutation, line for line as DEAP's `mutPolynomialBounded`: gene `x` is
/// mutated with probability `indpb` (DEAP tests `random() <= indpb`) by
/// `delta_q * (hi - lo)`, then clipped to `[lo, hi]`.
pub fn polynomial_bounded(genome: &mut [f64], eta: f64, lo: f64, hi: f64, indpb: f64, rng: &mut Rng) {
    let mut_pow = 1.0 / (eta + 1.0);
    for x in genome.iter_mut() {
        if rng.random::<f64>() <= indpb {
            let delta_1 = (*x - lo) / (hi - lo);
            let delta_2 = (hi - *x) / (hi - lo);
            let r: f64 = rng.random();
            let delta_q = if r < 0.5 {
                let xy = 1.0 - delta_1;
                let val = 2.0 * r + (1.0 - 2.0 * r) * xy.powf(eta + 1.0);
                val.powf(mut_pow) - 1.0
            } else {
                let xy = 1.0 - delta_2;
                let val = 2.0 * (1.0 - r) + 2.0 * (r - 0.5) * xy.powf(eta + 1.0);
                1.0 - val.powf(mut_pow)
            };
            *x = (*x + delta_q * (hi - lo)).clamp(lo, hi);
        }
    }
}

/// Asks for offspring: uniform parent selection, every offspring mutated.
#[derive(Debug, Clone, PartialEq)]
pub struct Emitter {
    /// The mutation operator.
    pub mutation: Mutation,
    /// Gene bounds `[lo, hi]`.
    pub bounds: [f64; 2],
}

impl Emitter {
    /// `n` offspring (`n × P`) of `parents` (`mu × P`), for generation `generation` of the run
    /// seeded `seed`. Returns the offspring and the index of each one's parent.
    ///
    /// # Panics
    /// If `parents` is empty or not a multiple of `n_params` (internal shape bugs).
    #[track_caller]
    pub fn ask(
        &self,
        parents: &[f64],
        n_params: usize,
        n: usize,
        seed: u64,
        generation: u64,
    ) -> (Vec<f64>, Vec<usize>) {
        assert!(n_params > 0 && !parents.is_empty() && parents.len().is_multiple_of(n_params));
        let mu = parents.len() / n_params;
        let gen_seed = derive_seed(seed, generation);
        let mut out = vec![0.0; n * n_params];
        let mut from = vec![0; n];
        out.par_chunks_exact_mut(n_params)
            .zip(from.par_iter_mut())
            .enumerate()
            .with_min_len(16)
            .for_each(|(i, (child, p))| {
                let mut rng = task_rng(gen_seed, i as u64);
                *p = rng.random_range(0..mu);
                child.copy_from_slice(&parents[*p * n_params..(*p + 1) * n_params]);
                self.mutation
                    .mutate(child, self.bounds[0], self.bounds[1], &mut rng);
            });
        (out, from)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::rng;

    #[test]
    fn polynomial_stays_in_bounds_and_mutates_about_indpb() {
        let mut r = rng(3);
        let mut changed = 0;
        let n = 20_000;
        for i in 0..n {
            let x0 = -5.0 + 10.0 * (i as f64 / n as f64);
            let mut g = [x0];
            polynomial_bounded(&mut g, 15.0, -5.0, 5.0, 0.1, &mut r);
            assert!((-5.0..=5.0).contains(&g[0]));
            if g[0] != x0 {
                changed += 1;
            }
        }
        let frac = changed as f64 / n as f64;
        assert!((0.09..0.11).contains(&frac), "{frac}");
    }

    #[test]
    fn polynomial_matches_deap_formula() {
        // With r < 0.5 and x in the middle, delta_q = (2r + (1-2r) 0.5^(eta+1))^(1/(eta+1)) - 1.
        let mut r1 = rng(9);
        let mut r2 = rng(9);
        let mut g = [0.0];
        polynomial_bounded(&mut g, 15.0, -5.0, 5.0, 1.0, &mut r1);
        let _: f64 = r2.random();
        let u: f64 = r2.random();
        let dq = if u < 0.5 {
            (2.0 * u + (1.0 - 2.0 * u) * 0.5f64.powi(16)).powf(1.0 / 16.0) - 1.0
        } else {
            1.0 - (2.0 * (1.0 - u) + 2.0 * (u - 0.5) * 0.5f64.powi(16)).powf(1.0 / 16.0)
        };
        assert_eq!(g[0], dq * 10.0);
    }

    #[test]
    fn ask_is_reproducible_and_mutates_every_offspring_from_a_parent() {
        let e = Emitter {
            mutation: Mutation::Polynomial {
                eta: 15.0,
                indpb: 1.0,
            },
            bounds: [-5.0, 5.0],
        };
        let parents: Vec<f64> = (0..30).map(|i| i as f64 / 3.0 - 5.0).collect();
        let (a, fa) = e.ask(&parents, 3, 50, 7, 2);
        let (b, fb) = e.ask(&parents, 3, 50, 7, 2);
        assert_eq!((&a, &fa), (&b, &fb));
        let (c, _) = e.ask(&parents, 3, 50, 7, 3);
        assert_ne!(a, c);
        for (child, &p) in a.chunks(3).zip(&fa) {
            assert!(p < 10);
            assert_ne!(child, &parents[p * 3..p * 3 + 3]);
        }
        let g = Mutation::Gaussian {
            sigma: 100.0,
            indpb: 1.0,
        };
        let mut x = [0.0; 100];
        g.mutate(&mut x, -5.0, 5.0, &mut rng(1));
        assert!(x.iter().all(|v| (-5.0..=5.0).contains(v)) && x.iter().any(|v| v.abs() == 5.0));
    }
}
