//! Coverage against real evaluations: how many grid cells the descriptors of the first `n`
//! evaluations fill, for every `n`, and the efficiency ratio built on it.
//!
//! A [`CoverageCurve`] stores only the evaluation count at which each new cell was first filled,
//! so the coverage of any prefix and the first prefix reaching a coverage are exact look-ups.
//! Cells follow [`CoverageGrid`]'s rule (descriptors out of bounds fill nothing).

use crate::ns::CoverageGrid;

/// Coverage of every prefix of a sequence of descriptors (in evaluation order) on a grid.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CoverageCurve {
    /// Cells of the grid in total.
    pub total_cells: usize,
    /// Evaluations in the sequence.
    pub evaluations: usize,
    /// `fills[j]`: the prefix length (1-based evaluation count) at which the `(j + 1)`-th distinct
    /// cell was filled; increasing.
    pub fills: Vec<usize>,
}

impl CoverageCurve {
    /// The curve of `bds` (`n × bounds.len()`, evaluation order) on `cells` per dimension.
    pub fn new(bds: &[f64], bounds: &[[f64; 2]], cells: usize) -> Self {
        let d = bounds.len();
        let grid = CoverageGrid::new(bounds, cells);
        let total = cells.pow(d as u32);
        let mut seen = vec![false; total];
        let mut fills = Vec::new();
        let n = if d == 0 { 0 } else { bds.len() / d };
        for (i, bd) in bds.chunks_exact(d.max(1)).take(n).enumerate() {
            if let Some(c) = grid.cell(bd)
                && !seen[c]
            {
                seen[c] = true;
                fills.push(i + 1);
            }
        }
        Self {
            total_cells: total,
            evaluations: n,
            fills,
        }
    }

    /// Cells filled by the first `n` evaluations.
    pub fn cells_at(&self, n: usize) -> usize {
        self.fills.partition_point(|&f| f <= n)
    }

    /// Coverage (fraction of cells) of the first `n` evaluations (all of them if `n` is larger).
    pub fn at(&self, n: usize) -> f64 {
        self.cells_at(n) as f64 / self.total_cells as f64
    }

    /// Coverage after all evaluations.
    pub fn final_coverage(&self) -> f64 {
        self.fills.len() as f64 / self.total_cells as f64
    }

    /// The smallest evaluation count whose prefix fills at least `cells` cells (`Some(0)` for 0
    /// cells), or `None` if the whole sequence does not.
    pub fn first_reaching_cells(&self, cells: usize) -> Option<usize> {
        match cells {
            0 => Some(0),
            c => self.fills.get(c - 1).copied(),
        }
    }

    /// The smallest evaluation count reaching `coverage` (as a fraction; compared in whole cells,
    /// so a coverage read off another curve on the same grid is matched exactly).
    pub fn first_reaching(&self, coverage: f64) -> Option<usize> {
        self.first_reaching_cells(cells_of(coverage, self.total_cells))
    }
}

/// Whole cells a coverage stands for on a grid of `total` cells (rounded to the nearest cell).
pub fn cells_of(coverage: f64, total: usize) -> usize {
    (coverage * total as f64).round().max(0.0) as usize
}

/// The efficiency ratio for one seed: a method spent `budget` real evaluations to fill `cells`
/// cells; each baseline curve (same grid) first fills as many after some count. Returns the
/// smallest such count over the baselines (a baseline that never gets there counts as its length
/// + 1), whether that count is a lower bound only (every baseline fell short), and the ratio
/// `count / budget`.
pub fn efficiency_ratio(cells: usize, budget: usize, baselines: &[&CoverageCurve]) -> Ratio {
    let mut best: Option<(usize, bool)> = None;
    for b in baselines {
        let (n, short) = match b.first_reaching_cells(cells) {
            Some(n) => (n, false),
            None => (b.evaluations + 1, true),
        };
        best = match best {
            Some((m, s)) if m < n || (m == n && !s) => Some((m, s)),
            _ => Some((n, short)),
        };
    }
    let (n, short) = best.unwrap_or((0, true));
    Ratio {
        baseline_evaluations: n,
        lower_bound: short,
        ratio: n as f64 / budget.max(1) as f64,
    }
}

/// See [`efficiency_ratio`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Ratio {
    /// Real evaluations the strongest baseline needs to match.
    pub baseline_evaluations: usize,
    /// Every baseline fell short: the count (and ratio) is a lower bound, "> …".
    pub lower_bound: bool,
    /// `baseline_evaluations / budget`.
    pub ratio: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    const B: [[f64; 2]; 2] = [[0.0, 1.0], [0.0, 1.0]];

    #[test]
    fn fills_count_new_cells_in_order() {
        // 2 × 2 grid: cells (0,0), (0,0) again, out of bounds, (1,1), (0,1).
        let bds = [0.1, 0.1, 0.2, 0.2, 1.5, 0.5, 0.9, 0.9, 0.1, 0.9];
        let c = CoverageCurve::new(&bds, &B, 2);
        assert_eq!(c.fills, vec![1, 4, 5]);
        assert_eq!(c.evaluations, 5);
        assert_eq!(c.total_cells, 4);
        assert_eq!(c.cells_at(0), 0);
        assert_eq!(c.cells_at(3), 1);
        assert_eq!(c.at(4), 0.5);
        assert_eq!(c.at(100), 0.75);
        assert_eq!(c.final_coverage(), 0.75);
        for n in 0..=5 {
            let g = crate::ns::coverage(&bds[..2 * n], &B, 2);
            assert_eq!(c.at(n), g, "prefix {n} agrees with ns::coverage");
        }
    }

    #[test]
    fn first_reaching_is_the_first_prefix() {
        let bds = [0.1, 0.1, 0.9, 0.9, 0.9, 0.8, 0.1, 0.9];
        let c = CoverageCurve::new(&bds, &B, 2);
        assert_eq!(c.first_reaching(0.0), Some(0));
        assert_eq!(c.first_reaching(0.25), Some(1));
        assert_eq!(c.first_reaching(0.5), Some(2));
        assert_eq!(c.first_reaching(0.75), Some(4));
        assert_eq!(c.first_reaching(1.0), None);
        // A coverage read off a 10 × 10 curve maps back to its cell count.
        assert_eq!(cells_of(0.59, 100), 59);
        assert_eq!(cells_of(0.07, 100), 7);
    }

    #[test]
    fn ratio_takes_the_strongest_baseline_and_marks_shortfalls() {
        let slow = CoverageCurve {
            total_cells: 100,
            evaluations: 10_000,
            fills: (1..=60).map(|j| j * 100).collect(),
        };
        let fast = CoverageCurve {
            total_cells: 100,
            evaluations: 10_000,
            fills: (1..=50).map(|j| j * 40).collect(),
        };
        let r = efficiency_ratio(50, 200, &[&slow, &fast]);
        assert_eq!(r.baseline_evaluations, 2000);
        assert!(!r.lower_bound);
        assert_eq!(r.ratio, 10.0);
        // Only `slow` reaches 55 cells.
        let r = efficiency_ratio(55, 200, &[&slow, &fast]);
        assert_eq!((r.baseline_evaluations, r.lower_bound), (5500, false));
        // Nobody reaches 70: the longest sequence + 1, a lower bound.
        let r = efficiency_ratio(70, 100, &[&slow, &fast]);
        assert_eq!((r.baseline_evaluations, r.lower_bound), (10_001, true));
        assert!((r.ratio - 100.01).abs() < 1e-12);
    }
}
