//! Running a sweep (or one shard of it) into its folder.

use std::collections::BTreeMap;
use std::path::Path;

use rayon::prelude::*;

use super::cell::run_cell;
use super::grid::{Cell, cell_identity};
use super::results::{CellResult, info, read_result, result_path, write_json};
use super::spec::Sweep;
use super::test_traj::test_set;
use crate::{Error, Result};

/// `--shard I/N`: only cells with `index % N == I`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// `I`, in `0..N`.
    pub index: usize,
    /// `N`, at least 1.
    pub count: usize,
}

impl std::str::FromStr for Shard {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        let bad = || Error::invalid("--shard", format!("'{s}': expected I/N with 0 <= I < N"));
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let (index, count): (usize, usize) = (
            i.trim().parse().map_err(|_| bad())?,
            n.trim().parse().map_err(|_| bad())?,
        );
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }
}

/// Progress of a sweep, for the CLI's bar. Called from worker threads.
pub trait SweepProgress: Sync {
    /// Cells about to run, and cells of the shard already finished.
    fn begin(&self, pending: usize, finished: usize);
    /// Free-form status (test trajectories being made).
    fn message(&self, msg: &str);
    /// A cell finished.
    fn cell(&self, r: &CellResult);
}

/// A [`SweepProgress`] that ignores everything.
pub struct QuietSweep;

impl SweepProgress for QuietSweep {
    fn begin(&self, _: usize, _: usize) {}
    fn message(&self, _: &str) {}
    fn cell(&self, _: &CellResult) {}
}

/// What a sweep call did.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepOutcome {
    /// Cells of the shard.
    pub selected: usize,
    /// Of those, finished before this call.
    pub skipped: usize,
    /// Run by this call.
    pub ran: usize,
}

/// Runs the cells of `shard` (all without) that have no result yet, in parallel, into `dir`.
///
/// Creates `dir/sweep.json`, the shared test trajectories the cells need, and
/// `dir/cells/<id>/result.json` per finished cell. A failing cell does not stop the others; the
/// first error is returned at the end.
pub fn run(
    sw: &Sweep,
    dir: &Path,
    shard: Option<Shard>,
    progress: &dyn SweepProgress,
) -> Result<SweepOutcome> {
    for sub in ["cells", "test"] {
        let p = dir.join(sub);
        std::fs::create_dir_all(&p).map_err(|e| Error::io(&p, e))?;
    }
    write_json(&dir.join("sweep.json"), &info(sw))?;
    let selected: Vec<&Cell> = sw
        .cells
        .iter()
        .filter(|c| shard.is_none_or(|s| c.index % s.count == s.index))
        .collect();
    let mut pending: Vec<&Cell> = Vec::new();
    for c in selected.iter().copied() {
        let identity = cell_identity(sw, c)?;
        match read_result(&result_path(dir, &c.id)) {
            Some(r) if r.index == c.index && r.seed == c.seed && r.identity == identity => {}
            Some(_) => {
                // Computed with another configuration (or a stale copy): redone from scratch,
                // its run folder too, so results never mix two configurations.
                let cell_dir = dir.join("cells").join(&c.id);
                std::fs::remove_dir_all(&cell_dir).map_err(|e| Error::io(&cell_dir, e))?;
                pending.push(c);
            }
            None => pending.push(c),
        }
    }
    let skipped = selected.len() - pending.len();
    let mut tests = BTreeMap::new();
    for c in &pending {
        if !tests.contains_key(&c.env) {
            tests.insert(c.env.clone(), test_set(sw, dir, &c.env, progress)?);
        }
    }
    progress.begin(pending.len(), skipped);
    let errors: Vec<Error> = pending
        .par_iter()
        .with_max_len(1)
        .filter_map(|c| {
            let r = (|| {
                let r = run_cell(sw, c, dir, &tests[&c.env])?;
                let p = result_path(dir, &c.id);
                let folder = p.parent().unwrap_or(dir);
                std::fs::create_dir_all(folder).map_err(|e| Error::io(folder, e))?;
                write_json(&p, &r)?;
                progress.cell(&r);
                Ok::<_, Error>(())
            })();
            r.err()
                .map(|e| Error::invalid(format!("cell {} ({})", c.index, c.id), e.to_string()))
        })
        .collect();
    if let Some(e) = errors.into_iter().next() {
        return Err(e);
    }
    Ok(SweepOutcome {
        selected: selected.len(),
        skipped,
        ran: pending.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shard_parsing() {
        assert_eq!("1/3".parse::<Shard>().unwrap(), Shard { index: 1, count: 3 });
        for bad in ["3/3", "x/2", "1", "0/0", "-1/2"] {
            assert!(bad.parse::<Shard>().is_err(), "{bad}");
        }
    }
}
