//! Writing a Novelty Search run to a directory.
//!
//! - `archive.npz`: `params (n, P)`, `bd (n, bd_dim)`, `novelty (n,)` (at addition),
//!   `generation (n,)` (of addition), and the rollout layout `states (n, H+1, obs_dim)`,
//!   `actions (n, H, act_dim)`, `lengths (n,)`.
//! - `population.npz`: the same fields for the final population (`novelty` as last scored,
//!   `generation` of birth), plus `member_bd (members, n, bd_dim)` when the evaluator gave
//!   per-member descriptors.
//! - `evaluated.npz`: every evaluated descriptor, `bd (N, bd_dim)` and `generation (N,)`, for
//!   coverage compared like with like.
//! - `log.csv`: one row per generation ([`GenerationRecord::CSV_HEADER`]).
//! - `config.toml`: the resolved configuration, with `seed` and `evaluator` as comments.
//!
//! Every file is written atomically.

use std::io::Write;
use std::path::Path;

use super::search::{GenerationRecord, NsResult};
use crate::data::npz::{Array, write_atomic, write_npz};
use crate::policy::Trajectories;
use crate::{Error, Result};

/// The rollout layout (`data::trajectory_arrays`) plus each row's novelty and generation.
fn arrays(tr: &Trajectories, novelty: &[f64], generation: &[u64]) -> Vec<(&'static str, Array)> {
    let n = tr.n;
    let mut a = crate::data::trajectory_arrays(tr);
    a.push(("novelty", Array::f64(&[n], novelty.to_vec())));
    a.push((
        "generation",
        Array::i64(&[n], generation.iter().map(|&g| g as i64).collect()),
    ));
    a
}

/// Writes `archive.npz`, `population.npz`, `evaluated.npz`, `log.csv` and `config.toml` for `res`
/// into `dir` (created if missing).
pub fn write_outputs(dir: &Path, res: &NsResult) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let a = &res.archive;
    // The environment, so that `eval` can refuse a model trained for another one.
    let env = res
        .evaluator
        .split_once(':')
        .map_or(res.evaluator.as_str(), |(_, e)| e);
    let mut aa = arrays(a.trajectories(), a.novelty(), a.generation());
    aa.push(("env", Array::string(env)));
    write_npz(dir.join("archive.npz"), &aa)?;
    let p = &res.population;
    let mut pa = arrays(&p.trajectories, &p.novelty, &p.born);
    pa.push(("env", Array::string(env)));
    if let Some((m, data)) = &p.members {
        pa.push((
            "member_bd",
            Array::f64(&[*m, p.trajectories.n, p.trajectories.bd_dim], data.clone()),
        ));
    }
    write_npz(dir.join("population.npz"), &pa)?;
    let d = p.trajectories.bd_dim;
    let ne = res.evaluated_generation.len();
    write_npz(
        dir.join("evaluated.npz"),
        &[
            ("bd", Array::f64(&[ne, d], res.evaluated_bd.clone())),
            (
                "generation",
                Array::i64(
                    &[ne],
                    res.evaluated_generation.iter().map(|&g| g as i64).collect(),
                ),
            ),
        ],
    )?;
    write_log(&dir.join("log.csv"), &res.records)?;
    let toml = toml::to_string(&res.config).map_err(|e| Error::invalid("ns config", e.to_string()))?;
    write_atomic(&dir.join("config.toml"), |w| {
        writeln!(w, "# mbns ns: seed = {}, evaluator = {}", res.seed, res.evaluator)?;
        w.write_all(toml.as_bytes())
    })
}

/// Writes `records` as CSV with a header line, atomically.
pub fn write_log(path: &Path, records: &[GenerationRecord]) -> Result<()> {
    write_atomic(path, |w| {
        writeln!(w, "{}", GenerationRecord::CSV_HEADER)?;
        for r in records {
            writeln!(w, "{}", r.csv_row())?;
        }
        Ok(())
    })
}
