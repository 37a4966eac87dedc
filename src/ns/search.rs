//! The Novelty Search loop: configuration, one runner, per-generation records, coverage.
//!
//! Generation 0 evaluates `mu` genomes drawn uniformly in the bounds, scores them against each
//! other and offers them to the archive. Each later generation: the [`Emitter`] asks `lambda`
//! offspring, the [`Evaluator`] evaluates the batch, parents and offspring are (re-)scored
//! against archive ∪ parents ∪ offspring, the offspring are offered to the archive, and the `mu`
//! most novel of parents + offspring survive (ties: parents first, then lower index). With the
//! defaults (6 random additions per generation, 100 generations) the archive ends with 606
//! members from 20 100 evaluations, as in the study.
//!
//! Seeds: the initial genomes, the offspring and the archive's random draws each come from their
//! own stream derived from the run seed and the generation, and evaluation is thread-count
//! independent, so a run depends only on its seed.

use std::ops::ControlFlow;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::archive::{AddStrategy, Archive};
use super::emitter::{Emitter, Mutation};
use super::novelty::{Aggregation, novelty, novelty_members};
use super::traj::{empty_like, gather2_into};
use crate::env::Env;
use crate::policy::{Controller, PARAM_BOUNDS, Trajectories};
use crate::policy::{Evaluation, Evaluator};
use crate::rng::{derive_seed, task_rng};
use crate::{Error, Result};
use rand::RngExt;

/// Novelty Search parameters, as read from a config file (unchecked; see [`NsConfig::check`]).
/// Every field has the study's default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NsConfig {
    /// Population size (parents kept each generation).
    pub mu: usize,
    /// Offspring per generation.
    pub lambda: usize,
    /// Generations after the initial population.
    pub generations: usize,
    /// Nearest neighbours in the novelty.
    pub k: usize,
    /// Archive add strategy and its parameters.
    pub archive: AddStrategy,
    /// Mutation operator and its parameters.
    pub mutation: Mutation,
    /// Bounds of every genome parameter.
    pub bounds: [f64; 2],
    /// Coverage grid cells per descriptor dimension; `None`: 50 in 2-D, 20 in 3-D (and beyond),
    /// 100 in 1-D.
    pub coverage_cells: Option<usize>,
    /// How per-member descriptors (model evaluators) are combined into a novelty.
    pub novelty_aggregation: Aggregation,
    /// The study's code (diversity_algorithms' `updateNovelty`) gives every individual novelty 0
    /// while the archive holds fewer than `k` members (generations 0–2 with the defaults, during
    /// which selection then keeps the parents). `true` reproduces that; `false` (default) scores
    /// with `k = min(k, available)` from the start.
    pub warmup: bool,
}

impl Default for NsConfig {
    fn default() -> Self {
        Self {
            mu: 100,
            lambda: 200,
            generations: 100,
            k: 15,
            archive: AddStrategy::default(),
            mutation: Mutation::default(),
            bounds: PARAM_BOUNDS,
            coverage_cells: None,
            novelty_aggregation: Aggregation::MeanPrediction,
            warmup: false,
        }
    }
}

/// Largest coverage grid accepted (cells in total).
const MAX_CELLS: f64 = 1e8;

/// Default coverage cells per dimension for a descriptor of `bd_dim` dimensions.
pub fn default_cells(bd_dim: usize) -> usize {
    match bd_dim {
        1 => 100,
        2 => 50,
        _ => 20,
    }
}

/// A configuration that passed [`NsConfig::check`], with every default resolved.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckedNsConfig {
    cfg: NsConfig,
    cells: usize,
}

impl std::ops::Deref for CheckedNsConfig {
    type Target = NsConfig;
    fn deref(&self) -> &NsConfig {
        &self.cfg
    }
}

impl CheckedNsConfig {
    /// Coverage cells per dimension.
    pub fn cells(&self) -> usize {
        self.cells
    }
    /// The resolved configuration (defaults filled in), as written to `config.toml`.
    pub fn resolved(&self) -> &NsConfig {
        &self.cfg
    }
}

