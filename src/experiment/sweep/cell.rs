//! Running one cell on the engine and collecting its result.

use std::path::Path;
use std::time::Instant;

use super::grid::{Cell, cell_identity, value_text};
use super::results::{CellResult, DataHistograms, HorizonResult, LoopResult};
use super::spec::Sweep;
use crate::data::npz::Npz;
use crate::data::{TestTrajectories, Transitions};
use crate::env::Env;
use crate::eval::coverage::CoverageCurve;
use crate::eval::{ModelClosedLoop, prediction_errors};
use crate::experiment as ex;
use crate::model::EnsembleModel;
use crate::policy::Trajectories;
use crate::rng::Stream;
use crate::{Error, Result};

fn histograms(env: &dyn Env, tr: &Trajectories, bins: usize) -> DataHistograms {
    let d = env.bd_dim();
    let bounds = env.bd_bounds().to_vec();
    let mut bd_h = vec![vec![0u64; bins]; d];
    let mut outside = 0;
    let mut act_h = vec![0u64; bins];
    let bin = |x: f64, lo: f64, hi: f64| -> Option<usize> {
        if !(x.is_finite() && x >= lo && x <= hi) {
            return None;
        }
        Some((((x - lo) / (hi - lo) * bins as f64) as usize).min(bins - 1))
    };
    let mut bd = vec![0.0; d];
    for i in 0..tr.n {
        let st = tr.states_of(i);
        for s in st.chunks_exact(tr.obs_dim).take(tr.lengths[i] + 1) {
            env.descriptor(s, &mut bd);
            let b: Option<Vec<usize>> = bd
                .iter()
                .zip(&bounds)
                .map(|(&x, &[lo, hi])| bin(x, lo, hi))
                .collect();
            match b {
                Some(b) => b.iter().enumerate().for_each(|(k, &j)| bd_h[k][j] += 1),
                None => outside += 1,
            }
        }
        for &a in &tr.actions_of(i)[..tr.lengths[i] * tr.act_dim] {
            if let Some(j) = bin(a, -1.0, 1.0) {
                act_h[j] += 1;
            }
        }
    }
    DataHistograms {
        bins,
        bd_bounds: bounds,
        bd: bd_h,
        bd_outside: outside,
        actions: act_h,
    }
}

/// The coverage curve of every real evaluation of the run in `run_dir` (its `evaluated.npz`, in
/// the order they were spent) on `cells` per dimension.
pub fn real_curve(run_dir: &Path, env: &dyn Env, cells: usize) -> Result<CoverageCurve> {
    let p = run_dir.join("evaluated.npz");
    let (shape, bd) = Npz::read(&p)?.floats("bd")?;
    if shape.len() != 2 || shape[1] != env.bd_dim() {
        return Err(Error::bad_file(
            &p,
            format!("bd of shape {shape:?}, expected (N, {})", env.bd_dim()),
        ));
    }
    Ok(CoverageCurve::new(&bd, env.bd_bounds(), cells))
}

fn read_loop(run_dir: &Path, env: &dyn Env) -> Result<LoopResult> {
    let mp = run_dir.join("metrics.jsonl");
    let text = std::fs::read_to_string(&mp).map_err(|e| Error::io(&mp, e))?;
    let mut real_evaluations = vec![];
    let mut coverage = vec![];
    let (mut bd_error_median, mut test_bd_error_median) = (vec![], vec![]);
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        let m: ex::IterationMetrics = serde_json::from_str(line).map_err(|e| Error::json(&mp, e))?;
        real_evaluations.push(m.real_evaluations);
        coverage.push(m.real_archive_coverage);
        bd_error_median.push(m.bd_error_median);
        test_bd_error_median.push(m.test_bd_error_median);
    }
    let (_, bd) = Npz::read(run_dir.join("archive.npz"))?.floats("bd")?;
    Ok(LoopResult {
        real_evaluations,
        coverage,
        bd_error_median,
        test_bd_error_median,
        bd_dim: env.bd_dim(),
        archive_bd: bd,
    })
}

/// Notes when the bootstrap's gathering ended (the cell's gather time).
struct Timed<'a> {
    t0: Instant,
    at: Option<f64>,
    inner: &'a mut CellObserver,
}

impl ex::RunProgress for Timed<'_> {
    fn phase(&mut self, _: usize, _: &str, _: u64) {}
    fn tick(&mut self, _: &str) {}
    fn iteration(&mut self, _: &ex::IterationMetrics) {}
    fn gathered(&mut self, tr: &Trajectories) {
        self.at = Some(self.t0.elapsed().as_secs_f64());
        self.inner.gathered(tr);
    }
}

/// Keeps a histogram of the bootstrap's episodes and their transition count.
struct CellObserver {
    bins: usize,
    env: Box<dyn Env>,
    seen: Option<(DataHistograms, usize)>,
}

impl ex::RunProgress for CellObserver {
    fn phase(&mut self, _: usize, _: &str, _: u64) {}
    fn tick(&mut self, _: &str) {}
    fn iteration(&mut self, _: &ex::IterationMetrics) {}
    fn gathered(&mut self, tr: &Trajectories) {
        let mut data = Transitions::new(tr.obs_dim, tr.act_dim);
        data.extend_from(tr);
        self.seen = Some((histograms(self.env.as_ref(), tr, self.bins), data.len()));
    }
}

