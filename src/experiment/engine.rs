//! The experiment engine (argmin's executor, applied): a [`Method`] holds what is particular to
//! one way of spending real evaluations and does one iteration per [`Method::step`]; [`run`]
//! owns everything else: the budget and stop rules, the evaluation log, `real_coverage`,
//! checkpoints and resume, the observers ([`RunProgress`]) and the run folder's outputs.
//!
//! The state of a run is the engine's [`Core`] (iterations done, real evaluations, metrics,
//! evaluation log) plus the method's own. A checkpoint holds both; resuming is "load the state,
//! keep stepping", and gives the same bits as a run that was never stopped, because every random
//! draw derives from (run seed, stream, iteration) ([`crate::rng::Stream`]).
//!
//! Checkpoints go to `checkpoints/iter-NNNN/` (written into a temporary folder, renamed into
//! place), as [`CheckpointRule`] says (`loop.checkpoint_every`) and after the last iteration. The evaluation log
//! beside them (`checkpoints/evaluated.log`) only grows.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::checkpoint::{CkptIdentity, CkptProblem, verify_checkpoint, write_digest};
use super::config::{CheckedRunConfig, CheckpointRule};
use super::evaluated::EvalLog;
use super::metrics::{IterationMetrics, Summary};
use super::test_set::{TestSet, read_test_set};
use crate::data::npz::write_atomic;
use crate::env::Env;
use crate::policy::Controller;
use crate::{Error, Result};

/// Observers of a run: progress bars, the printed table. Called by the engine and the methods.
pub trait RunProgress {
    /// A new phase started (`"train"`, `"search"`, `"real"`), with its length in units.
    fn phase(&mut self, iteration: usize, phase: &str, len: u64);
    /// One unit of the current phase done (an epoch, a generation).
    fn tick(&mut self, msg: &str);
    /// An iteration finished.
    fn iteration(&mut self, m: &IterationMetrics);
    /// The initializer's episodes were gathered (the model method's bootstrap).
    fn gathered(&mut self, _episodes: &crate::policy::Trajectories) {}
}

/// A progress sink that ignores everything.
pub struct Silent;

impl RunProgress for Silent {
    fn phase(&mut self, _: usize, _: &str, _: u64) {}
    fn tick(&mut self, _: &str) {}
    fn iteration(&mut self, _: &IterationMetrics) {}
}

/// What every step may read: the configuration, the environment, the fixed test set.
pub struct Ctx<'a> {
    pub cfg: &'a CheckedRunConfig,
    pub env: &'a dyn Env,
    pub test: Option<&'a TestSet>,
    /// `loop.real_budget` (`usize::MAX` when unset).
    pub budget: usize,
}

impl Ctx<'_> {
    /// Whether another iteration runs after `done` finished iterations and `spent` real
    /// evaluations (the stop rule every method shares).
    pub fn continues(&self, done: usize, spent: usize) -> bool {
        done <= self.cfg.cfg.loop_.iterations && spent < self.budget
    }
}

/// The engine's part of a run's state.
pub struct Core {
    /// Iterations finished.
    pub done: usize,
    /// Real episodes so far, the initial data included.
    pub real_evaluations: usize,
    pub metrics: Vec<IterationMetrics>,
    /// Every real evaluation, in order.
    pub log: EvalLog,
}

impl Core {
    /// Real evaluations left in the budget.
    pub fn left(&self, ctx: &Ctx) -> usize {
        ctx.budget.saturating_sub(self.real_evaluations)
    }

    /// Counts the real evaluations of `tr`, made in `iteration` (−1: the initializer).
    pub fn spend(&mut self, tr: &crate::policy::Trajectories, iteration: i64) {
        self.real_evaluations += tr.n;
        self.log.push(tr, iteration);
    }
}

/// One way of spending real evaluations.
pub trait Method {
    /// One iteration (`core.done` is its index): spends at most `core.left(ctx)` real
    /// evaluations through [`Core::spend`] and returns the iteration's metrics
    /// (`real_coverage` is filled in by the engine).
    fn step(
        &mut self,
        ctx: &Ctx,
        core: &mut Core,
        progress: &mut dyn RunProgress,
    ) -> Result<IterationMetrics>;
    /// Writes the method's state into a checkpoint folder.
    fn save(&self, dir: &Path) -> Result<()>;
    /// Writes the method's outputs into the run folder (`archive.npz`, and the model's files).
    fn write_outputs(&self, ctx: &Ctx, dir: &Path) -> Result<()>;
    /// Descriptors of the real archive (`n × bd_dim`), for the summary.
    fn real_archive_bd(&self) -> &[f64];
    /// The initializer's name in the summary (`none` for the model-free methods).
    fn init_name(&self, ctx: &Ctx) -> String;
}

