//! Transfer rules: which candidates of a search on the model go to the real system. One
//! implementation of [`TransferRule`] per rule; [`Transfer::rule`] picks it from the
//! configuration. A new rule is a new `Transfer` variant and one `impl TransferRule`.

use std::collections::BTreeMap;

use super::config::{CheckedRunConfig, Transfer};
use crate::ns::CoverageGrid;
use crate::ns::transfer_select::greedy_novel;

/// What a search on the model offers for transfer: descriptors as the model predicts them
/// (`n × d`, row order = the search's archive order) and the novelty each had when it joined.
pub struct Candidates<'a> {
    pub bd: &'a [f64],
    pub bd_dim: usize,
    pub novelty: &'a [f64],
}

impl Candidates<'_> {
    /// Number of candidates.
    pub fn len(&self) -> usize {
        self.novelty.len()
    }

    /// True when the search offered nothing.
    pub fn is_empty(&self) -> bool {
        self.novelty.is_empty()
    }
}

/// Chooses the candidates to evaluate for real.
pub trait TransferRule {
    /// Rows of `cand` to evaluate, in the order they are evaluated (at most `max`);
    /// `real_bd` (`r × d`) holds the descriptors of every real evaluation so far.
    fn select(&self, cand: &Candidates, real_bd: &[f64], max: usize) -> Vec<usize>;
}

/// `archive`: every candidate (the whole model archive), in archive order.
pub struct WholeArchive;

impl TransferRule for WholeArchive {
    fn select(&self, cand: &Candidates, _: &[f64], max: usize) -> Vec<usize> {
        (0..cand.len().min(max)).collect()
    }
}

/// `most-novel`: the `n` most novel candidates (by their novelty when added; ties: lower row), in
/// archive order.
pub struct MostNovel {
    pub n: usize,
}

impl TransferRule for MostNovel {
    fn select(&self, cand: &Candidates, _: &[f64], max: usize) -> Vec<usize> {
        let nov = cand.novelty;
        let mut rows: Vec<usize> = (0..nov.len()).collect();
        rows.sort_by(|&a, &b| nov[b].total_cmp(&nov[a]).then(a.cmp(&b)));
        rows.truncate(self.n);
        rows.sort_unstable();
        rows.truncate(max);
        rows
    }
}

/// `greedy`: up to `n` candidates aimed at the real system's gaps, as DA-QD chooses: each pick
/// is the candidate whose predicted descriptor is farthest (mean distance to its `k` nearest)
/// from every real evaluation so far and the picks before it. In pick order.
pub struct Greedy {
    pub n: usize,
    pub k: usize,
}

impl TransferRule for Greedy {
    fn select(&self, cand: &Candidates, real_bd: &[f64], max: usize) -> Vec<usize> {
        let eligible = vec![true; cand.len()];
        let n = self.n.min(max);
        greedy_novel(real_bd, cand.bd, cand.bd_dim, self.k, n, &eligible, 0.0).rows
    }
}

/// `empty-cells`: aims each pick at one empty cell of the real coverage grid
/// (`eval.coverage_cells`). Candidates predicted in a cell no real evaluation has reached are
/// grouped by cell; cells are taken by how many candidates the model predicts there (most first:
/// a cell many controllers are predicted to reach is one the model is surest of; ties: lower
/// cell), and each sends the candidate predicted nearest its centre. Picks left after every
/// predicted empty cell has one go to `greedy`'s choice among the rest.
pub struct EmptyCells {
    pub n: usize,
    pub k: usize,
    pub bounds: Vec<[f64; 2]>,
    pub cells: usize,
}

impl TransferRule for EmptyCells {
    fn select(&self, cand: &Candidates, real_bd: &[f64], max: usize) -> Vec<usize> {
        let (n, d) = (self.n.min(max), cand.bd_dim);
        let mut grid = CoverageGrid::new(&self.bounds, self.cells);
        grid.insert(real_bd);
        let mut by_cell: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
        for (i, b) in cand.bd.chunks_exact(d).enumerate() {
            if let Some(c) = grid.cell(b)
                && !grid.is_filled(c)
            {
                by_cell.entry(c).or_default().push(i);
            }
        }
        let mut cells: Vec<(usize, Vec<usize>)> = by_cell.into_iter().collect();
        cells.sort_by(|a, b| b.1.len().cmp(&a.1.len()).then(a.0.cmp(&b.0)));
        let dist2 = |b: &[f64], c: &[f64]| b.iter().zip(c).map(|(x, y)| (x - y) * (x - y)).sum::<f64>();
        let mut rows: Vec<usize> = cells
            .iter()
            .take(n)
            .map(|(c, members)| {
                let centre = grid.centre(*c);
                let row = |i: usize| &cand.bd[i * d..(i + 1) * d];
                *members
                    .iter()
                    .min_by(|&&a, &&b| {
                        dist2(row(a), &centre)
                            .total_cmp(&dist2(row(b), &centre))
                            .then(a.cmp(&b))
                    })
                    .expect("a cell holds a candidate")
            })
            .collect();
        if rows.len() < n {
            let mut reference = real_bd.to_vec();
            let mut eligible = vec![true; cand.len()];
            for &r in &rows {
                reference.extend_from_slice(&cand.bd[r * d..(r + 1) * d]);
                eligible[r] = false;
            }
            let more = greedy_novel(&reference, cand.bd, d, self.k, n - rows.len(), &eligible, 0.0);
            rows.extend(more.rows);
        }
        rows
    }
}

