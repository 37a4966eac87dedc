//! The novelty archive: every member's genome, descriptor, trajectory, generation of addition and
//! novelty at addition, and the strategy deciding who gets in.
//!
//! Batch first: [`Archive::add`] takes a whole batch of candidates with their novelty and returns
//! which were added. Candidates whose descriptor has a non-finite coordinate are never added.

use rand::seq::index::sample;
use serde::{Deserialize, Serialize};

use super::traj::{append_rows, empty_like};
use crate::policy::Trajectories;
use crate::rng::Rng;

/// Who is added to the archive each generation.
///
/// In a configuration `strategy` may be left out (`[ns.archive]` with only `lambda_add`, or
/// `--opt archive.lambda_add=10`): it is then `random`, the default, and every field not given
/// keeps its default.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "strategy", rename_all = "snake_case")]
pub enum AddStrategy {
    /// `lambda_add` candidates drawn uniformly (the study's choice, 6 per generation).
    Random {
        /// Additions per generation.
        #[serde(default = "default_lambda_add")]
        lambda_add: usize,
    },
    /// The `lambda_add` most novel candidates (ties: lowest index first).
    Novel {
        /// Additions per generation.
        #[serde(default = "default_lambda_add")]
        lambda_add: usize,
    },
    /// Every candidate whose novelty exceeds an adaptive threshold (Lehman & Stanley): after
    /// `lower_after` consecutive generations without an addition the threshold is multiplied by
    /// `lower_factor`; after a generation with more than `raise_above` additions it is multiplied
    /// by `raise_factor`.
    Threshold {
        /// Starting threshold, in descriptor units.
        #[serde(default = "default_initial")]
        initial: f64,
        /// Generations without an addition before the threshold is lowered.
        #[serde(default = "default_lower_after")]
        lower_after: usize,
        /// Factor (in `(0, 1]`) applied when lowering.
        #[serde(default = "default_lower_factor")]
        lower_factor: f64,
        /// More additions than this in one generation raise the threshold.
        #[serde(default = "default_raise_above")]
        raise_above: usize,
        /// Factor (`≥ 1`) applied when raising.
        #[serde(default = "default_raise_factor")]
        raise_factor: f64,
    },
}

/// The table as written: every field optional, so a sub-table can set one field alone.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct AddTable {
    strategy: Option<String>,
    lambda_add: Option<usize>,
    initial: Option<f64>,
    lower_after: Option<usize>,
    lower_factor: Option<f64>,
    raise_above: Option<usize>,
    raise_factor: Option<f64>,
}

impl<'de> Deserialize<'de> for AddStrategy {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        let t = AddTable::deserialize(d)?;
        let strategy = t.strategy.as_deref().unwrap_or("random");
        let threshold_keys = [
            ("initial", t.initial.is_some()),
            ("lower_after", t.lower_after.is_some()),
            ("lower_factor", t.lower_factor.is_some()),
            ("raise_above", t.raise_above.is_some()),
            ("raise_factor", t.raise_factor.is_some()),
        ];
        match strategy {
            "random" | "novel" => {
                if let Some((k, _)) = threshold_keys.iter().find(|(_, set)| *set) {
                    return Err(D::Error::custom(format!(
                        "`{k}` belongs to strategy = \"threshold\", not {strategy}"
                    )));
                }
                let lambda_add = t.lambda_add.unwrap_or_else(default_lambda_add);
                Ok(if strategy == "random" {
                    AddStrategy::Random { lambda_add }
                } else {
                    AddStrategy::Novel { lambda_add }
                })
            }
            "threshold" => {
                if t.lambda_add.is_some() {
                    return Err(D::Error::custom(
                        "`lambda_add` belongs to strategy = \"random\" or \"novel\", not threshold",
                    ));
                }
                Ok(AddStrategy::Threshold {
                    initial: t.initial.unwrap_or_else(default_initial),
                    lower_after: t.lower_after.unwrap_or_else(default_lower_after),
                    lower_factor: t.lower_factor.unwrap_or_else(default_lower_factor),
                    raise_above: t.raise_above.unwrap_or_else(default_raise_above),
                    raise_factor: t.raise_factor.unwrap_or_else(default_raise_factor),
                })
            }
            s => Err(D::Error::custom(format!(
                "unknown archive strategy `{s}` (random, novel, threshold)"
            ))),
        }
    }
}