fn bad(key: &str, msg: String) -> Error {
    Error::invalid(format!("ns.{key}"), msg)
}

impl NsConfig {
    /// The largest archive this configuration can build.
    pub fn max_archive(&self) -> usize {
        // Saturating: `generations` is a user number; an absurd one is refused by the memory
        // check, not wrapped around.
        self.archive.max_added(self.mu).saturating_add(
            self.generations
                .saturating_mul(self.archive.max_added(self.lambda)),
        )
    }

    /// Refuses a search whose archive and evaluation log (and their copies for writing) would
    /// not fit in memory, naming `ns.generations`.
    pub fn check_memory(&self, env: &dyn Env) -> Result<()> {
        let (h, o, a, d) = (
            env.horizon() as u128,
            env.obs_dim() as u128,
            env.act_dim() as u128,
            env.bd_dim() as u128,
        );
        let p = Controller::new(env.obs_dim(), env.act_dim()).n_params() as u128;
        // f64s per archive member: trajectory, genome, descriptor, generation and novelty.
        let member = 8 * ((h + 1) * o + h * a + p + d + 2);
        let evaluations = (self.mu as u128) + self.generations as u128 * self.lambda as u128;
        // Per evaluation: its descriptor and generation, plus one log record per generation.
        let log = evaluations * 8 * (d + 1) + self.generations as u128 * 128;
        // The outputs are written from copies of these.
        let population = 3 * (self.mu as u128 + self.lambda as u128) * member;
        let total = 2 * (self.max_archive() as u128 * member + log) + population;
        crate::limits::check("ns.generations", u64::try_from(total).unwrap_or(u64::MAX))
    }

    /// Validates the configuration for descriptors of `bd_dim` dimensions. Errors name the key
    /// (`ns.k`, `ns.mutation.eta`, …) and the offending value.
    pub fn check(&self, bd_dim: usize) -> Result<CheckedNsConfig> {
        if bd_dim == 0 {
            return Err(bad(
                "bd_dim",
                "the environment has no behaviour descriptor".into(),
            ));
        }
        if self.mu == 0 {
            return Err(bad(
                "mu",
                "mu = 0: the population needs at least one individual".into(),
            ));
        }
        if self.lambda == 0 {
            return Err(bad(
                "lambda",
                "lambda = 0: each generation needs at least one offspring".into(),
            ));
        }
        let largest = (self.mu.saturating_add(self.lambda) - 1).saturating_add(self.max_archive());
        if self.k == 0 {
            return Err(bad("k", "k = 0: novelty needs at least one neighbour".into()));
        }
        if self.k > largest {
            return Err(bad(
                "k",
                format!(
                    "k = {} exceeds the most neighbours this run can ever have: {largest} \
                     (mu {} + lambda {} - 1 + largest archive {})",
                    self.k,
                    self.mu,
                    self.lambda,
                    self.max_archive()
                ),
            ));
        }
        let [lo, hi] = self.bounds;
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return Err(bad(
                "bounds",
                format!("bounds = [{lo}, {hi}]: need finite lo < hi"),
            ));
        }
        let prob = |key: &str, p: f64| {
            if (0.0..=1.0).contains(&p) {
                Ok(())
            } else {
                Err(bad(key, format!("{p} is not a probability in [0, 1]")))
            }
        };
        match self.mutation {
            Mutation::Polynomial { eta, indpb } => {
                if !(eta.is_finite() && eta > 0.0) {
                    return Err(bad(
                        "mutation.eta",
                        format!("eta = {eta}: must be finite and > 0"),
                    ));
                }
                prob("mutation.indpb", indpb)?;
            }
            Mutation::Gaussian { sigma, indpb } => {
                if !(sigma.is_finite() && sigma > 0.0) {
                    return Err(bad(
                        "mutation.sigma",
                        format!("sigma = {sigma}: must be finite and > 0"),
                    ));
                }
                prob("mutation.indpb", indpb)?;
            }
        }
        match self.archive {
            AddStrategy::Random { lambda_add } | AddStrategy::Novel { lambda_add } => {
                if lambda_add > self.lambda {
                    return Err(bad(
                        "archive.lambda_add",
                        format!("lambda_add = {lambda_add} exceeds lambda = {}", self.lambda),
                    ));
                }
            }
            AddStrategy::Threshold {
                initial,
                lower_after,
                lower_factor,
                raise_factor,
                ..
            } => {
                if !(initial.is_finite() && initial >= 0.0) {
                    return Err(bad(
                        "archive.initial",
                        format!("initial = {initial}: must be finite and ≥ 0"),
                    ));
                }
                if lower_after == 0 {
                    return Err(bad("archive.lower_after", "lower_after = 0: must be ≥ 1".into()));
                }
                if !(lower_factor > 0.0 && lower_factor <= 1.0) {
                    return Err(bad(
                        "archive.lower_factor",
                        format!("lower_factor = {lower_factor}: must be in (0, 1]"),
                    ));
                }
                if !(raise_factor.is_finite() && raise_factor >= 1.0) {
                    return Err(bad(
                        "archive.raise_factor",
                        format!("raise_factor = {raise_factor}: must be finite and ≥ 1"),
                    ));
                }
            }
        }
        let cells = self.coverage_cells.unwrap_or_else(|| default_cells(bd_dim));
        if cells == 0 || (cells as f64).powi(bd_dim as i32) > MAX_CELLS {
            return Err(bad(
                "coverage_cells",
                format!("coverage_cells = {cells}: need ≥ 1 and at most 1e8 cells in {bd_dim}-D"),
            ));
        }
        let mut cfg = self.clone();
        cfg.coverage_cells = Some(cells);
        Ok(CheckedNsConfig { cfg, cells })
    }
}

