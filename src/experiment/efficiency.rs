//! The sample-efficiency measure of issue 12 for finished runs: real coverage of every real
//! evaluation (in the order spent, the initializer's episodes first) on the run's
//! `eval.coverage_cells` grid, and the ratio `N / B` — a run that spent `B` real evaluations and
//! filled `C` cells, against the real-system baseline runs of the same seed, the first of which
//! fills `C` cells after `N` evaluations (see [`efficiency_ratio`]).

use std::path::{Path, PathBuf};

use serde::Serialize;

use super::config::{RunConfig, default_eval_cells};
use super::report::efficiency::median_ratio;
use crate::data::npz::Npz;
use crate::eval::coverage::{CoverageCurve, Ratio, efficiency_ratio};
use crate::{Error, Result};

/// A finished run's real coverage curve.
#[derive(Debug, Clone, Serialize)]
pub struct RunCoverage {
    pub dir: PathBuf,
    pub env: String,
    /// `loop.method`, e.g. `model`, `real-ns`.
    pub method: String,
    pub seed: u64,
    /// Cells per dimension of the grid.
    pub cells: usize,
    pub curve: CoverageCurve,
}

impl RunCoverage {
    /// Reads `dir/config.toml` (the resolved configuration `mbns run` writes) and
    /// `dir/evaluated.npz`.
    pub fn read(dir: &Path) -> Result<Self> {
        let cfg = RunConfig::from_run_folder(dir)?;
        let env = crate::env::make(&cfg.env.name)?;
        let path = dir.join("evaluated.npz");
        let (shape, bd) = Npz::read(&path)?.floats("bd")?;
        if shape.len() != 2 || shape[1] != env.bd_dim() {
            return Err(Error::bad_file(
                &path,
                format!(
                    "bd has shape {shape:?}, {} needs (N, {})",
                    env.name(),
                    env.bd_dim()
                ),
            ));
        }
        let cells = cfg
            .eval
            .coverage_cells
            .unwrap_or_else(|| default_eval_cells(env.bd_dim()));
        Ok(Self {
            dir: dir.to_path_buf(),
            env: cfg.env.name.clone(),
            method: cfg.loop_.method.name().to_string(),
            seed: cfg.seed,
            cells,
            curve: CoverageCurve::new(&bd, env.bd_bounds(), cells),
        })
    }

    /// Cells filled at the end.
    pub fn filled(&self) -> usize {
        self.curve.fills.len()
    }
}

/// One baseline's count in a [`RatioReport`].
#[derive(Debug, Clone, Serialize)]
pub struct BaselineCount {
    pub dir: PathBuf,
    pub method: String,
    /// Evaluations it needed to fill as many cells; `None`: it never did.
    pub evaluations: Option<usize>,
    /// Its length.
    pub length: usize,
}

/// The ratio of one run against its baselines.
#[derive(Debug, Clone, Serialize)]
pub struct RatioReport {
    pub dir: PathBuf,
    pub env: String,
    pub seed: u64,
    pub real_evaluations: usize,
    pub filled: usize,
    pub coverage: f64,
    pub baselines: Vec<BaselineCount>,
    pub ratio: Ratio,
}

/// The ratio of `run` against `baselines`, which must be of the same environment, grid and seed.
pub fn ratio(run: &RunCoverage, baselines: &[&RunCoverage]) -> Result<RatioReport> {
    if baselines.is_empty() {
        return Err(Error::invalid(
            format!("{}", run.dir.display()),
            "no baseline run of the same seed",
        ));
    }
    for b in baselines {
        if (b.env.as_str(), b.cells, b.seed) != (run.env.as_str(), run.cells, run.seed) {
            return Err(Error::invalid(
                format!("{}", b.dir.display()),
                format!(
                    "baseline of {} / {} cells / seed {}, the run is {} / {} / {}",
                    b.env, b.cells, b.seed, run.env, run.cells, run.seed
                ),
            ));
        }
    }
    let filled = run.filled();
    let curves: Vec<&CoverageCurve> = baselines.iter().map(|b| &b.curve).collect();
    Ok(RatioReport {
        dir: run.dir.clone(),
        env: run.env.clone(),
        seed: run.seed,
        real_evaluations: run.curve.evaluations,
        filled,
        coverage: run.curve.final_coverage(),
        baselines: baselines
            .iter()
            .map(|b| BaselineCount {
                dir: b.dir.clone(),
                method: b.method.clone(),
                evaluations: b.curve.first_reaching_cells(filled),
                length: b.curve.evaluations,
            })
            .collect(),
        ratio: efficiency_ratio(filled, run.curve.evaluations, &curves),
    })
}

