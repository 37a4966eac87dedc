//! Choosing which model-archive members go to the real system, aimed at the real system's gaps
//! (as DA-QD does): a candidate's worth is the novelty of its *predicted* descriptor against every
//! real evaluation so far, not against the model's own archive.
//!
//! [`greedy_novel`] picks one candidate at a time, the most novel against the real descriptors
//! plus the candidates already picked, so one transfer spreads instead of sending many candidates
//! into the same gap. [`member_spread`] measures how much the ensemble's members disagree on a
//! candidate's descriptor, so candidates whose prediction is unreliable can be left out.
//! Everything here is deterministic: ties go to the lowest index.

/// Euclidean distance of two descriptors.
fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

/// Inserts `x` into the ascending list `best` of at most `k` smallest values.
fn push_smallest(best: &mut Vec<f64>, k: usize, x: f64) {
    if best.len() == k && best.last().is_some_and(|&l| x >= l) {
        return;
    }
    let at = best.partition_point(|&v| v <= x);
    best.insert(at, x);
    best.truncate(k);
}

/// Mean of the (up to `k`) smallest distances; infinite when there is no reference at all.
fn mean_of(best: &[f64]) -> f64 {
    if best.is_empty() {
        f64::INFINITY
    } else {
        best.iter().sum::<f64>() / best.len() as f64
    }
}

/// What [`greedy_novel`] chose.
#[derive(Debug, Clone, PartialEq)]
pub struct Selection {
    /// Chosen candidate rows, in the order they were picked.
    pub rows: Vec<usize>,
    /// The novelty each had when it was picked (against the reference and the earlier picks).
    pub novelty: Vec<f64>,
}

/// Greedily picks up to `n` of the candidate descriptors `cand` (`m × d`) whose `eligible` flag
/// is set: each pick is the candidate whose mean distance to its `k` nearest neighbours among
/// `reference` (`r × d`) and the candidates picked before it is largest (ties: lowest row). Stops
/// early when the best remaining novelty is below `min_novelty` (DA-QD's `t_nov`; 0 disables it).
///
/// # Panics
/// If `eligible` does not hold one flag per candidate, or `k` or `d` is 0.
pub fn greedy_novel(
    reference: &[f64],
    cand: &[f64],
    d: usize,
    k: usize,
    n: usize,
    eligible: &[bool],
    min_novelty: f64,
) -> Selection {
    assert!(d > 0 && k > 0, "descriptor dimension and k must be positive");
    let m = cand.len() / d;
    assert_eq!(eligible.len(), m, "one eligibility flag per candidate");
    let mut best: Vec<Vec<f64>> = cand
        .chunks_exact(d)
        .map(|c| {
            let mut b = Vec::with_capacity(k + 1);
            for r in reference.chunks_exact(d) {
                push_smallest(&mut b, k, dist(c, r));
            }
            b
        })
        .collect();
    let mut open: Vec<bool> = eligible.to_vec();
    let mut sel = Selection {
        rows: vec![],
        novelty: vec![],
    };
    while sel.rows.len() < n {
        let mut pick: Option<(usize, f64)> = None;
        for (i, b) in best.iter().enumerate() {
            if !open[i] {
                continue;
            }
            let nov = mean_of(b);
            if pick.is_none_or(|(_, p)| nov > p) {
                pick = Some((i, nov));
            }
        }
        let Some((i, nov)) = pick else { break };
        if nov < min_novelty {
            break;
        }
        open[i] = false;
        sel.rows.push(i);
        sel.novelty.push(nov);
        let chosen = &cand[i * d..(i + 1) * d];
        for (j, b) in best.iter_mut().enumerate() {
            if open[j] {
                push_smallest(b, k, dist(&cand[j * d..(j + 1) * d], chosen));
            }
        }
    }
    sel
}

