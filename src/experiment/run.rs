//! The model-based NS loop (`mbns run`): bootstrap → train → NS on the model → transfer →
//! evaluate for real → add to the data → retrain → again, while the real budget lasts.
//!
//! Every random choice derives its seed from (run seed, stream, iteration), so an iteration's
//! result does not depend on what ran before it in this process. After each finished iteration the
//! whole state (data, model, real archive, last model archive, metrics) is written to a fresh
//! checkpoint folder that is renamed into place at once: a killed run resumes from the last
//! finished iteration and ends bit-identical to an uninterrupted one.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::config::{CheckedRunConfig, Transfer};
use crate::data::npz::{Array, Npz, write_npz};
use crate::data::{TestTrajectories, Transitions, read_transitions, transition_arrays};
use crate::env::Env;
use crate::eval::{ModelClosedLoop, prediction_errors};
use crate::model::{EnsembleModel, ModelEvaluator, Propagator, train};
use crate::ns::{Aggregation, CoverageGrid, Evaluator, NsResult, traj::append_rows};
use crate::policy::{Trajectories, rollout};
use crate::rng::derive_seed;
use crate::{Error, Result};

const STREAM_INIT: u64 = 1;
const STREAM_TRAIN: u64 = 2;
const STREAM_NS: u64 = 3;
const STREAM_MODEL: u64 = 4;
const STREAM_TEST: u64 = 5;

/// One line of `metrics.jsonl`, written after each iteration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IterationMetrics {
    pub iteration: usize,
    /// Real episodes run so far, the initial data included.
    pub real_evaluations: usize,
    pub real_archive_size: usize,
    pub real_archive_coverage: f64,
    /// Individuals sent to the real environment this iteration.
    pub transferred: usize,
    /// Euclidean distance between model and real descriptors of the transferred individuals.
    #[serde(with = "super::nullable")]
    pub bd_error_median: f64,
    #[serde(with = "super::nullable")]
    pub bd_error_q1: f64,
    #[serde(with = "super::nullable")]
    pub bd_error_q3: f64,
    /// The current model's prediction errors on the transferred individuals' real trajectories.
    pub prediction_errors: Vec<HorizonSummary>,
    /// The same descriptor error for the fixed test set (`eval.test`): the model that ran this
    /// iteration's search, evaluated as the search evaluates, against the test policies' real
    /// descriptors. `null` without a test set.
    #[serde(with = "super::nullable")]
    pub test_bd_error_median: f64,
    #[serde(with = "super::nullable")]
    pub test_bd_error_q1: f64,
    #[serde(with = "super::nullable")]
    pub test_bd_error_q3: f64,
    /// The study's prediction errors on the test set (empty without one).
    pub test_prediction_errors: Vec<HorizonSummary>,
    /// Mean ensemble disagreement along the transferred individuals' model trajectories.
    pub disagreement: f64,
    /// Confusion counts: "novel" means the descriptor falls into a coverage cell the real
    /// archive did not hold before this iteration (on the model: the predicted descriptor).
    pub novel_model_and_real: usize,
    pub novel_model_only: usize,
    pub novel_real_only: usize,
    pub novel_neither: usize,
    /// Coverage of the last search's model archive (its own predicted descriptors).
    pub model_archive_coverage: f64,
    pub model_archive_size: usize,
    /// Transitions in the training data.
    pub transitions: usize,
    /// Training epochs of the model used in this iteration's search (0 if it was not retrained).
    pub train_epochs: usize,
    #[serde(with = "super::nullable")]
    pub train_holdout_loss: f64,
    pub train_seconds: f64,
    pub search_seconds: f64,
    pub real_eval_seconds: f64,
    /// Measuring the test set.
    pub test_seconds: f64,
}

/// Mean, std and median of one horizon's prediction error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HorizonSummary {
    pub horizon: String,
    #[serde(with = "super::nullable")]
    pub mean: f64,
    #[serde(with = "super::nullable")]
    pub std: f64,
    #[serde(with = "super::nullable")]
    pub median: f64,
}