/// Ratios of every run against the baselines of its seed, in the order of `runs`, and their
/// median (lower bounds count at their value).
pub fn ratios(runs: &[RunCoverage], baselines: &[RunCoverage]) -> Result<(Vec<RatioReport>, f64)> {
    let mut out = vec![];
    for r in runs {
        let same: Vec<&RunCoverage> = baselines.iter().filter(|b| b.seed == r.seed).collect();
        out.push(ratio(r, &same)?);
    }
    let rs: Vec<Ratio> = out.iter().map(|r| r.ratio).collect();
    let med = median_ratio(&rs).map_or(f64::NAN, |(m, _)| m);
    Ok((out, med))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(seed: u64, method: &str, bd: &[f64]) -> RunCoverage {
        RunCoverage {
            dir: PathBuf::from(format!("{method}_{seed}")),
            env: "redundant_arm".into(),
            method: method.into(),
            seed,
            cells: 10,
            curve: CoverageCurve::new(bd, &[[0.0, 1.0]; 2], 10),
        }
    }

    #[test]
    fn ratio_pairs_by_seed_and_takes_the_strongest_baseline() {
        // The run fills 3 cells in 4 evaluations.
        let r = run(1, "model", &[0.05, 0.05, 0.15, 0.05, 0.15, 0.06, 0.25, 0.05]);
        // Baseline a: 3rd cell at evaluation 6; b: at 9; c (other seed): at 3.
        let a = run(
            1,
            "real-ns",
            &[
                0.05, 0.05, 0.05, 0.06, 0.05, 0.07, 0.05, 0.08, 0.15, 0.05, 0.35, 0.35,
            ],
        );
        let b = run(
            1,
            "random-policies",
            &[
                0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.05, 0.15,
                0.05, 0.55, 0.55,
            ],
        );
        let c = run(2, "real-ns", &[0.05, 0.05, 0.15, 0.05, 0.55, 0.55]);
        let (rep, med) = ratios(std::slice::from_ref(&r), &[a, b, c]).unwrap();
        assert_eq!(rep[0].filled, 3);
        assert_eq!(rep[0].baselines.len(), 2, "only the same seed's baselines");
        assert_eq!(rep[0].baselines[0].evaluations, Some(6));
        assert_eq!(rep[0].baselines[1].evaluations, Some(9));
        assert_eq!(rep[0].ratio.baseline_evaluations, 6);
        assert!(!rep[0].ratio.lower_bound);
        assert_eq!(med, 1.5);
        // A baseline that never gets there counts as its length + 1, flagged.
        let short = run(1, "real-ns", &[0.05, 0.05, 0.05, 0.06]);
        let rep = ratio(&r, &[&short]).unwrap();
        assert_eq!((rep.ratio.baseline_evaluations, rep.ratio.lower_bound), (3, true));
        // Another environment or grid is refused, naming the baseline.
        let mut other = run(1, "real-ns", &[0.5, 0.5]);
        other.cells = 5;
        let e = ratio(&r, &[&other]).unwrap_err().to_string();
        assert!(e.contains("real-ns_1") && e.contains("5 cells"), "{e}");
        assert!(ratio(&r, &[]).is_err());
    }
}
