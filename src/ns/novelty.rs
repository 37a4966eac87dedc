//! Novelty: the mean distance of a behaviour descriptor to its `k` nearest neighbours.
//!
//! Every candidate scored is itself a member of the reference set (archive ∪ population, as in the
//! study's code), so exactly one point at distance zero — itself — is left out; duplicates of it
//! still count. When fewer than `k` other points exist, `k = min(k, available)`; a candidate with
//! no other point at all has novelty 0.
//!
//! Descriptors with a non-finite coordinate (a diverged model prediction) are left out of the
//! reference set and get novelty 0, so they are never preferred.
//!
//! The neighbour search is a kiddo [`ImmutableKdTree`] for descriptor dimensions 1 to 4 (a const
//! generic inner, dispatched on the runtime dimension), brute force otherwise. kiddo was measured
//! against the `kdtree` crate and brute force for 300–20 000 points in 2-D and 3-D: see the crate's
//! NS report (kiddo 3–45× faster than `kdtree`).

use std::num::NonZero;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// How per-member novelties are combined when an evaluator returns one descriptor per ensemble
/// member.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Aggregation {
    /// Novelty of the single (mean-prediction) descriptor; per-member descriptors are ignored.
    #[default]
    MeanPrediction,
    /// Sum over members of the novelty of each member's descriptor.
    Sum,
    /// Minimum over members.
    Min,
    /// Mean over members.
    Mean,
}

impl Aggregation {
    /// The name used in configuration files.
    pub fn name(self) -> &'static str {
        match self {
            Aggregation::MeanPrediction => "mean-prediction",
            Aggregation::Sum => "sum",
            Aggregation::Min => "min",
            Aggregation::Mean => "mean",
        }
    }
}

/// Below this many reference points brute force is as fast as building a tree.
const BRUTE_BELOW: usize = 64;

/// A nearest-neighbour index over a fixed set of points, `n × dim` row-major.
pub struct KnnIndex {
    dim: usize,
    len: usize,
    inner: Inner,
}

enum Inner {
    Brute(Vec<f64>),
    D1(ImmutableKdTree<f64, 1>),
    D2(ImmutableKdTree<f64, 2>),
    D3(ImmutableKdTree<f64, 3>),
    D4(ImmutableKdTree<f64, 4>),
}

fn tree<const D: usize>(points: &[f64]) -> Option<ImmutableKdTree<f64, D>> {
    let pts: Vec<[f64; D]> = points
        .chunks_exact(D)
        .map(|c| std::array::from_fn(|j| c[j]))
        .collect();
    ImmutableKdTree::new_from_slice(&pts).ok()
}

fn knn_tree<const D: usize>(t: &ImmutableKdTree<f64, D>, q: &[f64], n: usize, out: &mut Vec<f64>) {
    let q: [f64; D] = std::array::from_fn(|j| q[j]);
    let Some(n) = NonZero::new(n) else { return };
    let res = t.query(&q).nearest_n::<SquaredEuclidean<f64>>(n).execute();
    out.extend(res.iter().map(|r| r.distance));
}

impl KnnIndex {
    /// An index over `points` (`n × dim`, every coordinate finite).
    ///
    /// # Panics
    /// If `dim == 0` or `points.len()` is not a multiple of `dim` (internal shape bugs).
    #[track_caller]
    pub fn new(points: &[f64], dim: usize) -> Self {
        assert!(
            dim > 0 && points.len().is_multiple_of(dim),
            "points must be n × {dim}"
        );
        let len = points.len() / dim;
        let inner = if len < BRUTE_BELOW {
            None
        } else {
            match dim {
                1 => tree::<1>(points).map(Inner::D1),
                2 => tree::<2>(points).map(Inner::D2),
                3 => tree::<3>(points).map(Inner::D3),
                4 => tree::<4>(points).map(Inner::D4),
                _ => None,
            }
        }
        .unwrap_or_else(|| Inner::Brute(points.to_vec()));
        Self { dim, len, inner }
    }