fn default_lambda_add() -> usize {
    6
}
fn default_initial() -> f64 {
    0.05
}
fn default_lower_after() -> usize {
    5
}
fn default_lower_factor() -> f64 {
    0.95
}
fn default_raise_above() -> usize {
    4
}
fn default_raise_factor() -> f64 {
    1.2
}

impl Default for AddStrategy {
    fn default() -> Self {
        AddStrategy::Random {
            lambda_add: default_lambda_add(),
        }
    }
}

impl AddStrategy {
    /// The largest number of candidates that one call with `n` candidates can add.
    pub fn max_added(&self, n: usize) -> usize {
        match *self {
            AddStrategy::Random { lambda_add } | AddStrategy::Novel { lambda_add } => lambda_add.min(n),
            AddStrategy::Threshold { .. } => n,
        }
    }
}

/// The archive. Row `i` of [`Archive::trajectories`] is member `i` (genome in `params`,
/// descriptor in `bd`).
#[derive(Debug, Clone, PartialEq)]
pub struct Archive {
    strategy: AddStrategy,
    members: Trajectories,
    novelty: Vec<f64>,
    generation: Vec<u64>,
    threshold: f64,
    stall: usize,
}

impl Archive {
    /// An empty archive for trajectories shaped like `like` (its rows are not copied).
    pub fn new(strategy: AddStrategy, like: &Trajectories) -> Self {
        let threshold = match strategy {
            AddStrategy::Threshold { initial, .. } => initial,
            _ => f64::NAN,
        };
        Self {
            strategy,
            members: empty_like(like),
            novelty: vec![],
            generation: vec![],
            threshold,
            stall: 0,
        }
    }

    /// An archive rebuilt from its parts (a checkpoint): `members` with the novelty and
    /// generation of each when added, and the threshold strategy's state.
    ///
    /// # Panics
    /// If `novelty` or `generation` does not have one entry per member (an internal bug).
    #[track_caller]
    pub fn from_parts(
        strategy: AddStrategy,
        members: Trajectories,
        novelty: Vec<f64>,
        generation: Vec<u64>,
        threshold: f64,
        stall: usize,
    ) -> Self {
        assert!(novelty.len() == members.n && generation.len() == members.n);
        Self {
            strategy,
            members,
            novelty,
            generation,
            threshold,
            stall,
        }
    }

    /// Generations in a row without an addition (the threshold strategy's lowering counter).
    pub fn stall(&self) -> usize {
        self.stall
    }

    /// Number of members.
    pub fn len(&self) -> usize {
        self.novelty.len()
    }

    /// True when the archive has no member.
    pub fn is_empty(&self) -> bool {
        self.novelty.is_empty()
    }

    /// Members' descriptors, `len × bd_dim`.
    pub fn bd(&self) -> &[f64] {
        &self.members.bd
    }

    /// Members' genomes, `len × P`.
    pub fn params(&self) -> &[f64] {
        &self.members.params
    }

    /// Novelty of each member when it was added.
    pub fn novelty(&self) -> &[f64] {
        &self.novelty
    }

    /// Generation in which each member was added.
    pub fn generation(&self) -> &[u64] {
        &self.generation
    }

    /// Members' trajectories in the rollout layout (with `params` and `bd`).
    pub fn trajectories(&self) -> &Trajectories {
        &self.members
    }

    /// The add strategy.
    pub fn strategy(&self) -> &AddStrategy {
        &self.strategy
    }

    /// The current novelty threshold (NaN unless the strategy is `threshold`).
    pub fn threshold(&self) -> f64 {
        self.threshold
    }

