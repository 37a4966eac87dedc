//! A search on a model started from the real evaluations (DA-QD's imagination, applied to
//! novelty): the population starts as the real controllers most novel among the real
//! descriptors, offspring are mutated copies, and novelty is scored against the real descriptors,
//! the imagined archive and the population. The `add` most novel offspring of each generation join
//! the imagined archive, which is what the search returns as transfer candidates.
//!
//! Offspring of real controllers stay near the trajectories the model was trained on, where its
//! predictions hold; a search from uniform genomes wanders where the model has seen nothing.
//!
//! With [`ImagineConfig::anchor`], every prediction is corrected by its real ancestor's error: an
//! offspring's descriptor is `model(child) + (real(ancestor) - model(ancestor))`, the ancestor being
//! the real controller its lineage started from. The model's error is much alike for neighbouring
//! controllers, so the difference of two predictions is more accurate than either.

use super::emitter::{Emitter, Mutation};
use super::novelty::novelty;
use crate::Result;
use crate::policy::PARAM_BOUNDS;
use crate::policy::evaluator::Evaluator;
use crate::rng::{derive_seed, rng};
use rand::RngExt;

/// Settings of [`imagine`].
#[derive(Debug, Clone, PartialEq)]
pub struct ImagineConfig {
    /// Population size.
    pub mu: usize,
    /// Offspring per generation.
    pub lambda: usize,
    /// Generations.
    pub generations: usize,
    /// Offspring added to the imagined archive per generation (the most novel).
    pub add: usize,
    /// Nearest neighbours in the novelty.
    pub k: usize,
    /// Mutation operator.
    pub mutation: Mutation,
    /// Correct each prediction by the model's error on the real ancestor of its lineage.
    pub anchor: bool,
}

impl Default for ImagineConfig {
    fn default() -> Self {
        Self {
            mu: 50,
            lambda: 100,
            generations: 20,
            add: 10,
            k: 15,
            mutation: Mutation::default(),
            anchor: false,
        }
    }
}

/// The imagined archive: controllers (`n × P`) and their descriptors on the evaluator
/// (anchored, if asked), with the novelty each had when it joined and the real controller its
/// lineage started from (`None` for lineages started from uniform genomes).
#[derive(Debug, Clone, PartialEq)]
pub struct Imagined {
    pub params: Vec<f64>,
    pub bd: Vec<f64>,
    pub novelty: Vec<f64>,
    pub ancestor: Vec<Option<usize>>,
}

/// Indices of the `n` largest values (ties: lowest index first).
fn top(values: &[f64], n: usize) -> Vec<usize> {
    let mut r: Vec<usize> = (0..values.len()).collect();
    r.sort_by(|&a, &b| values[b].total_cmp(&values[a]).then(a.cmp(&b)));
    r.truncate(n);
    r
}

fn rows(src: &[f64], w: usize, idx: &[usize]) -> Vec<f64> {
    idx.iter()
        .flat_map(|&i| src[i * w..(i + 1) * w].iter().copied())
        .collect()
}