/// The headline figures of a run (`summary.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub env: String,
    pub init: String,
    pub seed: u64,
    pub iterations: usize,
    pub real_evaluations: usize,
    pub real_archive_size: usize,
    pub real_archive_coverage: f64,
    #[serde(with = "super::nullable")]
    pub final_bd_error_median: f64,
    pub final_prediction_errors: Vec<HorizonSummary>,
    /// The last iteration's descriptor error on the fixed test set (`null` without one).
    #[serde(with = "super::nullable")]
    pub final_test_bd_error_median: f64,
    pub final_test_prediction_errors: Vec<HorizonSummary>,
}

/// Progress reports of a run, for the CLI's bar.
pub trait RunProgress {
    /// A new phase started (`"train"`, `"search"`, `"real"`), with its length in units.
    fn phase(&mut self, iteration: usize, phase: &str, len: u64);
    /// One unit of the current phase done (an epoch, a generation).
    fn tick(&mut self, msg: &str);
    /// An iteration finished.
    fn iteration(&mut self, m: &IterationMetrics);
}

/// A progress sink that ignores everything.
pub struct Silent;

impl RunProgress for Silent {
    fn phase(&mut self, _: usize, _: &str, _: u64) {}
    fn tick(&mut self, _: &str) {}
    fn iteration(&mut self, _: &IterationMetrics) {}
}

/// The state carried from one iteration to the next (what a checkpoint holds).
struct State {
    /// Iterations finished.
    done: usize,
    real_evaluations: usize,
    data: Transitions,
    model: EnsembleModel,
    /// Every real evaluation of a transferred individual, with the iteration that made it.
    real: Trajectories,
    real_iteration: Vec<u64>,
    model_archive: Option<Trajectories>,
    metrics: Vec<IterationMetrics>,
    /// Epochs/loss/time of the model trained for the next search.
    pending_train: (usize, f64, f64),
}

/// The files of a run folder.
pub struct RunPaths {
    pub dir: PathBuf,
}

impl RunPaths {
    fn ckpt(&self, k: usize) -> PathBuf {
        self.dir.join("checkpoints").join(format!("iter-{k:04}"))
    }
    fn checkpoints(&self) -> Vec<(usize, PathBuf)> {
        let Ok(rd) = std::fs::read_dir(self.dir.join("checkpoints")) else {
            return vec![];
        };
        rd.filter_map(|e| e.ok())
            .filter_map(|e| {
                let name = e.file_name().into_string().ok()?;
                let k: usize = name.strip_prefix("iter-")?.parse().ok()?;
                Some((k, e.path()))
            })
            .collect()
    }
}

/// Euclidean distance between the rows of two `n × d` descriptor arrays.
fn bd_distances(a: &[f64], b: &[f64], d: usize) -> Vec<f64> {
    a.chunks_exact(d)
        .zip(b.chunks_exact(d))
        .map(|(x, y)| {
            x.iter()
                .zip(y)
                .map(|(p, q)| (p - q) * (p - q))
                .sum::<f64>()
                .sqrt()
        })
        .collect()
}

fn quartiles(xs: &[f64]) -> (f64, f64, f64) {
    if xs.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let q = |p: f64| {
        let pos = p * (v.len() - 1) as f64;
        let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
        v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
    };
    (q(0.25), q(0.5), q(0.75))
}

fn summaries(h: &[crate::eval::HorizonError]) -> Vec<HorizonSummary> {
    h.iter()
        .map(|h| HorizonSummary {
            horizon: h.horizon.clone(),
            mean: h.stats.mean,
            std: h.stats.std,
            median: h.stats.median,
        })
        .collect()
}

/// The fixed test set of a run (`eval.test`): real trajectories and their real descriptors.
pub(crate) struct TestSet {
    pub traj: TestTrajectories,
    pub bd: Vec<f64>,
}

