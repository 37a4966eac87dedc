//! Seeding. One seed per run; every task derives its own generator from (run seed, task index),
//! so results do not depend on how tasks are spread over threads.

use rand::SeedableRng;

/// The generator used everywhere: portable and reproducible across platforms and crate versions.
pub type Rng = rand_pcg::Pcg64;

/// SplitMix64 finaliser: a bijective mix so that nearby (seed, index) pairs give unrelated streams.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A seed for task `index` of a run seeded with `seed`.
pub fn derive_seed(seed: u64, index: u64) -> u64 {
    mix(mix(seed) ^ mix(index.wrapping_add(0x5851_F42D_4C95_7F2D)))
}

/// The generator of a run seeded with `seed`.
pub fn rng(seed: u64) -> Rng {
    Rng::seed_from_u64(mix(seed))
}

/// The generator of task `index` of a run seeded with `seed`.
pub fn task_rng(seed: u64, index: u64) -> Rng {
    Rng::seed_from_u64(derive_seed(seed, index))
}

/// The seed plan of a run: every named random stream of the experiment layer, mapped to its
/// seed in this one place. `mbns run`, a sweep cell and every method derive their seeds here,
/// so the same (run seed, stream) gives the same bits wherever it is asked for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    /// The initializer's episodes (the model method's bootstrap data).
    Gather,
    /// Training the model searched on in iteration `k` (0: the bootstrap model).
    Train(u64),
    /// Novelty Search on the model in iteration `k`.
    Search(u64),
    /// The model evaluator's stochastic propagation in iteration `k`.
    ModelEval(u64),
    /// Prediction errors of iteration `k`'s model on the transferred individuals.
    ModelLoop(u64),
    /// The model evaluator on the fixed test set in iteration `k`.
    Test(u64),
    /// Prediction errors of iteration `k`'s model on the fixed test set.
    TestLoop(u64),
    /// A sweep cell's prediction errors on the shared test trajectories.
    CellTest,
    /// Novelty Search on the real system (`real-ns`).
    RealNs,
    /// The `k`-th batch of a random method.
    RandomBatch(u64),
}

/// Decorrelates the closed-loop prediction-error stream from the evaluator stream it pairs with.
const LOOP_SALT: u64 = 0x5eed;

impl Stream {
    /// The seed of this stream in a run seeded with `run_seed`.
    pub fn seed(self, run_seed: u64) -> u64 {
        let of = |stream: u64, k: u64| derive_seed(derive_seed(run_seed, stream), k);
        match self {
            Stream::Gather => derive_seed(run_seed, 1),
            Stream::Train(k) => of(2, k),
            Stream::Search(k) => of(3, k),
            Stream::ModelEval(k) => of(4, k),
            Stream::ModelLoop(k) => of(4, k) ^ LOOP_SALT,
            Stream::Test(k) => of(5, k),
            Stream::TestLoop(k) => of(5, k) ^ LOOP_SALT,
            Stream::CellTest => derive_seed(run_seed, 5),
            Stream::RealNs => derive_seed(run_seed, 6),
            Stream::RandomBatch(k) => of(7, k),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_distinct() {
        let all = [
            Stream::Gather,
            Stream::Train(0),
            Stream::Train(1),
            Stream::Search(0),
            Stream::ModelEval(0),
            Stream::ModelLoop(0),
            Stream::Test(0),
            Stream::TestLoop(0),
            Stream::CellTest,
            Stream::RealNs,
            Stream::RandomBatch(0),
        ];
        let seeds: std::collections::BTreeSet<u64> = all.iter().map(|s| s.seed(7)).collect();
        assert_eq!(seeds.len(), all.len());
    }
}