/// A grid over the descriptor bounds, remembering which cells hold at least one descriptor.
///
/// Cell `j` of a dimension with bounds `[lo, hi]` holds `lo + j w ≤ x < lo + (j+1) w`,
/// `w = (hi - lo) / cells`; `x = hi` falls in the last cell. Descriptors outside the bounds or with
/// a non-finite coordinate fall in no cell.
#[derive(Debug, Clone)]
pub struct CoverageGrid {
    bounds: Vec<[f64; 2]>,
    cells: usize,
    filled: Vec<bool>,
    count: usize,
}

impl CoverageGrid {
    /// An empty grid with `cells` per dimension over `bounds`.
    ///
    /// # Panics
    /// If `cells^dim` overflows memory (the config check bounds it).
    pub fn new(bounds: &[[f64; 2]], cells: usize) -> Self {
        let total = cells.pow(bounds.len() as u32);
        Self {
            bounds: bounds.to_vec(),
            cells,
            filled: vec![false; total],
            count: 0,
        }
    }

    /// The cell of `bd`, if it is in bounds.
    pub fn cell(&self, bd: &[f64]) -> Option<usize> {
        let mut idx = 0;
        for (x, [lo, hi]) in bd.iter().zip(&self.bounds) {
            if !(x.is_finite() && *x >= *lo && *x <= *hi) {
                return None;
            }
            let j = (((x - lo) / (hi - lo)) * self.cells as f64) as usize;
            idx = idx * self.cells + j.min(self.cells - 1);
        }
        Some(idx)
    }

    /// Marks the cells of every descriptor of `bds` (`n × dim`).
    pub fn insert(&mut self, bds: &[f64]) {
        for bd in bds.chunks_exact(self.bounds.len()) {
            if let Some(c) = self.cell(bd)
                && !self.filled[c]
            {
                self.filled[c] = true;
                self.count += 1;
            }
        }
    }

    /// Whether cell `c` holds a descriptor.
    pub fn is_filled(&self, c: usize) -> bool {
        self.filled[c]
    }

    /// The centre of cell `c` (as numbered by [`CoverageGrid::cell`]).
    pub fn centre(&self, mut c: usize) -> Vec<f64> {
        let mut x = vec![0.0; self.bounds.len()];
        for (xi, [lo, hi]) in x.iter_mut().zip(&self.bounds).rev() {
            let j = c % self.cells;
            c /= self.cells;
            *xi = lo + (j as f64 + 0.5) * (hi - lo) / self.cells as f64;
        }
        x
    }