/// Reads `eval.test` and checks it against `env` and its controller.
pub(crate) fn read_test_set(path: &Path, env: &dyn Env) -> Result<TestSet> {
    let traj = TestTrajectories::read(path)?;
    let p = crate::policy::Controller::new(env.obs_dim(), env.act_dim()).n_params();
    if traj.obs_dim != env.obs_dim() || traj.n_params != p {
        return Err(Error::bad_file(
            path,
            format!(
                "{} observations and {} parameters per policy, but {} has {} and {p}",
                traj.obs_dim,
                traj.n_params,
                env.name(),
                env.obs_dim()
            ),
        ));
    }
    if traj.n == 0 {
        return Err(Error::bad_file(path, "holds no trajectories"));
    }
    let (o, d) = (traj.obs_dim, env.bd_dim());
    let mut bd = vec![0.0; traj.n * d];
    for i in 0..traj.n {
        let last = &traj.states_of(i)[traj.steps[i] * o..(traj.steps[i] + 1) * o];
        env.descriptor(last, &mut bd[i * d..(i + 1) * d]);
    }
    Ok(TestSet { traj, bd })
}

/// Descriptor-error quartiles and prediction errors of `model` on the test set.
fn test_metrics(
    cfg: &CheckedRunConfig,
    env: &dyn Env,
    model: &EnsembleModel,
    test: &TestSet,
    k: usize,
) -> Result<((f64, f64, f64), Vec<HorizonSummary>)> {
    let c = &cfg.cfg;
    let seed = derive_seed(derive_seed(c.seed, STREAM_TEST), k as u64);
    let mut ev = ModelEvaluator::new(model, env, c.loop_.propagation, false, seed)?
        .with_termination(c.loop_.model_termination)
        .with_projection(c.loop_.model_projection);
    let pred = ev.evaluate(&test.traj.params)?.trajectories;
    let err = bd_distances(&pred.bd, &test.bd, env.bd_dim());
    let cl = ModelClosedLoop::new(model, c.loop_.propagation, seed ^ 0x5eed);
    let pe = summaries(&prediction_errors(&cl, &test.traj, &c.eval.horizons)?.horizons);
    Ok((quartiles(&err), pe))
}

fn train_model(
    cfg: &CheckedRunConfig,
    env: &dyn Env,
    data: &Transitions,
    k: usize,
    warm: Option<&EnsembleModel>,
    progress: &mut dyn RunProgress,
) -> Result<(EnsembleModel, (usize, f64, f64))> {
    let t0 = Instant::now();
    let max_epochs = cfg.train.max_epochs.unwrap_or(0) as u64;
    progress.phase(k, "train", max_epochs);
    let seed = derive_seed(derive_seed(cfg.cfg.seed, STREAM_TRAIN), k as u64);
    let model = train(data, env.name(), &cfg.train, seed, warm, &mut |e| {
        progress.tick(&format!("epoch {} holdout {:.4}", e.epoch, e.holdout_loss))
    })?;
    let s = &model.summary;
    Ok((
        model.clone(),
        (s.epochs, s.holdout_loss, t0.elapsed().as_secs_f64()),
    ))
}

