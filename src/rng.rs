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