    /// Number of points indexed.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when no point is indexed.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Squared distances from `q` to its `n` nearest indexed points (`n ≤ len`), ascending,
    /// appended to `out`.
    pub fn nearest_sq(&self, q: &[f64], n: usize, out: &mut Vec<f64>) {
        debug_assert_eq!(q.len(), self.dim);
        let n = n.min(self.len);
        match &self.inner {
            Inner::Brute(p) => {
                let start = out.len();
                out.extend(p.chunks_exact(self.dim).map(|y| sq_dist(q, y)));
                let d = &mut out[start..];
                if n < d.len() {
                    d.select_nth_unstable_by(n, f64::total_cmp);
                }
                out.truncate(start + n);
                out[start..].sort_unstable_by(f64::total_cmp);
            }
            Inner::D1(t) => knn_tree(t, q, n, out),
            Inner::D2(t) => knn_tree(t, q, n, out),
            Inner::D3(t) => knn_tree(t, q, n, out),
            Inner::D4(t) => knn_tree(t, q, n, out),
        }
    }

    /// Novelty of a point `q` that is itself one of the indexed points: the mean distance to its
    /// `min(k, len - 1)` nearest others (0 when there is no other point).
    pub fn novelty_of_member(&self, q: &[f64], k: usize, scratch: &mut Vec<f64>) -> f64 {
        let k = k.min(self.len.saturating_sub(1));
        if k == 0 {
            return 0.0;
        }
        scratch.clear();
        self.nearest_sq(q, k + 1, scratch);
        // The nearest is `q` itself at distance 0: leave exactly that one out.
        scratch[1..].iter().map(|d| d.sqrt()).sum::<f64>() / k as f64
    }
}

#[inline]
fn sq_dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

fn finite(p: &[f64]) -> bool {
    p.iter().all(|x| x.is_finite())
}

/// Novelty of every row of `population` (`m × dim`) against `archive` (`a × dim`) plus
/// `population`, each row itself excluded, with `k` nearest neighbours.
///
/// Rows with a non-finite coordinate are left out of the reference set and score 0. Queries run
/// in parallel; each result depends only on its own row, so the output is the same for any
/// number of threads.
pub fn novelty(archive: &[f64], population: &[f64], dim: usize, k: usize) -> Vec<f64> {
    let reference: Vec<f64> = archive
        .chunks_exact(dim)
        .chain(population.chunks_exact(dim))
        .filter(|p| finite(p))
        .flatten()
        .copied()
        .collect();
    let index = KnnIndex::new(&reference, dim);
    population
        .par_chunks_exact(dim)
        .with_min_len(32)
        .map_init(Vec::new, |scratch, q| {
            if finite(q) {
                index.novelty_of_member(q, k, scratch)
            } else {
                0.0
            }
        })
        .collect()
}

/// Novelty with per-member descriptors: `members` is `(n_members, m, dim)`. For member `j`, row
/// `i` is scored against `archive` plus the member-`j` descriptors of the whole population; the
/// per-member novelties are then combined by `agg` (which must not be
/// [`Aggregation::MeanPrediction`]: use [`novelty`] for that).
pub fn novelty_members(
    archive: &[f64],
    members: &[f64],
    n_members: usize,
    dim: usize,
    k: usize,
    agg: Aggregation,
) -> Vec<f64> {
    assert!(n_members > 0 && members.len().is_multiple_of(n_members * dim));
    let m = members.len() / (n_members * dim);
    let per: Vec<Vec<f64>> = members
        .chunks_exact(m * dim)
        .map(|pop| novelty(archive, pop, dim, k))
        .collect();
    (0..m)
        .map(|i| {
            let it = per.iter().map(|v| v[i]);
            match agg {
                Aggregation::Sum => it.sum(),
                Aggregation::Mean | Aggregation::MeanPrediction => it.sum::<f64>() / n_members as f64,
                Aggregation::Min => it.fold(f64::INFINITY, f64::min),
            }
        })
        .collect()
}