/// Runs (or resumes) the loop into `dir`. Returns the summary; writes every output file.
pub fn run(
    cfg: &CheckedRunConfig,
    dir: &Path,
    resume: bool,
    progress: &mut dyn RunProgress,
) -> Result<Summary> {
    let c = &cfg.cfg;
    let env = crate::env::make(&c.env.name)?;
    let env = env.as_ref();
    let paths = RunPaths {
        dir: dir.to_path_buf(),
    };
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    // A fresh run into a folder that held one replaces it: its checkpoints must not be resumed.
    let ckpts = dir.join("checkpoints");
    if !resume && ckpts.exists() {
        std::fs::remove_dir_all(&ckpts).map_err(|e| Error::io(&ckpts, e))?;
    }
    std::fs::write(dir.join("config.toml"), c.to_toml())
        .map_err(|e| Error::io(dir.join("config.toml"), e))?;

    let test = c
        .eval
        .test
        .as_deref()
        .map(|p| read_test_set(p, env))
        .transpose()?;
    let identity = CkptIdentity::of(c, env);
    let mut st = match resume {
        true => match resume_checkpoint(&paths, env, &identity)? {
            Some(st) => st,
            None => bootstrap(cfg, env, progress)?,
        },
        false => bootstrap(cfg, env, progress)?,
    };
    let budget = c.loop_.real_budget.unwrap_or(usize::MAX);
    let mut grid_cells = cfg.ns.cells();
    if grid_cells == 0 {
        grid_cells = 1;
    }
    while st.done <= c.loop_.iterations && st.real_evaluations < budget {
        let k = st.done;
        // Search on the model.
        let t0 = Instant::now();
        progress.phase(k, "search", c.ns.generations as u64 + 1);
        let seed_model = derive_seed(derive_seed(c.seed, STREAM_MODEL), k as u64);
        let mut ev = ModelEvaluator::new(
            &st.model,
            env,
            c.loop_.propagation,
            c.ns.novelty_aggregation != Aggregation::MeanPrediction,
            seed_model,
        )?
        .with_termination(c.loop_.model_termination)
        .with_projection(c.loop_.model_projection);
        let res: NsResult = crate::ns::run(
            env,
            &mut ev,
            &c.ns,
            derive_seed(derive_seed(c.seed, STREAM_NS), k as u64),
            &mut |r| progress.tick(&format!("gen {} archive {}", r.generation, r.archive_size)),
        )?;
        let search_seconds = t0.elapsed().as_secs_f64();
        let archive = res.archive.trajectories();

        // The same model on the fixed test set.
        let t2 = Instant::now();
        let ((tq1, tmed, tq3), test_pe) = match &test {
            Some(t) => test_metrics(cfg, env, &st.model, t, k)?,
            None => ((f64::NAN, f64::NAN, f64::NAN), vec![]),
        };
        let test_seconds = t2.elapsed().as_secs_f64();

        // Choose who goes to the real environment.
        let mut rows: Vec<usize> = (0..archive.n).collect();
        if c.loop_.transfer == Transfer::MostNovel {
            let nov = res.archive.novelty();
            rows.sort_by(|&a, &b| nov[b].total_cmp(&nov[a]).then(a.cmp(&b)));
            rows.truncate(c.loop_.n_transfer);
            rows.sort_unstable();
        }
        rows.truncate(budget - st.real_evaluations);
        let mut chosen = crate::ns::traj::empty_like(archive);
        append_rows(&mut chosen, archive, &rows);

        // Evaluate for real.
        let t1 = Instant::now();
        progress.phase(k, "real", 1);
        let real = rollout(env, &chosen.params);
        let real_eval_seconds = t1.elapsed().as_secs_f64();

        // Metrics of this iteration, against the real archive before it grows.
        let d = env.bd_dim();
        let bd_err = bd_distances(&chosen.bd, &real.bd, d);
        let (q1, med, q3) = quartiles(&bd_err);
        let grid = CoverageGrid::new(env.bd_bounds(), grid_cells);
        let held: std::collections::HashSet<usize> =
            st.real.bd.chunks_exact(d).filter_map(|b| grid.cell(b)).collect();
        let novel = |bd: &[f64]| grid.cell(bd).is_none_or(|c| !held.contains(&c));
        let mut conf = [0usize; 4];
        for i in 0..real.n {
            let (nm, nr) = (novel(chosen.bd_of(i)), novel(real.bd_of(i)));
            conf[match (nm, nr) {
                (true, true) => 0,
                (true, false) => 1,
                (false, true) => 2,
                (false, false) => 3,
            }] += 1;
        }
        let test = TestTrajectories::from_trajectories(&real);
        let cl = ModelClosedLoop::new(&st.model, c.loop_.propagation, seed_model ^ 0x5eed);
        let pe = if real.n > 0 {
            summaries(&prediction_errors(&cl, &test, &c.eval.horizons)?.horizons)
        } else {
            vec![]
        };
        let disagreement = mean_disagreement(&st.model, &chosen);

        st.real_evaluations += real.n;
        let n_before = st.real.n;
        let all: Vec<usize> = (0..real.n).collect();
        append_rows(&mut st.real, &real, &all);
        st.real_iteration
            .extend(std::iter::repeat_n(k as u64, st.real.n - n_before));
        st.data.extend_from(&real);
        let mut cov = CoverageGrid::new(env.bd_bounds(), grid_cells);
        cov.insert(&st.real.bd);
        let mut mcov = CoverageGrid::new(env.bd_bounds(), grid_cells);
        mcov.insert(&archive.bd);
        let (train_epochs, train_holdout_loss, train_seconds) = st.pending_train;
        let m = IterationMetrics {
            iteration: k,
            real_evaluations: st.real_evaluations,
            real_archive_size: st.real.n,
            real_archive_coverage: cov.coverage(),
            transferred: real.n,
            bd_error_median: med,
            bd_error_q1: q1,
            bd_error_q3: q3,
            prediction_errors: pe,
            test_bd_error_median: tmed,
            test_bd_error_q1: tq1,
            test_bd_error_q3: tq3,
            test_prediction_errors: test_pe,
            disagreement,
            novel_model_and_real: conf[0],
            novel_model_only: conf[1],
            novel_real_only: conf[2],
            novel_neither: conf[3],
            model_archive_coverage: mcov.coverage(),
            model_archive_size: archive.n,
            transitions: st.data.len(),
            train_epochs,
            train_holdout_loss,
            train_seconds,
            search_seconds,
            real_eval_seconds,
            test_seconds,
        };
        progress.iteration(&m);
        st.metrics.push(m);
        st.model_archive = Some(archive.clone());
        st.done += 1;

        // Retrain for the next search, if there is one.
        st.pending_train = (0, f64::NAN, 0.0);
        if st.done <= c.loop_.iterations
            && st.real_evaluations < budget
            && st.done % c.loop_.retrain_every == 0
        {
            let warm = if c.loop_.warm_start { Some(&st.model) } else { None };
            let (model, info) = train_model(cfg, env, &st.data, st.done, warm, progress)?;
            st.model = model;
            st.pending_train = info;
        }
        save_checkpoint(&paths, &st, &identity)?;
    }
    write_outputs(cfg, env, &paths, &st)
}