/// What a checkpoint's `state.json` holds besides the method's files.
#[derive(Serialize, Deserialize)]
struct CoreState {
    done: usize,
    real_evaluations: usize,
    /// Rows of `evaluated.log` this checkpoint covers.
    evaluated_rows: usize,
    method: String,
}

fn ckpt_root(dir: &Path) -> PathBuf {
    dir.join("checkpoints")
}

/// Checkpoint folders of `dir`, newest first.
fn checkpoints(dir: &Path) -> Vec<PathBuf> {
    let Ok(rd) = std::fs::read_dir(ckpt_root(dir)) else {
        return vec![];
    };
    let mut all: Vec<(usize, PathBuf)> = rd
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            let k: usize = name.strip_prefix("iter-")?.parse().ok()?;
            Some((k, e.path()))
        })
        .collect();
    all.sort_by_key(|(k, _)| std::cmp::Reverse(*k));
    all.into_iter().map(|(_, p)| p).collect()
}

/// The newest intact checkpoint made with `identity`, falling back to the previous one (kept
/// until the next is complete) when the newest is damaged, saying so; `None` when there is none.
fn resume_checkpoint(dir: &Path, identity: &CkptIdentity) -> Result<Option<PathBuf>> {
    let mut first_problem: Option<Error> = None;
    for p in checkpoints(dir) {
        match verify_checkpoint(&p, identity) {
            Ok(()) => {
                if let Some(e) = &first_problem {
                    eprintln!("note: {e}; resuming from the previous checkpoint {}", p.display());
                }
                return Ok(Some(p));
            }
            Err(CkptProblem::Identity(m)) => return Err(Error::invalid("--resume", m)),
            Err(CkptProblem::Damaged(e)) => {
                first_problem.get_or_insert(e);
            }
        }
    }
    match first_problem {
        Some(e) => Err(e),
        None => Ok(None),
    }
}

/// JSON of `v`, an error rather than an empty file if it cannot be written.
pub(crate) fn to_json<T: Serialize>(path: &Path, v: &T) -> Result<String> {
    serde_json::to_string_pretty(v).map_err(|e| Error::json(path, e))
}

/// `metrics.jsonl` text.
pub(crate) fn metrics_lines(path: &Path, metrics: &[IterationMetrics]) -> Result<String> {
    let mut out = String::new();
    for m in metrics {
        out.push_str(&serde_json::to_string(m).map_err(|e| Error::json(path, e))?);
        out.push('\n');
    }
    Ok(out)
}

/// Reads `metrics.jsonl`.
pub(crate) fn read_metrics(path: &Path) -> Result<Vec<IterationMetrics>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str(l).map_err(|e| Error::json(path, e)))
        .collect()
}

fn save_checkpoint(
    dir: &Path,
    core: &mut Core,
    method: &dyn Method,
    name: &str,
    identity: &CkptIdentity,
) -> Result<()> {
    let root = ckpt_root(dir);
    std::fs::create_dir_all(&root).map_err(|e| Error::io(&root, e))?;
    // The log first: a checkpoint never refers to rows that are not on disk.
    core.log.flush(&root.join("evaluated.log"))?;
    let tmp = tempfile::Builder::new()
        .prefix(".partial-")
        .tempdir_in(&root)
        .map_err(|e| Error::io(&root, e))?;
    let t = tmp.path();
    method.save(t)?;
    let mp = t.join("metrics.jsonl");
    std::fs::write(&mp, metrics_lines(&mp, &core.metrics)?).map_err(|e| Error::io(&mp, e))?;
    let cs = CoreState {
        done: core.done,
        real_evaluations: core.real_evaluations,
        evaluated_rows: core.log.len(),
        method: name.to_string(),
    };
    let sp = t.join("state.json");
    std::fs::write(&sp, to_json(&sp, &cs)?).map_err(|e| Error::io(&sp, e))?;
    write_digest(t, identity)?;
    let dst = root.join(format!("iter-{:04}", core.done));
    if dst.exists() {
        std::fs::remove_dir_all(&dst).map_err(|e| Error::io(&dst, e))?;
    }
    let kept = tmp.keep();
    std::fs::rename(&kept, &dst).map_err(|e| Error::io(&dst, e))?;
    // Older checkpoints are superseded; the newest older one is kept, for `--resume` to fall
    // back on should this one be damaged.
    let mut older = checkpoints(dir).into_iter().skip(1);
    older.next();
    for p in older {
        let _ = std::fs::remove_dir_all(p);
    }
    Ok(())
}