    /// Offers a batch of `candidates` with their `novelty` (scored against the archive before this
    /// call), added in generation `generation`. Returns, per candidate, whether it was added.
    /// `rng` is used by the `random` strategy only.
    ///
    /// # Panics
    /// If `novelty.len() != candidates.n` or the shapes differ from the archive's (internal bugs).
    #[track_caller]
    pub fn add(
        &mut self,
        candidates: &Trajectories,
        novelty: &[f64],
        generation: u64,
        rng: &mut Rng,
    ) -> Vec<bool> {
        assert_eq!(novelty.len(), candidates.n);
        let eligible: Vec<usize> = (0..candidates.n)
            .filter(|&i| candidates.bd_of(i).iter().all(|x| x.is_finite()))
            .collect();
        let mut chosen: Vec<usize> = match self.strategy {
            AddStrategy::Random { lambda_add } => {
                let m = lambda_add.min(eligible.len());
                sample(rng, eligible.len(), m)
                    .into_iter()
                    .map(|j| eligible[j])
                    .collect()
            }
            AddStrategy::Novel { lambda_add } => {
                let mut order = eligible;
                order.sort_by(|&a, &b| novelty[b].total_cmp(&novelty[a]));
                order.truncate(lambda_add);
                order
            }
            AddStrategy::Threshold {
                lower_after,
                lower_factor,
                raise_above,
                raise_factor,
                ..
            } => {
                let t = self.threshold;
                let chosen: Vec<usize> = eligible.into_iter().filter(|&i| novelty[i] > t).collect();
                if chosen.is_empty() {
                    self.stall += 1;
                    if self.stall >= lower_after {
                        self.threshold *= lower_factor;
                        self.stall = 0;
                    }
                } else {
                    self.stall = 0;
                    if chosen.len() > raise_above {
                        self.threshold *= raise_factor;
                    }
                }
                chosen
            }
        };
        chosen.sort_unstable();
        append_rows(&mut self.members, candidates, &chosen);
        for &i in &chosen {
            self.novelty.push(novelty[i]);
            self.generation.push(generation);
        }
        let mut added = vec![false; candidates.n];
        for &i in &chosen {
            added[i] = true;
        }
        added
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::rng;

    fn batch(bd: &[f64]) -> Trajectories {
        let n = bd.len();
        Trajectories {
            n,
            horizon: 1,
            obs_dim: 1,
            act_dim: 1,
            n_params: 1,
            bd_dim: 1,
            states: (0..2 * n).map(|i| i as f64).collect(),
            actions: (0..n).map(|i| i as f64).collect(),
            lengths: vec![1; n],
            params: (0..n).map(|i| 10.0 + i as f64).collect(),
            bd: bd.to_vec(),
        }
    }

    #[test]
    fn random_adds_lambda_add_distinct_finite_candidates() {
        let b = batch(&[0.0, 1.0, f64::NAN, 3.0, 4.0, 5.0, 6.0, 7.0]);
        let nov = vec![1.0; 8];
        let mut a = Archive::new(AddStrategy::Random { lambda_add: 6 }, &b);
        let added = a.add(&b, &nov, 0, &mut rng(1));
        assert_eq!(added.iter().filter(|&&x| x).count(), 6);
        assert!(!added[2]);
        assert_eq!(a.len(), 6);
        // Rows are copied whole and in candidate order.
        let first = added.iter().position(|&x| x).unwrap();
        assert_eq!(a.params()[0], 10.0 + first as f64);
        assert_eq!(a.trajectories().states_of(0), b.states_of(first));
        assert_eq!(a.generation(), &[0; 6]);
        // Fewer candidates than lambda_add: all of them.
        a.add(&batch(&[9.0]), &[2.0], 1, &mut rng(2));
        assert_eq!((a.len(), a.generation()[6], a.novelty()[6]), (7, 1, 2.0));
    }

    #[test]
    fn novel_adds_the_most_novel_with_stable_ties() {
        let b = batch(&[0.0, 1.0, 2.0, 3.0]);
        let mut a = Archive::new(AddStrategy::Novel { lambda_add: 2 }, &b);
        let added = a.add(&b, &[0.5, 2.0, 0.5, 0.4], 0, &mut rng(1));
        assert_eq!(added, vec![true, true, false, false]);
        assert_eq!(a.novelty(), &[0.5, 2.0]);
    }

    #[test]
    fn threshold_adapts() {
        let s = AddStrategy::Threshold {
            initial: 1.0,
            lower_after: 2,
            lower_factor: 0.5,
            raise_above: 1,
            raise_factor: 2.0,
        };
        let b = batch(&[0.0, 1.0, 2.0]);
        let mut a = Archive::new(s, &b);
        let r = &mut rng(0);
        assert_eq!(a.add(&b, &[0.1, 0.2, 0.3], 0, r), vec![false; 3]);
        assert_eq!(a.threshold(), 1.0);
        a.add(&b, &[0.1, 0.2, 0.3], 1, r);
        assert_eq!(a.threshold(), 0.5);
        assert_eq!(a.add(&b, &[0.6, 0.7, 0.3], 2, r), vec![true, true, false]);
        assert_eq!(a.threshold(), 1.0);
        assert_eq!(a.add(&b, &[1.5, 0.7, 0.3], 3, r), vec![true, false, false]);
        assert_eq!((a.threshold(), a.len()), (1.0, 3));
    }
}