fn bootstrap(cfg: &CheckedRunConfig, env: &dyn Env, progress: &mut dyn RunProgress) -> Result<State> {
    let c = &cfg.cfg;
    let init = crate::init::make(&c.init.method, &c.init.options)?;
    let tr = init.gather(env, c.init.episodes, derive_seed(c.seed, STREAM_INIT))?;
    let mut data = Transitions::new(env.obs_dim(), env.act_dim());
    data.extend_from(&tr);
    let (model, info) = train_model(cfg, env, &data, 0, None, progress)?;
    let p = crate::policy::Controller::new(env.obs_dim(), env.act_dim()).n_params();
    Ok(State {
        done: 0,
        real_evaluations: c.init.episodes,
        data,
        model,
        real: Trajectories::empty(env, 0, p),
        real_iteration: vec![],
        model_archive: None,
        metrics: vec![],
        pending_train: info,
    })
}

fn mean_disagreement(model: &EnsembleModel, tr: &Trajectories) -> f64 {
    if tr.n == 0 || model.members() < 2 {
        return 0.0;
    }
    let (o, a) = (tr.obs_dim, tr.act_dim);
    let mut obs = vec![];
    let mut act = vec![];
    for i in 0..tr.n {
        let s = tr.states_of(i);
        let ac = tr.actions_of(i);
        for t in 0..tr.lengths[i] {
            obs.extend_from_slice(&s[t * o..(t + 1) * o]);
            act.extend_from_slice(&ac[t * a..(t + 1) * a]);
        }
    }
    let n = obs.len() / o;
    if n == 0 {
        return 0.0;
    }
    let mut prop = Propagator::new(model, n, crate::model::Propagation::Mean);
    let mut d = vec![0.0; n];
    prop.disagreement(&obs, &act, &mut d);
    d.iter().sum::<f64>() / n as f64
}

fn traj_arrays(tr: &Trajectories, iteration: &[u64]) -> Vec<(&'static str, Array)> {
    let mut a = crate::data::trajectory_arrays(tr);
    a.push((
        "iteration",
        Array::i64(&[tr.n], iteration.iter().map(|&g| g as i64).collect()),
    ));
    a
}