/// Runs the search on `evaluator` from the real controllers `real_params` (`r × p`) with real
/// descriptors `real_bd` (`r × d`); with no real controller the first population is uniform in
/// the parameter bounds. Seeded by `seed` alone (mutations from the emitter's per-offspring
/// streams), so the result does not depend on the number of threads.
#[allow(clippy::too_many_arguments)]
pub fn imagine(
    evaluator: &mut dyn Evaluator,
    p: usize,
    d: usize,
    real_params: &[f64],
    real_bd: &[f64],
    cfg: &ImagineConfig,
    seed: u64,
) -> Result<Imagined> {
    let nr = real_params.len() / p.max(1);
    // Per population member: its lineage's real ancestor and the correction added to predictions.
    let (mut pop_p, mut pop_bd, mut pop_anc, mut pop_off) = if nr == 0 {
        let mut g = rng(derive_seed(seed, 7));
        let gp: Vec<f64> = (0..cfg.mu * p)
            .map(|_| g.random_range(PARAM_BOUNDS[0]..=PARAM_BOUNDS[1]))
            .collect();
        let bd = evaluator.evaluate(&gp)?.trajectories.bd;
        (gp, bd, vec![None; cfg.mu], vec![0.0; cfg.mu * d])
    } else {
        let best = top(&novelty(&[], real_bd, d, cfg.k), cfg.mu);
        let (bp, bb) = (rows(real_params, p, &best), rows(real_bd, d, &best));
        let off = if cfg.anchor {
            let pred = evaluator.evaluate(&bp)?.trajectories.bd;
            bb.iter().zip(&pred).map(|(r, m)| r - m).collect()
        } else {
            vec![0.0; best.len() * d]
        };
        let anc = best.iter().map(|&i| Some(i)).collect();
        (bp, bb, anc, off)
    };
    let emitter = Emitter {
        mutation: cfg.mutation,
        bounds: PARAM_BOUNDS,
    };
    let mut out = Imagined {
        params: vec![],
        bd: vec![],
        novelty: vec![],
        ancestor: vec![],
    };
    for g in 1..=cfg.generations {
        let (off, parent) = emitter.ask(&pop_p, p, cfg.lambda, derive_seed(seed, 8), g as u64);
        let mut off_bd = evaluator.evaluate(&off)?.trajectories.bd;
        let off_anc: Vec<Option<usize>> = parent.iter().map(|&j| pop_anc[j]).collect();
        let off_off: Vec<f64> = parent
            .iter()
            .flat_map(|&j| pop_off[j * d..(j + 1) * d].iter().copied())
            .collect();
        if cfg.anchor {
            for (x, o) in off_bd.iter_mut().zip(&off_off) {
                *x += o;
            }
        }
        let mut reference = real_bd.to_vec();
        reference.extend_from_slice(&out.bd);
        let mu = pop_p.len() / p;
        let mut all_bd = pop_bd.clone();
        all_bd.extend_from_slice(&off_bd);
        let nov = novelty(&reference, &all_bd, d, cfg.k);
        let added = top(&nov[mu..], cfg.add);
        out.params.extend(rows(&off, p, &added));
        out.bd.extend(rows(&off_bd, d, &added));
        out.novelty.extend(added.iter().map(|&i| nov[mu + i]));
        out.ancestor.extend(added.iter().map(|&i| off_anc[i]));
        let surv = top(&nov, cfg.mu);
        let pick = |src_pop: &[f64], src_off: &[f64], w: usize| -> Vec<f64> {
            surv.iter()
                .flat_map(|&j| {
                    let (s, i) = if j < mu { (src_pop, j) } else { (src_off, j - mu) };
                    s[i * w..(i + 1) * w].iter().copied()
                })
                .collect()
        };
        let (np, nb, no) = (
            pick(&pop_p, &off, p),
            pick(&pop_bd, &off_bd, d),
            pick(&pop_off, &off_off, d),
        );
        pop_anc = surv
            .iter()
            .map(|&j| if j < mu { pop_anc[j] } else { off_anc[j - mu] })
            .collect();
        pop_p = np;
        pop_bd = nb;
        pop_off = no;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ns::Evaluation;
    use crate::policy::Trajectories;

    /// A stand-in model: the descriptor is the first two parameters squashed into `[0, 1]`.
    struct Squash {
        p: usize,
    }

    /// A model whose error is a constant shift of every descriptor.
    struct Shifted {
        p: usize,
        shift: [f64; 2],
    }

    impl Evaluator for Shifted {
        fn evaluate(&mut self, params: &[f64]) -> Result<Evaluation> {
            let mut e = Squash { p: self.p }.evaluate(params)?;
            for b in e.trajectories.bd.chunks_exact_mut(2) {
                b[0] += self.shift[0];
                b[1] += self.shift[1];
            }
            Ok(e)
        }
        fn name(&self) -> &str {
            "shifted"
        }
    }

    impl Evaluator for Squash {
        fn evaluate(&mut self, params: &[f64]) -> Result<Evaluation> {
            let n = params.len() / self.p;
            let bd: Vec<f64> = params
                .chunks_exact(self.p)
                .flat_map(|g| [(g[0] + 5.0) / 10.0, (g[1] + 5.0) / 10.0])
                .collect();
            let tr = Trajectories {
                n,
                horizon: 1,
                obs_dim: 1,
                act_dim: 1,
                n_params: self.p,
                bd_dim: 2,
                states: vec![0.0; n * 2],
                actions: vec![0.0; n],
                lengths: vec![1; n],
                params: params.to_vec(),
                bd,
            };
            Ok(Evaluation {
                trajectories: tr,
                members: None,
            })
        }
        fn name(&self) -> &str {
            "squash"
        }
    }

    #[test]
    fn starts_from_the_real_controllers_and_is_deterministic() {
        let p = 4;
        // Real controllers clustered near (0, 0) in parameter space: descriptors near (0.5, 0.5).
        let real_p: Vec<f64> = (0..20)
            .flat_map(|i| [0.01 * i as f64, -0.01 * i as f64, 1.0, 2.0])
            .collect();
        let real_bd = Squash { p }.evaluate(&real_p).unwrap().trajectories.bd;
        let cfg = ImagineConfig {
            mu: 5,
            lambda: 10,
            generations: 8,
            add: 3,
            k: 3,
            mutation: Mutation::default(),
            anchor: false,
        };
        let a = imagine(&mut Squash { p }, p, 2, &real_p, &real_bd, &cfg, 7).unwrap();
        let b = imagine(&mut Squash { p }, p, 2, &real_p, &real_bd, &cfg, 7).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.params.len(), 8 * 3 * p);
        assert_eq!(a.bd.len(), 8 * 3 * 2);
        // Mutated copies of the real controllers: the genes the descriptor ignores stay mostly at
        // the real values (each is mutated with probability 0.1 per generation).
        let kept = a.params.chunks_exact(p).filter(|g| g[3] == 2.0).count();
        assert!(
            kept * 2 > a.params.len() / p,
            "{kept} of {} keep gene 3",
            a.params.len() / p
        );
        // The imagined archive moves away from the real descriptors.
        let spread = |bd: &[f64]| {
            bd.chunks_exact(2)
                .map(|b| ((b[0] - 0.5).powi(2) + (b[1] - 0.5).powi(2)).sqrt())
                .fold(0.0, f64::max)
        };
        assert!(
            spread(&a.bd) > spread(&real_bd) + 0.05,
            "{} vs {}",
            spread(&a.bd),
            spread(&real_bd)
        );
        let c = imagine(&mut Squash { p }, p, 2, &real_p, &real_bd, &cfg, 8).unwrap();
        assert_ne!(a, c, "another seed, other mutations");
    }

    #[test]
    fn anchoring_removes_an_error_shared_by_neighbours() {
        let p = 4;
        let real_p: Vec<f64> = (0..10)
            .flat_map(|i| [0.3 * i as f64 - 1.5, 0.2 * i as f64, 0.0, 1.0])
            .collect();
        let real_bd = Squash { p }.evaluate(&real_p).unwrap().trajectories.bd;
        let mut cfg = ImagineConfig {
            mu: 4,
            lambda: 8,
            generations: 5,
            add: 2,
            k: 2,
            mutation: Mutation::default(),
            anchor: true,
        };
        let shift = [0.07, -0.04];
        let truth = |im: &Imagined| Squash { p }.evaluate(&im.params).unwrap().trajectories.bd;
        let max_err = |im: &Imagined| {
            im.bd
                .iter()
                .zip(truth(im))
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max)
        };
        let a = imagine(&mut Shifted { p, shift }, p, 2, &real_p, &real_bd, &cfg, 3).unwrap();
        assert!(max_err(&a) < 1e-12, "anchored: {}", max_err(&a));
        assert_eq!(a.novelty.len(), 10);
        assert!(a.ancestor.iter().all(|x| x.is_some_and(|i| i < 10)));
        cfg.anchor = false;
        let b = imagine(&mut Shifted { p, shift }, p, 2, &real_p, &real_bd, &cfg, 3).unwrap();
        assert!((max_err(&b) - 0.07).abs() < 1e-12, "unanchored: {}", max_err(&b));
    }

    #[test]
    fn without_real_controllers_the_population_is_uniform() {
        let p = 3;
        let cfg = ImagineConfig {
            mu: 6,
            lambda: 6,
            generations: 2,
            add: 2,
            k: 2,
            mutation: Mutation::default(),
            anchor: false,
        };
        let a = imagine(&mut Squash { p }, p, 2, &[], &[], &cfg, 1).unwrap();
        assert_eq!(a.bd.len(), 2 * 2 * 2);
        assert!(a.params.iter().all(|x| (-5.0..=5.0).contains(x)));
    }
}