impl Transfer {
    /// The rule this configuration names, for an environment with descriptor `bounds`.
    pub fn rule(self, cfg: &CheckedRunConfig, bounds: &[[f64; 2]]) -> Box<dyn TransferRule> {
        let l = &cfg.cfg.loop_;
        match self {
            Transfer::Archive => Box::new(WholeArchive),
            Transfer::MostNovel => Box::new(MostNovel { n: l.n_transfer }),
            Transfer::Greedy => Box::new(Greedy {
                n: l.n_transfer,
                k: l.transfer_k,
            }),
            Transfer::EmptyCells => Box::new(EmptyCells {
                n: l.n_transfer,
                k: l.transfer_k,
                bounds: bounds.to_vec(),
                cells: cfg.eval_cells,
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cand<'a>(bd: &'a [f64], nov: &'a [f64]) -> Candidates<'a> {
        Candidates {
            bd,
            bd_dim: 2,
            novelty: nov,
        }
    }

    #[test]
    fn most_novel_keeps_archive_order_and_the_cap() {
        let bd = [0.0; 8];
        let nov = [0.1, 0.4, 0.3, 0.4];
        let r = MostNovel { n: 3 }.select(&cand(&bd, &nov), &[], 10);
        assert_eq!(r, vec![1, 2, 3]);
        assert_eq!(MostNovel { n: 3 }.select(&cand(&bd, &nov), &[], 2), vec![1, 2]);
        assert_eq!(WholeArchive.select(&cand(&bd, &nov), &[], 3), vec![0, 1, 2]);
    }

    #[test]
    fn greedy_aims_at_gaps_of_the_real_evaluations_and_spreads() {
        // Real evaluations crowd the lower-left corner; candidates: two near it, two far ones
        // close to each other, one far on its own.
        let real = [0.1, 0.1, 0.12, 0.1, 0.1, 0.12];
        let bd = [0.11, 0.11, 0.12, 0.11, 0.9, 0.9, 0.88, 0.9, 0.1, 0.9];
        let nov = [0.0; 5];
        let g = Greedy { n: 3, k: 1 };
        let r = g.select(&cand(&bd, &nov), &real, 10);
        // The far pair are equally novel against the real ones; after picking one, the other is
        // close to it, so the lone far candidate comes second.
        assert_eq!(r[..2], [2, 4]);
        assert_eq!(r[2], 3);
        // The budget caps it; nothing offered, nothing chosen.
        assert_eq!(g.select(&cand(&bd, &nov), &real, 1), vec![2]);
        assert!(g.select(&cand(&[], &[]), &real, 5).is_empty());
    }

    #[test]
    fn empty_cells_sends_one_per_predicted_empty_cell_surest_first() {
        let rule = EmptyCells {
            n: 3,
            k: 1,
            bounds: vec![[0.0, 1.0]; 2],
            cells: 10,
        };
        // Real evaluations fill cell (0, 0) only.
        let real = [0.05, 0.05];
        let bd = [
            0.06, 0.04, // 0: a filled cell
            0.55, 0.55, // 1: cell (5, 5), at its centre
            0.51, 0.59, // 2: cell (5, 5), off-centre
            0.52, 0.58, // 3: cell (5, 5)
            0.95, 0.15, // 4: cell (9, 1)
            0.91, 0.19, // 5: cell (9, 1)
            0.35, 0.75, // 6: cell (3, 7), alone
            0.3, 0.7, // 7: exactly on the corner of (3, 7)
        ];
        let nov = [0.0; 8];
        let r = rule.select(&cand(&bd, &nov), &real, 10);
        // (5, 5) has 3 candidates, (9, 1) 2, (3, 7) 2: nearest-centre representatives, surest
        // cell first; (3, 7) vs (9, 1) tie on count, lower cell number ((3, 7) = 37) first.
        assert_eq!(r, vec![1, 6, 4]);
        // More picks than predicted empty cells: the rest by greedy novelty, never a repeat.
        let r = EmptyCells { n: 6, ..rule }.select(&cand(&bd, &nov), &real, 10);
        assert_eq!(r[..3], [1, 6, 4]);
        assert_eq!(r.len(), 6);
        let mut u = r.clone();
        u.sort_unstable();
        u.dedup();
        assert_eq!(u.len(), 6);
        assert!(!r.contains(&0), "the filled cell's candidate is the least novel");
    }
}