fn read_traj(path: &Path, env: &dyn Env) -> Result<(Trajectories, Vec<u64>)> {
    let f = Npz::read(path)?;
    let (ss, states) = f.floats("states")?;
    let (_, actions) = f.floats("actions")?;
    let (_, lengths) = f.ints("lengths")?;
    let (sp, params) = f.floats("params")?;
    let (_, bd) = f.floats("bd")?;
    let (_, it) = f.ints("iteration")?;
    let n = ss[0];
    let mut tr = Trajectories::empty(env, n, sp[1]);
    if tr.states.len() != states.len() || tr.params.len() != params.len() || tr.bd.len() != bd.len() {
        return Err(Error::bad_file(
            path,
            "checkpoint arrays do not match the environment",
        ));
    }
    tr.states = states;
    tr.actions = actions;
    tr.lengths = lengths.into_iter().map(|l| l as usize).collect();
    tr.params = params;
    tr.bd = bd;
    Ok((tr, it.into_iter().map(|g| g as u64).collect()))
}

#[derive(Serialize, Deserialize)]
struct CkptState {
    done: usize,
    real_evaluations: usize,
    pending_epochs: usize,
    #[serde(with = "super::nullable")]
    pending_holdout_loss: f64,
    pending_seconds: f64,
    has_model_archive: bool,
}

/// What a checkpoint was made with: the resolved configuration, the mbns version and the
/// environment's revision. Resuming needs all three unchanged.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct CkptIdentity {
    config: String,
    mbns: String,
    env_revision: u32,
}

impl CkptIdentity {
    fn of(c: &super::config::RunConfig, env: &dyn Env) -> Self {
        Self {
            config: c.to_toml(),
            mbns: env!("CARGO_PKG_VERSION").to_string(),
            env_revision: env.revision(),
        }
    }
}

/// `digest.json` of a checkpoint: its identity and the CRC-32 of each of its files, written
/// last, so a checkpoint without one is incomplete.
#[derive(Serialize, Deserialize)]
struct CkptDigest {
    identity: CkptIdentity,
    files: std::collections::BTreeMap<String, String>,
}

const CKPT_FILES: [&str; 6] = [
    "data.npz",
    "model.mbns",
    "real.npz",
    "model_archive.npz",
    "metrics.jsonl",
    "state.json",
];

fn file_crc(path: &Path) -> Result<String> {
    let bytes = crate::limits::read_file(path)?;
    Ok(format!("{:08x}", crc32fast::hash(&bytes)))
}

/// The configuration keys (dotted) whose values differ between two TOML texts.
fn changed_keys(a: &str, b: &str) -> Vec<String> {
    fn flat(prefix: &str, v: &toml::Value, out: &mut std::collections::BTreeMap<String, String>) {
        match v {
            toml::Value::Table(t) => {
                for (k, v) in t {
                    let key = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    flat(&key, v, out);
                }
            }
            v => {
                out.insert(prefix.to_string(), v.to_string());
            }
        }
    }
    let parse = |s: &str| {
        let mut m = std::collections::BTreeMap::new();
        if let Ok(v) = s.parse::<toml::Table>() {
            flat("", &toml::Value::Table(v), &mut m);
        }
        m
    };
    let (a, b) = (parse(a), parse(b));
    let mut keys: Vec<String> = a
        .keys()
        .chain(b.keys())
        .filter(|k| a.get(*k) != b.get(*k))
        .cloned()
        .collect();
    keys.sort();
    keys.dedup();
    keys
}

/// Why a checkpoint cannot be resumed.
enum CkptProblem {
    /// Made with another configuration, mbns or environment: no older checkpoint helps.
    Identity(String),
    /// Incomplete or corrupted: an older checkpoint may be intact.
    Damaged(Error),
}

