//! Transfer rules: which members of a search on the model go to the real system. One
//! implementation of [`TransferRule`] per rule; [`Transfer::rule`] picks it from the
//! configuration. A new rule is a new `Transfer` variant and one `impl TransferRule`.

use super::config::{CheckedRunConfig, Transfer};
use crate::ns::NsResult;

/// Chooses the rows of a model search's archive to evaluate for real.
pub trait TransferRule {
    /// Rows of `res.archive` to evaluate, in the order they are evaluated (at most `max`).
    fn select(&self, res: &NsResult, max: usize) -> Vec<usize>;
}

/// `archive`: every member of the model archive, in archive order.
pub struct WholeArchive;

impl TransferRule for WholeArchive {
    fn select(&self, res: &NsResult, max: usize) -> Vec<usize> {
        (0..res.archive.len().min(max)).collect()
    }
}

/// `most-novel`: the `n` most novel members (by their novelty when added; ties: lower row), in
/// archive order.
pub struct MostNovel {
    pub n: usize,
}

impl TransferRule for MostNovel {
    fn select(&self, res: &NsResult, max: usize) -> Vec<usize> {
        let nov = res.archive.novelty();
        let mut rows: Vec<usize> = (0..nov.len()).collect();
        rows.sort_by(|&a, &b| nov[b].total_cmp(&nov[a]).then(a.cmp(&b)));
        rows.truncate(self.n);
        rows.sort_unstable();
        rows.truncate(max);
        rows
    }
}

impl Transfer {
    /// The rule this configuration names.
    pub fn rule(self, cfg: &CheckedRunConfig) -> Box<dyn TransferRule> {
        match self {
            Transfer::Archive => Box::new(WholeArchive),
            Transfer::MostNovel => Box::new(MostNovel {
                n: cfg.cfg.loop_.n_transfer,
            }),
        }
    }
}