    /// Fraction of cells holding at least one descriptor.
    pub fn coverage(&self) -> f64 {
        self.count as f64 / self.filled.len() as f64
    }
}

/// Fraction of the `cells_per_dim^dim` grid cells over `bounds` holding at least one of the
/// descriptors `bds` (`n × dim`, `dim = bounds.len()`). See [`CoverageGrid`] for the cell rule.
pub fn coverage(bds: &[f64], bounds: &[[f64; 2]], cells_per_dim: usize) -> f64 {
    let mut g = CoverageGrid::new(bounds, cells_per_dim);
    g.insert(bds);
    g.coverage()
}

/// What one generation did. Times are wall-clock seconds spent in this generation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GenerationRecord {
    /// 0 for the initial population.
    pub generation: usize,
    /// Archive members after this generation's additions.
    pub archive_size: usize,
    /// Coverage of the archive's descriptors.
    pub coverage: f64,
    /// Coverage of every descriptor evaluated so far.
    pub coverage_evaluated: f64,
    /// Mean novelty of the new population.
    pub mean_novelty: f64,
    /// Largest novelty of the new population.
    pub max_novelty: f64,
    /// Evaluations so far (controllers run on the evaluator).
    pub evaluations: u64,
    /// Seconds in the evaluator.
    pub eval_seconds: f64,
    /// Seconds scoring novelty.
    pub novelty_seconds: f64,
    /// Seconds for the whole generation (evaluation, novelty, emitter, archive, bookkeeping).
    pub seconds: f64,
}

impl GenerationRecord {
    /// The CSV header of [`GenerationRecord::csv_row`].
    pub const CSV_HEADER: &'static str = "generation,archive_size,coverage,coverage_evaluated,mean_novelty,\
max_novelty,evaluations,eval_seconds,novelty_seconds,seconds";

    /// One CSV line (no newline).
    pub fn csv_row(&self) -> String {
        format!(
            "{},{},{},{},{},{},{},{:.6},{:.6},{:.6}",
            self.generation,
            self.archive_size,
            self.coverage,
            self.coverage_evaluated,
            self.mean_novelty,
            self.max_novelty,
            self.evaluations,
            self.eval_seconds,
            self.novelty_seconds,
            self.seconds
        )
    }
}

/// The current population: trajectories (genomes and descriptors included), novelty as last
/// scored, generation of birth, and per-member descriptors when the evaluator gives them.
#[derive(Debug, Clone, PartialEq)]
pub struct Population {
    /// One row per individual.
    pub trajectories: Trajectories,
    /// Novelty as scored in the last generation.
    pub novelty: Vec<f64>,
    /// Generation each individual was born in.
    pub born: Vec<u64>,
    /// `(members, n, bd_dim)` per-member descriptors, when the evaluator returns them.
    pub members: Option<(usize, Vec<f64>)>,
}

/// What a generation shows an [`Observer`].
pub struct GenerationView<'a> {
    /// The record of the generation just finished.
    pub record: &'a GenerationRecord,
    /// The archive after it.
    pub archive: &'a Archive,
    /// The new population.
    pub population: &'a Population,
}

/// Called after every generation (including generation 0); may stop the run early.
pub trait Observer {
    /// Sees the generation; `ControlFlow::Break(())` ends the run after it.
    fn observe(&mut self, view: &GenerationView<'_>) -> Result<ControlFlow<()>>;
}

struct Progress<'a>(&'a mut dyn FnMut(&GenerationRecord));

impl Observer for Progress<'_> {
    fn observe(&mut self, view: &GenerationView<'_>) -> Result<ControlFlow<()>> {
        (self.0)(view.record);
        Ok(ControlFlow::Continue(()))
    }
}