/// Runs (or resumes) the run of `cfg` into `dir`. Returns the summary; writes every output file.
pub fn run(
    cfg: &CheckedRunConfig,
    dir: &Path,
    resume: bool,
    progress: &mut dyn RunProgress,
) -> Result<Summary> {
    let c = &cfg.cfg;
    let env = crate::env::make(&c.env.name)?;
    let env = env.as_ref();
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    // A fresh run into a folder that held one replaces it: its checkpoints must not be resumed.
    let root = ckpt_root(dir);
    if !resume && root.exists() {
        std::fs::remove_dir_all(&root).map_err(|e| Error::io(&root, e))?;
    }
    let cp = dir.join("config.toml");
    write_atomic(&cp, |w| std::io::Write::write_all(w, c.to_toml().as_bytes()))?;
    let test = c
        .eval
        .test
        .as_deref()
        .map(|p| read_test_set(p, env))
        .transpose()?;
    let ctx = Ctx {
        cfg,
        env,
        test: test.as_ref(),
        budget: c.loop_.real_budget.unwrap_or(usize::MAX),
    };
    let p = Controller::new(env.obs_dim(), env.act_dim()).n_params();
    let name = c.loop_.method.name();
    let identity = CkptIdentity::of(c, env);
    let latest = if resume {
        resume_checkpoint(dir, &identity)?
    } else {
        None
    };
    let (mut core, mut method) = match latest {
        Some(ck) => {
            let sp = ck.join("state.json");
            let text = std::fs::read_to_string(&sp).map_err(|e| Error::io(&sp, e))?;
            let cs: CoreState = serde_json::from_str(&text).map_err(|e| Error::json(&sp, e))?;
            if cs.method != name {
                return Err(Error::bad_file(
                    &sp,
                    format!("a checkpoint of method '{}', not '{name}'", cs.method),
                ));
            }
            let log = EvalLog::read(
                &root.join("evaluated.log"),
                cs.evaluated_rows,
                env.bd_bounds(),
                p,
                cfg.eval_cells,
            )?;
            let core = Core {
                done: cs.done,
                real_evaluations: cs.real_evaluations,
                metrics: read_metrics(&ck.join("metrics.jsonl"))?,
                log,
            };
            let method = super::methods::load(&ctx, &core, &ck)?;
            (core, method)
        }
        None => {
            let mut core = Core {
                done: 0,
                real_evaluations: 0,
                metrics: vec![],
                log: EvalLog::new(env.bd_bounds(), p, cfg.eval_cells),
            };
            let method = super::methods::start(&ctx, &mut core, progress)?;
            (core, method)
        }
    };
    let rule: CheckpointRule = cfg.checkpoint_every;
    // When the last checkpoint was written and what writing it took.
    let mut last = (std::time::Instant::now(), None);
    while ctx.continues(core.done, core.real_evaluations) {
        let mut m = method.step(&ctx, &mut core, progress)?;
        m.real_coverage = core.log.coverage();
        progress.iteration(&m);
        core.metrics.push(m);
        core.done += 1;
        if rule.due(core.done, last.0.elapsed(), last.1) || !ctx.continues(core.done, core.real_evaluations) {
            let t0 = std::time::Instant::now();
            save_checkpoint(dir, &mut core, method.as_ref(), name, &identity)?;
            last = (std::time::Instant::now(), Some(t0.elapsed()));
        }
    }
    write_outputs(&ctx, dir, &core, method.as_ref())
}

fn write_outputs(ctx: &Ctx, dir: &Path, core: &Core, method: &dyn Method) -> Result<Summary> {
    let mp = dir.join("metrics.jsonl");
    let lines = metrics_lines(&mp, &core.metrics)?;
    write_atomic(&mp, |w| std::io::Write::write_all(w, lines.as_bytes()))?;
    method.write_outputs(ctx, dir)?;
    core.log.write_npz(dir.join("evaluated.npz"))?;
    let last = core.metrics.last();
    let env = ctx.env;
    let mut cov = crate::ns::CoverageGrid::new(env.bd_bounds(), ctx.cfg.ns.cells().max(1));
    let bd = method.real_archive_bd();
    cov.insert(bd);
    let summary = Summary {
        env: env.name().to_string(),
        init: method.init_name(ctx),
        seed: ctx.cfg.cfg.seed,
        iterations: core.done,
        real_evaluations: core.real_evaluations,
        real_archive_size: bd.len() / env.bd_dim(),
        real_archive_coverage: cov.coverage(),
        final_bd_error_median: last.map_or(f64::NAN, |m| m.bd_error_median),
        final_prediction_errors: last.map_or(vec![], |m| m.prediction_errors.clone()),
        final_test_bd_error_median: last.map_or(f64::NAN, |m| m.test_bd_error_median),
        final_test_prediction_errors: last.map_or(vec![], |m| m.test_prediction_errors.clone()),
        method: ctx.cfg.cfg.loop_.method.name().to_string(),
        real_coverage: core.log.coverage(),
    };
    let sp = dir.join("summary.json");
    let js = to_json(&sp, &summary)?;
    write_atomic(&sp, |w| std::io::Write::write_all(w, js.as_bytes()))?;
    Ok(summary)
}
