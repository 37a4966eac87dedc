//! The record of every real evaluation of a run, in the order they were spent: descriptor,
//! iteration (−1 for the initializer's episodes) and controller parameters (NaN for episodes that
//! were no controller, such as random action sequences).
//!
//! In memory it is three growing arrays; on disk, `checkpoints/evaluated.log` is append-only
//! (fixed-size little-endian rows: iteration as i64, then `bd_dim` and `n_params` f64), so a
//! long run never rewrites its history. A checkpoint records how many rows it covers; resuming
//! cuts the log back to that many. The run's `evaluated.npz` is written from it at the end.

use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

use crate::data::npz::{Array, write_npz};
use crate::ns::CoverageGrid;
use crate::policy::Trajectories;
use crate::{Error, Result};

/// Every real evaluation so far.
pub struct EvalLog {
    bd_dim: usize,
    n_params: usize,
    pub bd: Vec<f64>,
    pub iteration: Vec<i64>,
    pub params: Vec<f64>,
    /// Rows already appended to the file.
    flushed: usize,
    /// The `eval.coverage_cells` grid of every descriptor so far.
    grid: CoverageGrid,
}

impl EvalLog {
    /// An empty log for descriptors of `bounds.len()` dimensions and controllers of `n_params`,
    /// measuring coverage with `cells` per dimension.
    pub fn new(bounds: &[[f64; 2]], n_params: usize, cells: usize) -> Self {
        Self {
            bd_dim: bounds.len(),
            n_params,
            bd: vec![],
            iteration: vec![],
            params: vec![],
            flushed: 0,
            grid: CoverageGrid::new(bounds, cells),
        }
    }

    /// Rows so far.
    pub fn len(&self) -> usize {
        self.iteration.len()
    }

    /// True before the first evaluation.
    pub fn is_empty(&self) -> bool {
        self.iteration.is_empty()
    }

    /// Records the rows of `tr` as evaluated in `iteration` (−1: the initializer).
    pub fn push(&mut self, tr: &Trajectories, iteration: i64) {
        assert_eq!(tr.bd_dim, self.bd_dim, "descriptor dimensions");
        self.bd.extend_from_slice(&tr.bd[..tr.n * self.bd_dim]);
        self.grid.insert(&tr.bd[..tr.n * self.bd_dim]);
        self.iteration.extend(std::iter::repeat_n(iteration, tr.n));
        if tr.n_params == self.n_params {
            self.params.extend_from_slice(&tr.params[..tr.n * self.n_params]);
        } else {
            self.params
                .extend(std::iter::repeat_n(f64::NAN, tr.n * self.n_params));
        }
    }

    /// Coverage of every descriptor so far on the log's grid.
    pub fn coverage(&self) -> f64 {
        self.grid.coverage()
    }

    fn row_bytes(&self) -> usize {
        8 * (1 + self.bd_dim + self.n_params)
    }

    /// Appends the rows not yet on disk to `path` (created if missing).
    pub fn flush(&mut self, path: &Path) -> Result<()> {
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(|e| Error::io(path, e))?;
        let (d, p) = (self.bd_dim, self.n_params);
        let mut buf = Vec::with_capacity((self.len() - self.flushed) * self.row_bytes());
        for i in self.flushed..self.len() {
            buf.extend_from_slice(&self.iteration[i].to_le_bytes());
            for x in &self.bd[i * d..(i + 1) * d] {
                buf.extend_from_slice(&x.to_le_bytes());
            }
            for x in &self.params[i * p..(i + 1) * p] {
                buf.extend_from_slice(&x.to_le_bytes());
            }
        }
        f.write_all(&buf).map_err(|e| Error::io(path, e))?;
        f.sync_data().map_err(|e| Error::io(path, e))?;
        self.flushed = self.len();
        Ok(())
    }

    /// Reads the first `rows` rows of `path` and cuts the file there (rows after them belong to
    /// iterations a resumed run does again).
    pub fn read(
        path: &Path,
        rows: usize,
        bounds: &[[f64; 2]],
        n_params: usize,
        cells: usize,
    ) -> Result<Self> {
        let mut log = Self::new(bounds, n_params, cells);
        let want = rows * log.row_bytes();
        let mut f = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)
            .map_err(|e| Error::io(path, e))?;
        let have = f.metadata().map_err(|e| Error::io(path, e))?.len() as usize;
        if have < want {
            return Err(Error::bad_file(
                path,
                format!(
                    "{have} bytes, but the checkpoint needs {rows} rows of {} bytes",
                    log.row_bytes()
                ),
            ));
        }
        let mut buf = vec![0u8; want];
        f.seek(std::io::SeekFrom::Start(0))
            .map_err(|e| Error::io(path, e))?;
        f.read_exact(&mut buf).map_err(|e| Error::io(path, e))?;
        f.set_len(want as u64).map_err(|e| Error::io(path, e))?;
        let (d, p) = (log.bd_dim, log.n_params);
        let num = |b: &[u8]| <[u8; 8]>::try_from(b).expect("8 bytes");
        let mut bd = vec![0.0; d];
        for row in buf.chunks_exact(log.row_bytes()) {
            let mut w = row.chunks_exact(8);
            log.iteration
                .push(i64::from_le_bytes(num(w.next().expect("iteration"))));
            for x in bd.iter_mut() {
                *x = f64::from_le_bytes(num(w.next().expect("bd")));
            }
            log.bd.extend_from_slice(&bd);
            log.params.extend(w.take(p).map(|b| f64::from_le_bytes(num(b))));
        }
        log.grid.insert(&log.bd);
        log.flushed = rows;
        Ok(log)
    }

    /// Writes `evaluated.npz`: `bd (N, d)`, `iteration (N,)`, `params (N, P)`.
    pub fn write_npz(&self, path: impl Into<PathBuf>) -> Result<()> {
        let n = self.len();
        write_npz(
            path.into(),
            &[
                ("bd", Array::f64(&[n, self.bd_dim], self.bd.clone())),
                ("iteration", Array::i64(&[n], self.iteration.clone())),
                ("params", Array::f64(&[n, self.n_params], self.params.clone())),
            ],
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_log_round_trips_and_is_cut_back_on_resume() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("evaluated.log");
        let env = crate::env::make("redundant_arm").unwrap();
        let p = crate::policy::Controller::new(env.obs_dim(), env.act_dim()).n_params();
        let params: Vec<f64> = (0..3 * p).map(|i| (i % 11) as f64 / 5.0 - 1.0).collect();
        let tr = crate::policy::rollout(env.as_ref(), &params);
        let mut log = EvalLog::new(env.bd_bounds(), p, 10);
        log.push(&tr, -1);
        log.flush(&path).unwrap();
        log.push(&tr, 0);
        log.flush(&path).unwrap();
        let back = EvalLog::read(&path, 3, env.bd_bounds(), p, 10).unwrap();
        assert_eq!(back.iteration, vec![-1; 3]);
        assert_eq!(back.bd, tr.bd);
        assert_eq!(back.params, params);
        assert_eq!(back.coverage(), log.coverage());
        assert_eq!(
            std::fs::metadata(&path).unwrap().len() as usize,
            3 * 8 * (1 + 2 + p)
        );
        assert!(EvalLog::read(&path, 4, env.bd_bounds(), p, 10).is_err());
    }
}