/// Everything a run produced.
#[derive(Debug, Clone)]
pub struct NsResult {
    /// The resolved configuration.
    pub config: NsConfig,
    /// The run seed.
    pub seed: u64,
    /// The evaluator's name.
    pub evaluator: String,
    /// The final archive.
    pub archive: Archive,
    /// The final population.
    pub population: Population,
    /// One record per generation, generation 0 first.
    pub records: Vec<GenerationRecord>,
    /// Every descriptor evaluated, in evaluation order (`evaluations × bd_dim`).
    pub evaluated_bd: Vec<f64>,
    /// The generation of each row of `evaluated_bd`.
    pub evaluated_generation: Vec<u64>,
    /// Wall-clock seconds of the whole run.
    pub seconds: f64,
}

// Seed streams of a run.
const STREAM_INIT: u64 = 1;
const STREAM_EMIT: u64 = 2;
const STREAM_ARCHIVE: u64 = 3;

/// Runs Novelty Search on `evaluator` for an environment `env` (dimensions and descriptor
/// bounds), reporting every generation to `progress`. See [`run_observed`].
pub fn run(
    env: &dyn Env,
    evaluator: &mut dyn Evaluator,
    cfg: &NsConfig,
    seed: u64,
    progress: &mut dyn FnMut(&GenerationRecord),
) -> Result<NsResult> {
    run_observed(env, evaluator, cfg, seed, &mut Progress(progress))
}

/// Checks an evaluation's shape against the batch asked for.
fn check_evaluation(
    ev: &Evaluation,
    n: usize,
    p: usize,
    bd_dim: usize,
    agg: Aggregation,
    who: &str,
) -> Result<()> {
    let tr = &ev.trajectories;
    let what = || format!("evaluator {who}");
    if tr.n != n || tr.n_params != p || tr.bd_dim != bd_dim || tr.bd.len() != n * bd_dim {
        return Err(Error::invalid(
            what(),
            format!(
                "returned {} rows with {} parameters and {}-D descriptors for {n} × {p} asked, {bd_dim}-D",
                tr.n, tr.n_params, tr.bd_dim
            ),
        ));
    }
    match (&ev.members, agg) {
        (None, Aggregation::MeanPrediction) => Ok(()),
        (None, _) => Err(Error::invalid(
            "ns.novelty_aggregation",
            format!(
                "'{}' needs per-member descriptors, which {who} does not give",
                agg.name()
            ),
        )),
        (Some(m), _) => {
            if m.members == 0 || m.data.len() != m.members * n * bd_dim {
                return Err(Error::invalid(
                    what(),
                    format!(
                        "per-member descriptors: {} values for {} members × {n} × {bd_dim}",
                        m.data.len(),
                        m.members
                    ),
                ));
            }
            Ok(())
        }
    }
}

/// Per-member descriptors of the rows `picks` of two populations (`(0, i)`: row `i` of `a`).
fn gather_members(
    a: &(usize, Vec<f64>),
    b: &(usize, Vec<f64>),
    na: usize,
    nb: usize,
    d: usize,
    picks: &[(u8, usize)],
) -> (usize, Vec<f64>) {
    let m = a.0;
    let mut out = Vec::with_capacity(m * picks.len() * d);
    for j in 0..m {
        for &(w, i) in picks {
            let (src, n) = if w == 0 { (&a.1, na) } else { (&b.1, nb) };
            let off = (j * n + i) * d;
            out.extend_from_slice(&src[off..off + d]);
        }
    }
    (m, out)
}

/// Novelty of every individual of a population (descriptors `bd`, optional per-member
/// descriptors) against `archive` plus the population itself.
fn score(
    archive: &[f64],
    bd: &[f64],
    members: Option<&(usize, Vec<f64>)>,
    d: usize,
    k: usize,
    agg: Aggregation,
) -> Vec<f64> {
    match (agg, members) {
        (Aggregation::MeanPrediction, _) | (_, None) => novelty(archive, bd, d, k),
        (_, Some((m, data))) => novelty_members(archive, data, *m, d, k, agg),
    }
}