/// How far the members' descriptors of each candidate lie from their mean: for candidate `i`,
/// the mean over members of the Euclidean distance between member `j`'s descriptor and the
/// members' mean descriptor. `members` is `(members, n, d)` row-major, as
/// [`crate::ns::MemberDescriptors`] holds it.
pub fn member_spread(members: &[f64], m: usize, n: usize, d: usize) -> Vec<f64> {
    assert_eq!(members.len(), m * n * d, "(members, n, d) descriptors");
    let mut mean = vec![0.0; d];
    (0..n)
        .map(|i| {
            mean.fill(0.0);
            for j in 0..m {
                for (x, y) in mean
                    .iter_mut()
                    .zip(&members[(j * n + i) * d..(j * n + i + 1) * d])
                {
                    *x += y / m as f64;
                }
            }
            (0..m)
                .map(|j| dist(&members[(j * n + i) * d..(j * n + i + 1) * d], &mean))
                .sum::<f64>()
                / m as f64
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn picks_spread_away_from_the_reference_and_each_other() {
        // Reference at the origin; candidates: two near each other far away, one mid-way, one on
        // top of the reference.
        let reference = [0.0, 0.0];
        let cand = [1.0, 1.0, 1.01, 1.0, 0.5, 0.0, 0.0, 0.01];
        let all = [true; 4];
        let s = greedy_novel(&reference, &cand, 2, 1, 3, &all, 0.0);
        // The farthest first; then the mid-way one (the first pick's twin is now 0.01 from it);
        // then one of the two left at 0.01.
        assert_eq!(s.rows[0], 1);
        assert_eq!(s.rows[1], 2);
        assert_eq!(s.rows.len(), 3);
        assert!((s.novelty[0] - (1.01f64 * 1.01 + 1.0).sqrt()).abs() < 1e-12);
        assert!((s.novelty[1] - 0.5).abs() < 1e-12);
        assert!((s.novelty[2] - 0.01).abs() < 1e-9);
        // Plain most-novel-against-the-reference would have sent both twins.
    }

    #[test]
    fn threshold_ineligible_and_empty_reference() {
        let cand = [0.0, 0.0, 0.1, 0.0, 0.9, 0.0];
        // No reference: the first pick has infinite novelty and is the lowest eligible row.
        let s = greedy_novel(&[], &cand, 2, 3, 3, &[false, true, true], 0.0);
        assert_eq!(s.rows, vec![1, 2]);
        assert!(s.novelty[0].is_infinite());
        assert!((s.novelty[1] - 0.8).abs() < 1e-12);
        // A threshold stops the transfer once nothing novel enough is left.
        let s = greedy_novel(&[0.0, 0.0], &cand, 2, 1, 3, &[true; 3], 0.5);
        assert_eq!(s.rows, vec![2]);
        // k = 2 averages the two nearest: candidate 0 sits at distances (0, 0.5) from
        // {(0,0), (0.5,0)}; candidate 1 at (0.1, 0.4); candidate 2 at (0.4, 0.9).
        let s = greedy_novel(&[0.0, 0.0, 0.5, 0.0], &cand, 2, 2, 1, &[true; 3], 0.0);
        assert_eq!(s.rows, vec![2]);
        assert!((s.novelty[0] - 0.65).abs() < 1e-12);
    }

    #[test]
    fn spread_is_zero_when_members_agree() {
        // 2 members, 2 candidates, 1-D: candidate 0 agrees (0.3, 0.3), candidate 1 does not
        // (0.0, 1.0).
        let members = [0.3, 0.0, 0.3, 1.0];
        let s = member_spread(&members, 2, 2, 1);
        assert_eq!(s[0], 0.0);
        assert!((s[1] - 0.5).abs() < 1e-12);
    }

    #[test]
    fn push_smallest_keeps_the_k_smallest_sorted() {
        let mut b = vec![];
        for x in [5.0, 1.0, 3.0, 0.5, 4.0, 1.0] {
            push_smallest(&mut b, 3, x);
        }
        assert_eq!(b, vec![0.5, 1.0, 1.0]);
    }
}
