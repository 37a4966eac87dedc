//! `real-ns`: Novelty Search on the real system with the `[ns]` settings (archive, novelty,
//! emitter), one generation per iteration: iteration 0 evaluates the `ns.mu` initial genomes,
//! each later one `ns.lambda` offspring (the last cut to the budget). `ns.generations` does not
//! apply: `loop.iterations` and `loop.real_budget` stop it, as every method.
//!
//! A checkpoint holds the genomes, descriptors and novelty of the archive and the population
//! (not their trajectories): on resume they are rolled out again on the real system, which is
//! deterministic, and checked against the saved descriptors. That replay is not counted as real
//! evaluations: it repeats ones already counted.

use std::path::Path;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::{model_free_metrics, traj_arrays};
use crate::data::npz::{Array, Npz, write_npz};
use crate::experiment::engine::{Core, Ctx, Method, RunProgress, to_json};
use crate::experiment::metrics::IterationMetrics;
use crate::ns::{Archive, Population, Search};
use crate::policy::{EnvEvaluator, Evaluator, Trajectories};
use crate::rng::Stream;
use crate::{Error, Result};

/// The state of `real-ns`: the search, once its first generation ran.
pub struct RealNs {
    search: Option<Search>,
}

#[derive(Serialize, Deserialize)]
struct NsState {
    generation: usize,
    evaluations: u64,
    #[serde(with = "crate::experiment::nullable")]
    threshold: f64,
    stall: usize,
}

impl RealNs {
    /// Before generation 0.
    pub fn start() -> Self {
        Self { search: None }
    }

    /// The state saved in checkpoint folder `dir`.
    pub fn load(ctx: &Ctx, core: &Core, dir: &Path) -> Result<Self> {
        let sp = dir.join("ns.json");
        if !sp.exists() {
            return Ok(Self { search: None });
        }
        let text = std::fs::read_to_string(&sp).map_err(|e| Error::io(&sp, e))?;
        let st: NsState = serde_json::from_str(&text).map_err(|e| Error::json(&sp, e))?;
        let np = dir.join("ns.npz");
        let f = Npz::read(&np)?;
        let env = ctx.env;
        let mut ev = EnvEvaluator::new(env);
        // The saved genomes, rolled out again, must give the saved descriptors.
        let mut replay = |what: &str| -> Result<Trajectories> {
            let (_, params) = f.floats(&format!("{what}_params"))?;
            let (_, bd) = f.floats(&format!("{what}_bd"))?;
            let tr = ev.evaluate(&params)?.trajectories;
            if tr.bd != bd {
                return Err(Error::bad_file(
                    &np,
                    format!("{what}: the replayed descriptors differ from the saved ones"),
                ));
            }
            Ok(tr)
        };
        let members = replay("archive")?;
        let pop = replay("population")?;
        let (_, novelty) = f.floats("archive_novelty")?;
        let (_, generation) = f.ints("archive_generation")?;
        let (_, pop_novelty) = f.floats("population_novelty")?;
        let (_, born) = f.ints("population_born")?;
        if novelty.len() != members.n
            || generation.len() != members.n
            || pop_novelty.len() != pop.n
            || born.len() != pop.n
        {
            return Err(Error::bad_file(
                &np,
                "archive or population arrays of different lengths",
            ));
        }
        let cfg = &ctx.cfg.cfg;
        let archive = Archive::from_parts(
            cfg.ns.archive,
            members,
            novelty,
            generation.into_iter().map(|g| g as u64).collect(),
            st.threshold,
            st.stall,
        );
        let population = Population {
            trajectories: pop,
            novelty: pop_novelty,
            born: born.into_iter().map(|g| g as u64).collect(),
            members: None,
        };
        let search = Search::from_parts(
            env,
            &ev,
            &cfg.ns,
            Stream::RealNs.seed(cfg.seed),
            st.generation,
            st.evaluations,
            archive,
            population,
            &core.log.bd,
        )?;
        Ok(Self { search: Some(search) })
    }
}

impl Method for RealNs {
    fn step(
        &mut self,
        ctx: &Ctx,
        core: &mut Core,
        progress: &mut dyn RunProgress,
    ) -> Result<IterationMetrics> {
        let k = core.done;
        let c = &ctx.cfg.cfg;
        progress.phase(k, "real", 1);
        let t0 = Instant::now();
        let mut ev = EnvEvaluator::new(ctx.env);
        let g = match &mut self.search {
            None => {
                let (s, g) = Search::start(ctx.env, &mut ev, &c.ns, Stream::RealNs.seed(c.seed))?;
                self.search = Some(s);
                g
            }
            Some(s) => s.step(&mut ev, c.ns.lambda.min(core.left(ctx)))?,
        };
        let seconds = t0.elapsed().as_secs_f64();
        core.spend(&g.evaluated, k as i64);
        let archive_size = g.record.archive_size;
        Ok(model_free_metrics(
            k,
            core,
            archive_size,
            g.record.coverage,
            g.evaluated.n,
            seconds,
        ))
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let Some(s) = &self.search else {
            return Ok(());
        };
        let (a, p) = (s.archive(), s.population());
        let col = |v: &[f64]| Array::f64(&[v.len()], v.to_vec());
        let ints = |v: &[u64]| Array::i64(&[v.len()], v.iter().map(|&g| g as i64).collect());
        let mat = |t: &Trajectories, v: &[f64], w: usize| Array::f64(&[t.n, w], v.to_vec());
        let (at, pt) = (a.trajectories(), &p.trajectories);
        write_npz(
            dir.join("ns.npz"),
            &[
                ("archive_params", mat(at, &at.params, at.n_params)),
                ("archive_bd", mat(at, &at.bd, at.bd_dim)),
                ("archive_novelty", col(a.novelty())),
                ("archive_generation", ints(a.generation())),
                ("population_params", mat(pt, &pt.params, pt.n_params)),
                ("population_bd", mat(pt, &pt.bd, pt.bd_dim)),
                ("population_novelty", col(&p.novelty)),
                ("population_born", ints(&p.born)),
            ],
        )?;
        let st = NsState {
            generation: s.generation(),
            evaluations: s.evaluations(),
            threshold: a.threshold(),
            stall: a.stall(),
        };
        let sp = dir.join("ns.json");
        std::fs::write(&sp, to_json(&sp, &st)?).map_err(|e| Error::io(&sp, e))
    }

    fn write_outputs(&self, ctx: &Ctx, dir: &Path) -> Result<()> {
        let arrays = match &self.search {
            Some(s) => traj_arrays(s.archive().trajectories(), s.archive().generation()),
            None => {
                let p = crate::policy::Controller::new(ctx.env.obs_dim(), ctx.env.act_dim()).n_params();
                traj_arrays(&Trajectories::empty(ctx.env, 0, p), &[])
            }
        };
        write_npz(dir.join("archive.npz"), &arrays)
    }

    fn real_archive_bd(&self) -> &[f64] {
        self.search.as_ref().map_or(&[], |s| s.archive().bd())
    }

    fn init_name(&self, _: &Ctx) -> String {
        "none".into()
    }
}