/// A Novelty Search in progress: the archive, the population and the counters after its last
/// finished generation. [`Search::start`] runs generation 0, [`Search::step`] one more; every
/// random draw comes from (seed, stream, generation), so a search rebuilt from its parts
/// ([`Search::from_parts`]) continues exactly as the original would have.
pub struct Search {
    cfg: CheckedNsConfig,
    seed: u64,
    who: String,
    p: usize,
    d: usize,
    generation: usize,
    evaluations: u64,
    archive: Archive,
    pop: Population,
    spare: Trajectories,
    all_grid: CoverageGrid,
    arch_grid: CoverageGrid,
}

/// What one generation produced: its record and the batch it evaluated (genomes, trajectories
/// and descriptors), in evaluation order.
pub struct Generation {
    pub record: GenerationRecord,
    pub evaluated: Trajectories,
}

impl Search {
    /// Checks `cfg`, evaluates `mu` uniform genomes (generation 0) and offers them to the archive.
    pub fn start(
        env: &dyn Env,
        evaluator: &mut dyn Evaluator,
        cfg: &NsConfig,
        seed: u64,
    ) -> Result<(Self, Generation)> {
        let d = env.bd_dim();
        let cfg = cfg.check(d)?;
        cfg.check_memory(env)?;
        let p = Controller::new(env.obs_dim(), env.act_dim()).n_params();
        let [lo, hi] = cfg.bounds;
        let (mu, k, agg) = (cfg.mu, cfg.k, cfg.novelty_aggregation);
        let who = evaluator.name().to_string();
        let t0 = Instant::now();
        let init_seed = derive_seed(seed, STREAM_INIT);
        let mut genomes = vec![0.0; mu * p];
        for (i, g) in genomes.chunks_exact_mut(p).enumerate() {
            let mut r = task_rng(init_seed, i as u64);
            for x in g {
                *x = r.random_range(lo..=hi);
            }
        }
        let te = Instant::now();
        let ev = evaluator.evaluate(&genomes)?;
        let eval_seconds = te.elapsed().as_secs_f64();
        check_evaluation(&ev, mu, p, d, agg, &who)?;
        let members = ev.members.map(|m| (m.members, m.data));
        let tn = Instant::now();
        let nov = if cfg.warmup {
            vec![0.0; mu]
        } else {
            score(&[], &ev.trajectories.bd, members.as_ref(), d, k, agg)
        };
        let novelty_seconds = tn.elapsed().as_secs_f64();
        let archive = Archive::new(cfg.archive, &ev.trajectories);
        let pop = Population {
            trajectories: ev.trajectories,
            novelty: nov,
            born: vec![0; mu],
            members,
        };
        let spare = empty_like(&pop.trajectories);
        let mut s = Self {
            all_grid: CoverageGrid::new(env.bd_bounds(), cfg.cells()),
            arch_grid: CoverageGrid::new(env.bd_bounds(), cfg.cells()),
            cfg,
            seed,
            who,
            p,
            d,
            generation: 0,
            evaluations: mu as u64,
            archive,
            pop,
            spare,
        };
        let mut ar = task_rng(derive_seed(seed, STREAM_ARCHIVE), 0);
        let added = s.archive.add(&s.pop.trajectories, &s.pop.novelty, 0, &mut ar);
        s.arch_grid.insert(&gather_bd(&s.pop.trajectories.bd, d, &added));
        s.all_grid.insert(&s.pop.trajectories.bd);
        let record = s.record(t0, eval_seconds, novelty_seconds);
        let evaluated = s.pop.trajectories.clone();
        Ok((s, Generation { record, evaluated }))
    }

