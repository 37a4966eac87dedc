//! Running a sweep (or one shard of it) into its folder.

use std::collections::BTreeMap;
use std::path::Path;

use rayon::prelude::*;

use super::cell::run_cell;
use super::grid::{Cell, cell_identity};
use super::results::{CellResult, SweepInfo, info, read_result, result_path, write_json};
use super::spec::Sweep;
use super::test_traj::{test_set, user_test_set};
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
    // A user's test file is read and checked before anything is created.
    let mut tests = BTreeMap::new();
    for env in &sw.envs {
        if let Some(t) = user_test_set(sw, env)? {
            tests.insert(env.clone(), t);
        }
    }
    for sub in ["cells", "test"] {
        let p = dir.join(sub);
        std::fs::create_dir_all(&p).map_err(|e| Error::io(&p, e))?;
    }
    write_shared_json(&dir.join("sweep.json"), &info(sw))?;
    let selected: Vec<&Cell> = sw
        .cells
        .iter()
        .filter(|c| shard.is_none_or(|s| c.index % s.count == s.index))
        .collect();
    let mut pending: Vec<&Cell> = Vec::new();
    let mut stale: Vec<&Cell> = Vec::new();
    for c in selected.iter().copied() {
        let identity = cell_identity(sw, c)?;
        match read_result(&result_path(dir, &c.id)) {
            // By id, seed and identity, not position: a value added to a list shifts the
            // indices of later cells, which keep their results (`report` re-indexes).
            Some(r) if r.id == c.id && r.seed == c.seed && r.identity == identity => {}
            Some(_) => {
                stale.push(c);
                pending.push(c);
            }
            None => pending.push(c),
        }
    }
    let skipped = selected.len() - pending.len();
    // The test sets first: a refused one leaves every finished cell in place.
    for c in pending.iter().filter(|c| c.model_based(sw)) {
        if !tests.contains_key(&c.env) {
            tests.insert(c.env.clone(), test_set(sw, dir, &c.env, progress)?);
        }
    }
    for c in stale {
        // Computed with another configuration (or a stale copy): redone from scratch, its run
        // folder too, so results never mix two configurations.
        let cell_dir = dir.join("cells").join(&c.id);
        std::fs::remove_dir_all(&cell_dir).map_err(|e| Error::io(&cell_dir, e))?;
    }
    progress.begin(pending.len(), skipped);
    let one = |c: &Cell| -> Result<()> {
        let r = run_cell(sw, c, dir, tests.get(&c.env))?;
        let p = result_path(dir, &c.id);
        let folder = p.parent().unwrap_or(dir);
        std::fs::create_dir_all(folder).map_err(|e| Error::io(folder, e))?;
        write_json(&p, &r)?;
        if !sw.keep_checkpoints {
            // The result is on disk: the run is finished and never resumed again, and its
            // checkpoints (two iterations' state) are most of the cell's folder.
            let ck = dir.join("cells").join(&c.id).join("run").join("checkpoints");
            if ck.exists() {
                std::fs::remove_dir_all(&ck).map_err(|e| Error::io(&ck, e))?;
            }
        }
        progress.cell(&r);
        Ok(())
    };
    let one = |c: &Cell| one(c).map_err(|e| Error::context(format!("cell {} ({})", c.index, c.id), e));
    let errors: Vec<Error> = if let Some(workers) = cell_workers(pending.len()) {
        cells_per_worker(&pending, workers, &one)?
    } else {
        pending
            .par_iter()
            .with_max_len(1)
            .filter_map(|c| one(c).err().map(|e| (c.index, e)))
            .collect::<Vec<_>>()
    }
    .into_iter()
    .map(|(_, e)| e)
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

/// Cells at least this many times the threads run one per thread, single-threaded inside.
const CELLS_PER_THREAD: usize = 4;

/// Threads that each run whole cells on a one-thread pool, when there are enough cells for
/// every thread (`None`: the cells share the global pool, parallel inside too). A cell on one
/// thread has no fork-joins (members, rollout steps) waiting for a thread another process has
/// taken; on 2 cores it measured the same CPU time as 2-thread kernels, the wall clock within
/// the noise of a loaded machine (README, "Reproducing the study").
fn cell_workers(pending: usize) -> Option<usize> {
    let threads = rayon::current_num_threads();
    (threads > 1 && pending >= CELLS_PER_THREAD * threads).then_some(threads)
}

/// Runs `cells` on `workers` threads, each taking the next cell in order on its own one-thread
/// rayon pool (results do not depend on the thread count). Returns the failed cells' errors in
/// cell order.
fn cells_per_worker(
    cells: &[&Cell],
    workers: usize,
    one: &(dyn Fn(&Cell) -> Result<()> + Sync),
) -> Result<Vec<(usize, Error)>> {
    let next = std::sync::atomic::AtomicUsize::new(0);
    let failed = std::sync::Mutex::new(Vec::new());
    let pools = (0..workers)
        .map(|_| rayon::ThreadPoolBuilder::new().num_threads(1).build())
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(|e| Error::invalid("sweep", format!("cannot start the worker threads: {e}")))?;
    std::thread::scope(|s| {
        for pool in &pools {
            s.spawn(|| {
                loop {
                    let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(c) = cells.get(k) else { break };
                    if let Err(e) = pool.install(|| one(c)) {
                        failed
                            .lock()
                            .unwrap_or_else(|p| p.into_inner())
                            .push((c.index, e));
                    }
                }
            });
        }
    });
    let mut failed = failed.into_inner().unwrap_or_else(|p| p.into_inner());
    failed.sort_by_key(|f| f.0);
    Ok(failed)
}

/// Writes `sweep.json` once: the first shard links it into place atomically; the others (and
/// reruns of the same grid) find it equal and leave it alone. A changed grid (a value added to a
/// list) replaces it, atomically: the cells' identities decide what is rerun.
fn write_shared_json(path: &Path, info: &SweepInfo) -> Result<()> {
    let same = |p: &Path| {
        std::fs::read_to_string(p)
            .ok()
            .and_then(|t| serde_json::from_str::<SweepInfo>(&t).ok())
            .is_some_and(|have| have == *info)
    };
    if same(path) {
        return Ok(());
    }
    if !path.exists() {
        let dir = path.parent().unwrap_or(Path::new("."));
        let tmp = dir.join(format!(".sweep.json.{}.part", std::process::id()));
        write_json(&tmp, info)?;
        let linked = std::fs::hard_link(&tmp, path);
        let _ = std::fs::remove_file(&tmp);
        match linked {
            Ok(()) => return Ok(()),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && same(path) => return Ok(()),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
            Err(e) => return Err(Error::io(path, e)),
        }
    }
    write_json(path, info)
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