/// Runs one cell into `dir/cells/<id>/` and returns its result (not yet written).
///
/// A cell is its resolved run configuration on the engine: a full-loop cell is the whole run
/// (in `cells/<id>/run/`), a prediction-error cell the run's bootstrap alone (gather and the
/// first training, no search), then the study's prediction errors of the final model on the
/// shared test trajectories.
///
/// A model-free cell (`real-ns`, `random-*`) is its whole run in `cells/<id>/run/`, with no
/// prediction errors (it has no model) and no data histograms; `test` is `None` for it.
pub fn run_cell(sw: &Sweep, cell: &Cell, dir: &Path, test: Option<&TestTrajectories>) -> Result<CellResult> {
    let t0 = Instant::now();
    let cfg = sw.cell_config(cell)?;
    let c = &cfg.cfg;
    let env = crate::env::make(&c.env.name)?;
    let env = env.as_ref();
    let rd = dir.join("cells").join(&cell.id).join("run");
    let Some(test) = test.filter(|_| cell.model_based(sw)) else {
        if cell.model_based(sw) {
            return Err(Error::invalid(
                format!("cell {}", cell.id),
                "a model cell needs the test trajectories",
            ));
        }
        ex::run(&cfg, &rd, true, &mut ex::Silent)?;
        let seconds = t0.elapsed().as_secs_f64();
        return Ok(CellResult {
            index: cell.index,
            id: cell.id.clone(),
            seed: cell.seed,
            env: cell.env.clone(),
            method: cell.method.clone(),
            init: cell.init.clone(),
            episodes: cell.episodes,
            repetition: cell.repetition,
            extras: vec![],
            transitions: 0,
            train_epochs: 0,
            train_attempts: 0,
            train_holdout_loss: f64::NAN,
            test_trajectories: 0,
            horizons: vec![],
            full_per_trajectory: vec![],
            along: vec![],
            hist: None,
            full_loop: Some(read_loop(&rd, env)?),
            real_curve: Some(real_curve(&rd, env, cfg.eval_cells)?),
            seconds,
            gather_seconds: 0.0,
            train_seconds: 0.0,
            eval_seconds: 0.0,
            identity: cell_identity(sw, cell)?,
            kernel: String::new(),
        });
    };
    let mut obs = CellObserver {
        bins: sw.bins,
        env: crate::env::make(&c.env.name)?,
        seen: None,
    };
    let ctx = ex::engine::Ctx {
        cfg: &cfg,
        env,
        test: None,
        budget: c.loop_.real_budget.unwrap_or(usize::MAX),
    };
    let p = crate::policy::Controller::new(env.obs_dim(), env.act_dim()).n_params();
    let mut core = ex::engine::Core {
        done: 0,
        real_evaluations: 0,
        metrics: vec![],
        log: ex::evaluated::EvalLog::new(env.bd_bounds(), p, cfg.eval_cells),
    };
    let (model, full_loop, gather_seconds) = if sw.full_loop {
        ex::run(&cfg, &rd, true, &mut obs)?;
        if obs.seen.is_none() {
            // A resumed run gathered before it was stopped: its bootstrap is gathered again for
            // the histograms, with the same stream.
            ex::methods::model::bootstrap(&ctx, &mut core, &mut obs)?;
        }
        let model = EnsembleModel::load(rd.join("model.mbns"))?;
        let lr = read_loop(&rd, env)?;
        (model, Some((lr, real_curve(&rd, env, cfg.eval_cells)?)), 0.0)
    } else {
        let mut timer = Timed {
            t0,
            at: None,
            inner: &mut obs,
        };
        let (_, _, model, _, _) = ex::methods::model::bootstrap(&ctx, &mut core, &mut timer)?;
        let g = timer.at.unwrap_or(0.0);
        (model, None, g)
    };
    let (hist, transitions) = obs
        .seen
        .take()
        .ok_or_else(|| Error::invalid(format!("cell {}", cell.id), "the bootstrap gathered nothing"))?;
    let train_seconds = t0.elapsed().as_secs_f64() - gather_seconds;
    let cl = ModelClosedLoop::new(&model, c.loop_.propagation, Stream::CellTest.seed(c.seed));
    let pe = prediction_errors(&cl, test, &c.eval.horizons)?;
    let eval_seconds = t0.elapsed().as_secs_f64() - gather_seconds - train_seconds;
    let s = &model.summary;
    Ok(CellResult {
        index: cell.index,
        id: cell.id.clone(),
        seed: cell.seed,
        env: cell.env.clone(),
        method: cell.method.clone(),
        init: cell.init.clone(),
        episodes: cell.episodes,
        repetition: cell.repetition,
        extras: cell
            .extras
            .iter()
            .map(|(k, v)| (k.clone(), value_text(v)))
            .collect(),
        transitions,
        train_epochs: s.epochs,
        train_attempts: s.attempts,
        train_holdout_loss: s.holdout_loss,
        test_trajectories: test.n,
        horizons: pe
            .horizons
            .iter()
            .map(|h| HorizonResult {
                horizon: h.horizon.clone(),
                mean: h.stats.mean,
                std: h.stats.std,
                median: h.stats.median,
                count: h.stats.count,
            })
            .collect(),
        full_per_trajectory: pe.full_per_trajectory,
        along: pe.along,
        hist: Some(hist),
        real_curve: full_loop.as_ref().map(|(_, rc)| rc.clone()),
        full_loop: full_loop.map(|(l, _)| l),
        seconds: t0.elapsed().as_secs_f64(),
        gather_seconds,
        train_seconds,
        eval_seconds,
        identity: cell_identity(sw, cell)?,
        kernel: s.kernel.clone(),
    })
}