    /// A search continuing after generation `generation`, from its archive and population and
    /// every descriptor it evaluated so far (`evaluated_bd`, for the evaluated coverage).
    #[allow(clippy::too_many_arguments)]
    pub fn from_parts(
        env: &dyn Env,
        evaluator: &dyn Evaluator,
        cfg: &NsConfig,
        seed: u64,
        generation: usize,
        evaluations: u64,
        archive: Archive,
        population: Population,
        evaluated_bd: &[f64],
    ) -> Result<Self> {
        let d = env.bd_dim();
        let cfg = cfg.check(d)?;
        let p = Controller::new(env.obs_dim(), env.act_dim()).n_params();
        if population.trajectories.n != cfg.mu || population.trajectories.n_params != p {
            return Err(Error::invalid(
                "ns population",
                format!(
                    "{} rows of {} parameters, expected {} of {p}",
                    population.trajectories.n, population.trajectories.n_params, cfg.mu
                ),
            ));
        }
        let mut all_grid = CoverageGrid::new(env.bd_bounds(), cfg.cells());
        all_grid.insert(evaluated_bd);
        let mut arch_grid = CoverageGrid::new(env.bd_bounds(), cfg.cells());
        arch_grid.insert(archive.bd());
        Ok(Self {
            spare: empty_like(&population.trajectories),
            cfg,
            seed,
            who: evaluator.name().to_string(),
            p,
            d,
            generation,
            evaluations,
            archive,
            pop: population,
            all_grid,
            arch_grid,
        })
    }

    /// The last finished generation.
    pub fn generation(&self) -> usize {
        self.generation
    }

    /// Controllers evaluated so far.
    pub fn evaluations(&self) -> u64 {
        self.evaluations
    }

    /// The archive.
    pub fn archive(&self) -> &Archive {
        &self.archive
    }

    /// The current population.
    pub fn population(&self) -> &Population {
        &self.pop
    }

    fn record(&self, tg: Instant, eval_seconds: f64, novelty_seconds: f64) -> GenerationRecord {
        let mu = self.cfg.mu;
        GenerationRecord {
            generation: self.generation,
            archive_size: self.archive.len(),
            coverage: self.arch_grid.coverage(),
            coverage_evaluated: self.all_grid.coverage(),
            mean_novelty: self.pop.novelty.iter().sum::<f64>() / mu as f64,
            max_novelty: self.pop.novelty.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            evaluations: self.evaluations,
            eval_seconds,
            novelty_seconds,
            seconds: tg.elapsed().as_secs_f64(),
        }
    }

    /// Runs the next generation with `lambda` offspring ([`NsConfig::lambda`], or fewer where a
    /// budget cuts the last generation; the offspring are then a prefix of the full batch).
    pub fn step(&mut self, evaluator: &mut dyn Evaluator, lambda: usize) -> Result<Generation> {
        let (mu, k, agg, p, d) = (
            self.cfg.mu,
            self.cfg.k,
            self.cfg.novelty_aggregation,
            self.p,
            self.d,
        );
        let generation = self.generation + 1;
        let tg = Instant::now();
        let emitter = Emitter {
            mutation: self.cfg.mutation,
            bounds: self.cfg.bounds,
        };
        let (offspring, _) = emitter.ask(
            &self.pop.trajectories.params,
            p,
            lambda,
            derive_seed(self.seed, STREAM_EMIT),
            generation as u64,
        );
        let te = Instant::now();
        let ev = evaluator.evaluate(&offspring)?;
        let eval_seconds = te.elapsed().as_secs_f64();
        check_evaluation(&ev, lambda, p, d, agg, &self.who)?;
        let pop = &mut self.pop;
        if ev.members.is_some() != pop.members.is_some() {
            return Err(Error::invalid(
                format!("evaluator {}", self.who),
                "per-member descriptors given for some batches only",
            ));
        }
        self.evaluations += lambda as u64;
        let off = ev.trajectories;
        let off_members = ev.members.map(|m| (m.members, m.data));
        // Score parents + offspring against archive ∪ parents ∪ offspring.
        let tn = Instant::now();
        let mut bd = pop.trajectories.bd.clone();
        bd.extend_from_slice(&off.bd);
        let picks_all: Vec<(u8, usize)> = (0..mu)
            .map(|i| (0, i))
            .chain((0..lambda).map(|i| (1, i)))
            .collect();
        let all_members = match (&pop.members, &off_members) {
            (Some(a), Some(b)) => Some(gather_members(a, b, mu, lambda, d, &picks_all)),
            _ => None,
        };
        let nov = if self.cfg.warmup && self.archive.len() < k {
            vec![0.0; mu + lambda]
        } else {
            score(self.archive.bd(), &bd, all_members.as_ref(), d, k, agg)
        };
        let novelty_seconds = tn.elapsed().as_secs_f64();
        // Offer the offspring to the archive.
        let mut ar = task_rng(derive_seed(self.seed, STREAM_ARCHIVE), generation as u64);
        let added = self.archive.add(&off, &nov[mu..], generation as u64, &mut ar);
        self.arch_grid.insert(&gather_bd(&off.bd, d, &added));
        self.all_grid.insert(&off.bd);
        // The mu most novel survive; a stable sort keeps parents first on ties.
        let mut order: Vec<usize> = (0..mu + lambda).collect();
        order.sort_by(|&a, &b| nov[b].total_cmp(&nov[a]));
        order.truncate(mu);
        let picks: Vec<(u8, usize)> = order.iter().map(|&j| picks_all[j]).collect();
        let born: Vec<u64> = picks
            .iter()
            .map(|&(w, i)| if w == 0 { pop.born[i] } else { generation as u64 })
            .collect();
        let members = match (&pop.members, &off_members) {
            (Some(a), Some(b)) => Some(gather_members(a, b, mu, lambda, d, &picks)),
            _ => None,
        };
        // Survivors are copied into the spare buffers (reused: no fresh pages each generation).
        gather2_into(&mut self.spare, &pop.trajectories, &off, &picks);
        std::mem::swap(&mut self.spare, &mut pop.trajectories);
        pop.novelty = order.iter().map(|&j| nov[j]).collect();
        pop.born = born;
        pop.members = members;
        self.generation = generation;
        let record = self.record(tg, eval_seconds, novelty_seconds);
        Ok(Generation {
            record,
            evaluated: off,
        })
    }

