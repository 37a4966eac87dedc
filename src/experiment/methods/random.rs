//! `random-policies` and `random-actions`: each iteration evaluates `loop.batch` fresh random
//! controllers (or action sequences) on the real system, drawn by the initializer of the same
//! name from the iteration's own seed, with `[init.options]` when `init.method` names that
//! initializer (its defaults otherwise). Their real archive is the first
//! evaluation to land in each cell of the `eval.coverage_cells` grid (bounded, so checkpoints
//! stay small).

use std::path::Path;
use std::time::Instant;

use super::{model_free_metrics, read_traj, traj_arrays};
use crate::Result;
use crate::data::npz::write_npz;
use crate::experiment::config::Method as Kind;
use crate::experiment::engine::{Core, Ctx, Method, RunProgress};
use crate::experiment::metrics::IterationMetrics;
use crate::init::{InitMethod, Initializer};
use crate::ns::CoverageGrid;
use crate::ns::traj::append_rows;
use crate::policy::Trajectories;
use crate::rng::Stream;

/// A random method's state: its grid archive.
pub struct Random {
    init: Box<dyn Initializer>,
    archive: Trajectories,
    archive_iteration: Vec<u64>,
    grid: CoverageGrid,
    held: std::collections::HashSet<usize>,
}

impl Random {
    fn new(ctx: &Ctx, archive: Trajectories, archive_iteration: Vec<u64>) -> Result<Self> {
        let c = &ctx.cfg.cfg;
        // `[init]`'s options when it names this initializer, else the initializer's defaults.
        let init = match (c.loop_.method, &c.init.method) {
            (Kind::RandomActions, m @ InitMethod::RandomActions(_))
            | (Kind::RandomPolicies, m @ InitMethod::RandomPolicies(_)) => m.clone(),
            (Kind::RandomActions, _) => InitMethod::RandomActions(Default::default()),
            _ => InitMethod::RandomPolicies(Default::default()),
        };
        let grid = CoverageGrid::new(ctx.env.bd_bounds(), ctx.cfg.eval_cells);
        let held = archive
            .bd
            .chunks_exact(ctx.env.bd_dim())
            .filter_map(|b| grid.cell(b))
            .collect();
        Ok(Self {
            init: init.build()?,
            archive,
            archive_iteration,
            grid,
            held,
        })
    }

    /// An empty archive.
    pub fn start(ctx: &Ctx) -> Result<Self> {
        let p = crate::policy::Controller::new(ctx.env.obs_dim(), ctx.env.act_dim()).n_params();
        let like = Trajectories::empty(ctx.env, 0, p);
        Self::new(ctx, like, vec![])
    }

    /// The state saved in checkpoint folder `dir`.
    pub fn load(ctx: &Ctx, dir: &Path) -> Result<Self> {
        let (archive, it) = read_traj(&dir.join("archive.npz"), ctx.env)?;
        Self::new(ctx, archive, it)
    }
}

impl Method for Random {
    fn step(
        &mut self,
        ctx: &Ctx,
        core: &mut Core,
        progress: &mut dyn RunProgress,
    ) -> Result<IterationMetrics> {
        let k = core.done;
        let n = ctx.cfg.cfg.loop_.batch.min(core.left(ctx));
        progress.phase(k, "real", 1);
        let t0 = Instant::now();
        let tr = self
            .init
            .gather(ctx.env, n, Stream::RandomBatch(k as u64).seed(ctx.cfg.cfg.seed))?;
        let seconds = t0.elapsed().as_secs_f64();
        core.spend(&tr, k as i64);
        let d = ctx.env.bd_dim();
        let mut rows = vec![];
        for i in 0..tr.n {
            if let Some(c) = self.grid.cell(&tr.bd[i * d..(i + 1) * d])
                && self.held.insert(c)
            {
                rows.push(i);
            }
        }
        // Random actions have no parameters: their archive rows keep NaN ones.
        let mut tr = tr;
        if tr.n_params != self.archive.n_params {
            tr.params = vec![f64::NAN; tr.n * self.archive.n_params];
            tr.n_params = self.archive.n_params;
        }
        append_rows(&mut self.archive, &tr, &rows);
        self.archive_iteration
            .extend(std::iter::repeat_n(k as u64, rows.len()));
        let mut cov = CoverageGrid::new(ctx.env.bd_bounds(), ctx.cfg.ns.cells().max(1));
        cov.insert(&self.archive.bd);
        Ok(model_free_metrics(
            k,
            core,
            self.archive.n,
            cov.coverage(),
            tr.n,
            seconds,
        ))
    }

    fn save(&self, dir: &Path) -> Result<()> {
        write_npz(
            dir.join("archive.npz"),
            &traj_arrays(&self.archive, &self.archive_iteration),
        )
    }

    fn write_outputs(&self, _: &Ctx, dir: &Path) -> Result<()> {
        self.save(dir)
    }

    fn real_archive_bd(&self) -> &[f64] {
        &self.archive.bd
    }

    fn init_name(&self, _: &Ctx) -> String {
        "none".into()
    }
}