fn verify_checkpoint(dir: &Path, identity: &CkptIdentity) -> std::result::Result<(), CkptProblem> {
    let dp = dir.join("digest.json");
    let damaged = |msg: String| CkptProblem::Damaged(Error::bad_file(&dp, msg));
    let text = std::fs::read_to_string(&dp)
        .map_err(|e| damaged(format!("unreadable ({e}): incomplete checkpoint")))?;
    let d: CkptDigest = serde_json::from_str(&text).map_err(|e| damaged(format!("malformed: {e}")))?;
    let what = dir.display();
    if d.identity.mbns != identity.mbns {
        return Err(CkptProblem::Identity(format!(
            "{what}: written by mbns {}, this is {}",
            d.identity.mbns, identity.mbns
        )));
    }
    if d.identity.env_revision != identity.env_revision {
        return Err(CkptProblem::Identity(format!(
            "{what}: made with revision {} of the environment, which is now at {}",
            d.identity.env_revision, identity.env_revision
        )));
    }
    if d.identity.config != identity.config {
        return Err(CkptProblem::Identity(format!(
            "{what}: the run's config.toml changed since this checkpoint (keys: {}); resuming needs the configuration it was made with",
            changed_keys(&d.identity.config, &identity.config).join(", ")
        )));
    }
    for (name, crc) in &d.files {
        let p = dir.join(name);
        match file_crc(&p) {
            Ok(c) if c == *crc => {}
            Ok(_) => {
                return Err(CkptProblem::Damaged(Error::bad_file(
                    &p,
                    "changed or corrupted since the checkpoint was written",
                )));
            }
            Err(e) => return Err(CkptProblem::Damaged(e)),
        }
    }
    Ok(())
}

/// The state of the newest intact checkpoint, falling back to the previous one (kept until the
/// next is complete) when the newest is damaged, saying so; `None` when there is none.
fn resume_checkpoint(paths: &RunPaths, env: &dyn Env, identity: &CkptIdentity) -> Result<Option<State>> {
    let mut all = paths.checkpoints();
    all.sort_by_key(|(k, _)| std::cmp::Reverse(*k));
    let mut first_problem: Option<Error> = None;
    for (_, p) in &all {
        match verify_checkpoint(p, identity).map_err(|e| match e {
            CkptProblem::Identity(m) => Err(Error::invalid("--resume", m)),
            CkptProblem::Damaged(e) => Ok(e),
        }) {
            Ok(()) => {
                if let Some(e) = &first_problem {
                    eprintln!("note: {e}; resuming from the previous checkpoint {}", p.display());
                }
                return load_checkpoint(p, env).map(Some);
            }
            Err(Err(identity_error)) => return Err(identity_error),
            Err(Ok(damage)) => {
                first_problem.get_or_insert(damage);
            }
        }
    }
    match first_problem {
        Some(e) => Err(e),
        None => Ok(None),
    }
}

fn save_checkpoint(paths: &RunPaths, st: &State, identity: &CkptIdentity) -> Result<()> {
    let root = paths.dir.join("checkpoints");
    std::fs::create_dir_all(&root).map_err(|e| Error::io(&root, e))?;
    let tmp = tempfile::Builder::new()
        .prefix(".partial-")
        .tempdir_in(&root)
        .map_err(|e| Error::io(&root, e))?;
    let t = tmp.path();
    write_npz(t.join("data.npz"), &transition_arrays(&st.data))?;
    st.model.save(t.join("model.mbns"))?;
    write_npz(t.join("real.npz"), &traj_arrays(&st.real, &st.real_iteration))?;
    if let Some(ma) = &st.model_archive {
        write_npz(t.join("model_archive.npz"), &traj_arrays(ma, &vec![0; ma.n]))?;
    }
    let lines: String = st
        .metrics
        .iter()
        .map(|m| serde_json::to_string(m).unwrap_or_default() + "\n")
        .collect();
    std::fs::write(t.join("metrics.jsonl"), lines).map_err(|e| Error::io(t, e))?;
    let cs = CkptState {
        done: st.done,
        real_evaluations: st.real_evaluations,
        pending_epochs: st.pending_train.0,
        pending_holdout_loss: st.pending_train.1,
        pending_seconds: st.pending_train.2,
        has_model_archive: st.model_archive.is_some(),
    };
    std::fs::write(
        t.join("state.json"),
        serde_json::to_string_pretty(&cs).unwrap_or_default(),
    )
    .map_err(|e| Error::io(t, e))?;
    let mut files = std::collections::BTreeMap::new();
    for name in CKPT_FILES {
        let p = t.join(name);
        if p.exists() {
            files.insert(name.to_string(), file_crc(&p)?);
        }
    }
    let digest = CkptDigest {
        identity: identity.clone(),
        files,
    };
    std::fs::write(
        t.join("digest.json"),
        serde_json::to_string_pretty(&digest).unwrap_or_default(),
    )
    .map_err(|e| Error::io(t, e))?;
    let dst = paths.ckpt(st.done);
    if dst.exists() {
        std::fs::remove_dir_all(&dst).map_err(|e| Error::io(&dst, e))?;
    }
    let kept = tmp.keep();
    std::fs::rename(&kept, &dst).map_err(|e| Error::io(&dst, e))?;
    // Older checkpoints are superseded; the previous one is kept, for `--resume` to fall back
    // on should this one be damaged.
    for k in 0..st.done.saturating_sub(1) {
        let _ = std::fs::remove_dir_all(paths.ckpt(k));
    }
    Ok(())
}