    /// The search's result, with the records and evaluated descriptors its caller kept.
    fn finish(
        self,
        records: Vec<GenerationRecord>,
        evaluated_bd: Vec<f64>,
        evaluated_generation: Vec<u64>,
        seconds: f64,
    ) -> NsResult {
        NsResult {
            config: self.cfg.resolved().clone(),
            seed: self.seed,
            evaluator: self.who,
            archive: self.archive,
            population: self.pop,
            records,
            evaluated_bd,
            evaluated_generation,
            seconds,
        }
    }
}

/// Runs Novelty Search, calling `observer` after every generation.
///
/// `env` gives the controller's dimensions and the descriptor bounds; `evaluator` runs the
/// controllers (the real `env` or a model). The configuration is checked first
/// ([`NsConfig::check`]).
pub fn run_observed(
    env: &dyn Env,
    evaluator: &mut dyn Evaluator,
    cfg: &NsConfig,
    seed: u64,
    observer: &mut dyn Observer,
) -> Result<NsResult> {
    let start = Instant::now();
    let (mut search, mut g) = Search::start(env, evaluator, cfg, seed)?;
    let (generations, lambda) = (search.cfg.generations, search.cfg.lambda);
    let mut records = Vec::new();
    let mut evaluated_bd = Vec::new();
    let mut evaluated_generation = Vec::new();
    loop {
        evaluated_bd.extend_from_slice(&g.evaluated.bd);
        evaluated_generation.extend(std::iter::repeat_n(search.generation as u64, g.evaluated.n));
        let flow = observer.observe(&GenerationView {
            record: &g.record,
            archive: &search.archive,
            population: &search.pop,
        })?;
        records.push(g.record);
        if flow.is_break() || search.generation >= generations {
            break;
        }
        g = search.step(evaluator, lambda)?;
    }
    Ok(search.finish(
        records,
        evaluated_bd,
        evaluated_generation,
        start.elapsed().as_secs_f64(),
    ))
}

fn gather_bd(bd: &[f64], d: usize, keep: &[bool]) -> Vec<f64> {
    bd.chunks_exact(d)
        .zip(keep)
        .filter(|(_, k)| **k)
        .flat_map(|(b, _)| b.iter().copied())
        .collect()
}