/// Brute-force reference for [`novelty`]: every distance computed and sorted.
pub fn novelty_brute(archive: &[f64], population: &[f64], dim: usize, k: usize) -> Vec<f64> {
    let a = archive.len() / dim;
    let refs: Vec<(usize, &[f64])> = archive
        .chunks_exact(dim)
        .chain(population.chunks_exact(dim))
        .enumerate()
        .filter(|(_, p)| finite(p))
        .collect();
    population
        .chunks_exact(dim)
        .enumerate()
        .map(|(i, q)| {
            if !finite(q) {
                return 0.0;
            }
            let mut d: Vec<f64> = refs
                .iter()
                .filter(|(j, _)| *j != a + i)
                .map(|(_, p)| sq_dist(q, p).sqrt())
                .collect();
            d.sort_by(f64::total_cmp);
            let k = k.min(d.len());
            if k == 0 {
                0.0
            } else {
                d[..k].iter().sum::<f64>() / k as f64
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn close(a: &[f64], b: &[f64]) -> bool {
        a.len() == b.len()
            && a.iter()
                .zip(b)
                .all(|(x, y)| (x - y).abs() <= 1e-9 * (1.0 + x.abs()))
    }

    /// A dimension, a `k`, and archive and population descriptors on a coarse grid mixed with
    /// uniform values, so that duplicates and exact distance ties are common.
    fn case() -> impl Strategy<Value = (usize, usize, Vec<f64>, Vec<f64>)> {
        (1usize..=5, 0usize..150, 1usize..120, 1usize..40).prop_flat_map(|(dim, a, m, k)| {
            let coord = prop_oneof![(-4i32..4).prop_map(|v| v as f64 * 0.25), -1.0f64..1.0];
            (
                Just(dim),
                Just(k),
                proptest::collection::vec(coord.clone(), a * dim),
                proptest::collection::vec(coord, m * dim),
            )
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(128))]
        #[test]
        fn kd_tree_equals_brute_force((dim, k, arch, pop) in case()) {
            let fast = novelty(&arch, &pop, dim, k);
            let slow = novelty_brute(&arch, &pop, dim, k);
            prop_assert!(close(&fast, &slow), "dim {} k {} a {} m {}\n{:?}\n{:?}",
                dim, k, arch.len() / dim, pop.len() / dim, fast, slow);
        }
    }

    #[test]
    fn large_sets_with_many_duplicates() {
        // 2000 points of which most coincide: more duplicates than a kd-tree bucket holds.
        for dim in [2, 3] {
            let arch: Vec<f64> = (0..1500 * dim).map(|i| ((i / dim) % 7) as f64 * 0.1).collect();
            let pop: Vec<f64> = (0..500 * dim).map(|i| ((i * 31) % 11) as f64 * 0.05).collect();
            for k in [1, 15, 200] {
                assert!(close(
                    &novelty(&arch, &pop, dim, k),
                    &novelty_brute(&arch, &pop, dim, k)
                ));
            }
        }
    }

    #[test]
    fn edge_cases() {
        // A lone individual and an empty archive: no neighbour, novelty 0.
        assert_eq!(novelty(&[], &[0.3, 0.4], 2, 15), vec![0.0]);
        // Two points: k clamps to 1.
        assert_eq!(novelty(&[], &[0.0, 0.0, 3.0, 4.0], 2, 15), vec![5.0, 5.0]);
        // Its duplicate in the archive counts as a neighbour at distance 0.
        assert_eq!(novelty(&[1.0, 1.0], &[1.0, 1.0, 1.0, 2.0], 2, 1), vec![0.0, 1.0]);
        // Non-finite rows are ignored and score 0.
        let v = novelty(&[f64::NAN, 0.0], &[0.0, 0.0, 0.0, 1.0, f64::INFINITY, 0.0], 2, 5);
        assert_eq!(v, vec![1.0, 1.0, 0.0]);
    }

    #[test]
    fn member_aggregation() {
        // Two members, two individuals, empty archive: each member's novelty is the distance.
        let members = [0.0, 0.0, 1.0, 0.0, /* member 1 */ 0.0, 0.0, 3.0, 0.0];
        let n = |agg| novelty_members(&[], &members, 2, 2, 1, agg);
        assert_eq!(n(Aggregation::Sum), vec![4.0, 4.0]);
        assert_eq!(n(Aggregation::Min), vec![1.0, 1.0]);
        assert_eq!(n(Aggregation::Mean), vec![2.0, 2.0]);
    }
}