fn load_checkpoint(dir: &Path, env: &dyn Env) -> Result<State> {
    let sp = dir.join("state.json");
    let text = std::fs::read_to_string(&sp).map_err(|e| Error::io(&sp, e))?;
    let cs: CkptState = serde_json::from_str(&text).map_err(|e| Error::bad_file(&sp, e.to_string()))?;
    let data = read_transitions(dir.join("data.npz"))?;
    let model = EnsembleModel::load(dir.join("model.mbns"))?;
    let (real, real_iteration) = read_traj(&dir.join("real.npz"), env)?;
    let model_archive = if cs.has_model_archive {
        Some(read_traj(&dir.join("model_archive.npz"), env)?.0)
    } else {
        None
    };
    let mp = dir.join("metrics.jsonl");
    let text = std::fs::read_to_string(&mp).map_err(|e| Error::io(&mp, e))?;
    let metrics = text
        .lines()
        .map(|l| serde_json::from_str(l).map_err(|e| Error::bad_file(&mp, e.to_string())))
        .collect::<Result<Vec<_>>>()?;
    Ok(State {
        done: cs.done,
        real_evaluations: cs.real_evaluations,
        data,
        model,
        real,
        real_iteration,
        model_archive,
        metrics,
        pending_train: (cs.pending_epochs, cs.pending_holdout_loss, cs.pending_seconds),
    })
}

fn write_outputs(cfg: &CheckedRunConfig, env: &dyn Env, paths: &RunPaths, st: &State) -> Result<Summary> {
    let d = &paths.dir;
    let lines: String = st
        .metrics
        .iter()
        .map(|m| serde_json::to_string(m).unwrap_or_default() + "\n")
        .collect();
    crate::data::npz::write_atomic(&d.join("metrics.jsonl"), |w| {
        std::io::Write::write_all(w, lines.as_bytes())
    })?;
    write_npz(d.join("archive.npz"), &traj_arrays(&st.real, &st.real_iteration))?;
    if let Some(ma) = &st.model_archive {
        write_npz(d.join("model_archive.npz"), &traj_arrays(ma, &vec![0; ma.n]))?;
    }
    write_npz(d.join("data.npz"), &transition_arrays(&st.data))?;
    st.model.save(d.join("model.mbns"))?;
    let last = st.metrics.last();
    let mut cov = CoverageGrid::new(env.bd_bounds(), cfg.ns.cells().max(1));
    cov.insert(&st.real.bd);
    let summary = Summary {
        env: env.name().to_string(),
        init: cfg.cfg.init.method.clone(),
        seed: cfg.cfg.seed,
        iterations: st.done,
        real_evaluations: st.real_evaluations,
        real_archive_size: st.real.n,
        real_archive_coverage: cov.coverage(),
        final_bd_error_median: last.map_or(f64::NAN, |m| m.bd_error_median),
        final_prediction_errors: last.map_or(vec![], |m| m.prediction_errors.clone()),
        final_test_bd_error_median: last.map_or(f64::NAN, |m| m.test_bd_error_median),
        final_test_prediction_errors: last.map_or(vec![], |m| m.test_prediction_errors.clone()),
    };
    let js = serde_json::to_string_pretty(&summary).unwrap_or_default();
    crate::data::npz::write_atomic(&d.join("summary.json"), |w| {
        std::io::Write::write_all(w, js.as_bytes())
    })?;
    Ok(summary)
}
