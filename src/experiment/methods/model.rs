//! `model`: model-based Novelty Search. Bootstrap (gather with the initializer, train), then per
//! iteration: NS on the model, the transfer rule picks who goes to the real system, their real
//! evaluations join the data, retrain for the next search.

use std::path::Path;
use std::time::Instant;

use super::records::{TrainingLog, TransferLog, jsonl, mean_disagreement, read_training};
use super::{read_traj, traj_arrays};
use crate::data::npz::write_npz;
use crate::data::{TestTrajectories, Transitions, read_transitions, transition_arrays};
use crate::env::Env;
use crate::eval::{ModelClosedLoop, prediction_errors};
use crate::experiment::config::CheckedRunConfig;
use crate::experiment::config::Search;
use crate::experiment::engine::{Core, Ctx, Method, RunProgress, to_json};
use crate::experiment::metrics::{HorizonSummary, IterationMetrics, bd_distances, quartiles, summaries};
use crate::experiment::test_set::TestSet;
use crate::experiment::transfer::{Candidates, TransferRule};
use crate::model::{EnsembleModel, ModelEvaluator, train};
use crate::ns::imagine::{ImagineConfig, imagine};
use crate::ns::traj::{append_rows, empty_like};
use crate::ns::{Aggregation, CoverageGrid, NsResult};
use crate::policy::{EnvEvaluator, Evaluator, Trajectories};
use crate::rng::Stream;
use crate::{Error, Result};

/// The model method's state.
pub struct ModelMethod {
    data: Transitions,
    model: EnsembleModel,
    /// Every real evaluation of a transferred individual, with the iteration that made it.
    real: Trajectories,
    real_iteration: Vec<u64>,
    model_archive: Option<Trajectories>,
    /// Epochs/loss/time of the model trained for the next search.
    pending_train: (usize, f64, f64),
    rule: Box<dyn TransferRule>,
    /// Each transferred individual: predicted and real descriptor, disagreement.
    transfers: TransferLog,
    /// Holdout loss per epoch of each training, by the iteration whose search used the model.
    training: Vec<TrainingLog>,
}

#[derive(serde::Serialize, serde::Deserialize)]
struct ModelState {
    pending_epochs: usize,
    #[serde(with = "crate::experiment::nullable")]
    pending_holdout_loss: f64,
    pending_seconds: f64,
    has_model_archive: bool,
}

/// Epochs, holdout loss and seconds of a training.
pub(crate) type TrainInfo = (usize, f64, f64);

/// Trains a model for iteration `k`'s search on `data`; returns it with (epochs, holdout loss,
/// seconds).
pub(crate) fn train_model(
    cfg: &CheckedRunConfig,
    env: &dyn Env,
    data: &Transitions,
    k: usize,
    warm: Option<&EnsembleModel>,
    progress: &mut dyn RunProgress,
) -> Result<(EnsembleModel, TrainInfo, Vec<f64>)> {
    let t0 = Instant::now();
    // The last attempt's curve (a retrained model restarts at epoch 1).
    let mut curve: Vec<f64> = vec![];
    let max_epochs = cfg.train.max_epochs.unwrap_or(0) as u64;
    progress.phase(k, "train", max_epochs);
    let seed = Stream::Train(k as u64).seed(cfg.cfg.seed);
    let model = train(data, env.name(), &cfg.train, seed, warm, &mut |e| {
        if e.epoch <= curve.len() {
            curve.clear();
        }
        curve.push(e.holdout_loss);
        progress.tick(&format!("epoch {} holdout {:.4}", e.epoch, e.holdout_loss))
    })?;
    let s = &model.summary;
    let info = (s.epochs, s.holdout_loss, t0.elapsed().as_secs_f64());
    Ok((model, info, curve))
}

/// The bootstrap: the initializer's episodes (counted as real evaluations, iteration −1), their
/// transitions and the first model trained on them, with (epochs, holdout loss, seconds). The
/// model method starts with it; a sweep's prediction-error cell is exactly this.
pub(crate) fn bootstrap(
    ctx: &Ctx,
    core: &mut Core,
    progress: &mut dyn RunProgress,
) -> Result<(Trajectories, Transitions, EnsembleModel, TrainInfo, Vec<f64>)> {
    let c = &ctx.cfg.cfg;
    let init = c.init.method.build()?;
    let tr = init.gather(ctx.env, c.init.episodes, Stream::Gather.seed(c.seed))?;
    core.spend(&tr, -1);
    progress.gathered(&tr);
    let mut data = Transitions::new(ctx.env.obs_dim(), ctx.env.act_dim());
    data.extend_with(&tr, c.loop_.end_drop());
    let (model, info, curve) = train_model(ctx.cfg, ctx.env, &data, 0, None, progress)?;
    Ok((tr, data, model, info, curve))
}

/// Descriptor-error quartiles and prediction errors of `model` on the test set in iteration `k`.
fn test_metrics(
    cfg: &CheckedRunConfig,
    env: &dyn Env,
    model: &EnsembleModel,
    test: &TestSet,
    k: usize,
) -> Result<((f64, f64, f64), Vec<HorizonSummary>)> {
    let c = &cfg.cfg;
    let k = k as u64;
    let mut ev = ModelEvaluator::new(
        model,
        env,
        c.loop_.propagation,
        false,
        Stream::Test(k).seed(c.seed),
    )?
    .with_termination(c.loop_.model_termination)
    .with_projection(c.loop_.model_projection);
    let pred = ev.evaluate(&test.traj.params)?.trajectories;
    let err = bd_distances(&pred.bd, &test.bd, env.bd_dim());
    let cl = ModelClosedLoop::new(model, c.loop_.propagation, Stream::TestLoop(k).seed(c.seed));
    let pe = summaries(&prediction_errors(&cl, &test.traj, &c.eval.horizons)?.horizons);
    Ok((quartiles(&err), pe))
}

/// An `imagine` search on the model from every real controller evaluated so far (episodes that
/// were no controller are left out): its candidates as trajectories holding parameters and
/// predicted descriptors only, and the novelty each had when it joined.
fn imagined(ctx: &Ctx, core: &Core, ev: &mut ModelEvaluator, k: usize) -> Result<(Trajectories, Vec<f64>)> {
    let (c, env) = (&ctx.cfg.cfg, ctx.env);
    let p = crate::policy::Controller::new(env.obs_dim(), env.act_dim()).n_params();
    let d = env.bd_dim();
    let (mut rp, mut rb) = (vec![], vec![]);
    for (g, b) in core.log.params.chunks_exact(p).zip(core.log.bd.chunks_exact(d)) {
        if g.iter().all(|x| x.is_finite()) {
            rp.extend_from_slice(g);
            rb.extend_from_slice(b);
        }
    }
    let icfg = ImagineConfig {
        mu: c.ns.mu,
        lambda: c.ns.lambda,
        generations: c.ns.generations,
        add: c.loop_.imagine_add,
        k: c.ns.k,
        mutation: c.ns.mutation,
        anchor: c.loop_.anchor,
    };
    let im = imagine(ev, p, d, &rp, &rb, &icfg, Stream::Search(k as u64).seed(c.seed))?;
    let n = im.novelty.len();
    let mut tr = Trajectories::empty(env, n, p);
    tr.params = im.params;
    tr.bd = im.bd;
    Ok((tr, im.novelty))
}

impl ModelMethod {
    /// The bootstrap: the initializer's data and the first model.
    pub fn start(ctx: &Ctx, core: &mut Core, progress: &mut dyn RunProgress) -> Result<Self> {
        let (_, data, model, info, curve) = bootstrap(ctx, core, progress)?;
        let p = crate::policy::Controller::new(ctx.env.obs_dim(), ctx.env.act_dim()).n_params();
        Ok(Self {
            data,
            model,
            real: Trajectories::empty(ctx.env, 0, p),
            real_iteration: vec![],
            model_archive: None,
            pending_train: info,
            rule: ctx.cfg.cfg.loop_.transfer.rule(ctx.cfg, ctx.env.bd_bounds()),
            transfers: TransferLog::default(),
            training: vec![TrainingLog {
                iteration: 0,
                holdout_loss: curve,
            }],
        })
    }

    /// The state saved in checkpoint folder `dir`.
    pub fn load(ctx: &Ctx, dir: &Path) -> Result<Self> {
        let sp = dir.join("model.json");
        let text = std::fs::read_to_string(&sp).map_err(|e| Error::io(&sp, e))?;
        let ms: ModelState = serde_json::from_str(&text).map_err(|e| Error::json(&sp, e))?;
        let (real, real_iteration) = read_traj(&dir.join("real.npz"), ctx.env)?;
        let model_archive = if ms.has_model_archive {
            Some(read_traj(&dir.join("model_archive.npz"), ctx.env)?.0)
        } else {
            None
        };
        Ok(Self {
            data: read_transitions(dir.join("data.npz"))?,
            model: EnsembleModel::load(dir.join("model.mbns"))?,
            real,
            real_iteration,
            model_archive,
            pending_train: (ms.pending_epochs, ms.pending_holdout_loss, ms.pending_seconds),
            rule: ctx.cfg.cfg.loop_.transfer.rule(ctx.cfg, ctx.env.bd_bounds()),
            transfers: TransferLog::read(&dir.join("transfers.npz"), ctx.env.bd_dim())?,
            training: read_training(&dir.join("training.jsonl"))?,
        })
    }

    /// The model the next search runs on.
    pub fn model(&self) -> &EnsembleModel {
        &self.model
    }
}

impl Method for ModelMethod {
    fn step(
        &mut self,
        ctx: &Ctx,
        core: &mut Core,
        progress: &mut dyn RunProgress,
    ) -> Result<IterationMetrics> {
        let (cfg, env) = (ctx.cfg, ctx.env);
        let c = &cfg.cfg;
        let k = core.done;
        // Search on the model.
        let t0 = Instant::now();
        progress.phase(k, "search", c.ns.generations as u64 + 1);
        let mut ev = ModelEvaluator::new(
            &self.model,
            env,
            c.loop_.propagation,
            c.ns.novelty_aggregation != Aggregation::MeanPrediction,
            Stream::ModelEval(k as u64).seed(c.seed),
        )?
        .with_termination(c.loop_.model_termination)
        .with_projection(c.loop_.model_projection);
        let (archive, novelty) = match c.loop_.search {
            Search::Ns => {
                let res: NsResult = crate::ns::run(
                    env,
                    &mut ev,
                    &c.ns,
                    Stream::Search(k as u64).seed(c.seed),
                    &mut |r| progress.tick(&format!("gen {} archive {}", r.generation, r.archive_size)),
                )?;
                let nov = res.archive.novelty()[..res.archive.len()].to_vec();
                (res.archive.trajectories().clone(), nov)
            }
            Search::Imagine => imagined(ctx, core, &mut ev, k)?,
        };
        let search_seconds = t0.elapsed().as_secs_f64();
        let archive = &archive;

        // The same model on the fixed test set.
        let t2 = Instant::now();
        let ((tq1, tmed, tq3), test_pe) = match ctx.test {
            Some(t) => test_metrics(cfg, env, &self.model, t, k)?,
            None => ((f64::NAN, f64::NAN, f64::NAN), vec![]),
        };
        let test_seconds = t2.elapsed().as_secs_f64();

        // Choose who goes to the real environment.
        let cand = Candidates {
            bd: &archive.bd,
            bd_dim: env.bd_dim(),
            novelty: &novelty,
        };
        let rows = self.rule.select(&cand, &core.log.bd, core.left(ctx));
        let mut chosen = empty_like(archive);
        append_rows(&mut chosen, archive, &rows);

        // Evaluate for real.
        let t1 = Instant::now();
        progress.phase(k, "real", 1);
        let real = EnvEvaluator::new(env).evaluate(&chosen.params)?.trajectories;
        let real_eval_seconds = t1.elapsed().as_secs_f64();

        // Metrics of this iteration, against the real archive before it grows.
        let d = env.bd_dim();
        let grid_cells = cfg.ns.cells().max(1);
        let bd_err = bd_distances(&chosen.bd, &real.bd, d);
        let (q1, med, q3) = quartiles(&bd_err);
        let grid = CoverageGrid::new(env.bd_bounds(), grid_cells);
        let held: std::collections::HashSet<usize> = self
            .real
            .bd
            .chunks_exact(d)
            .filter_map(|b| grid.cell(b))
            .collect();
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
        let cl = ModelClosedLoop::new(
            &self.model,
            c.loop_.propagation,
            Stream::ModelLoop(k as u64).seed(c.seed),
        );
        let pe = if real.n > 0 {
            summaries(&prediction_errors(&cl, &test, &c.eval.horizons)?.horizons)
        } else {
            vec![]
        };
        let (disagreement, each) = mean_disagreement(&self.model, &chosen);
        let tl = &mut self.transfers;
        tl.iteration.extend(std::iter::repeat_n(k as i64, real.n));
        tl.predicted_bd.extend_from_slice(&chosen.bd[..real.n * d]);
        tl.bd.extend_from_slice(&real.bd);
        tl.disagreement.extend_from_slice(&each[..real.n]);

        core.spend(&real, k as i64);
        let all: Vec<usize> = (0..real.n).collect();
        append_rows(&mut self.real, &real, &all);
        self.real_iteration.extend(std::iter::repeat_n(k as u64, real.n));
        self.data.extend_with(&real, c.loop_.end_drop());
        let mut cov = CoverageGrid::new(env.bd_bounds(), grid_cells);
        cov.insert(&self.real.bd);
        let mut mcov = CoverageGrid::new(env.bd_bounds(), grid_cells);
        mcov.insert(&archive.bd);
        let (train_epochs, train_holdout_loss, train_seconds) = self.pending_train;
        let m = IterationMetrics {
            iteration: k,
            real_evaluations: core.real_evaluations,
            real_archive_size: self.real.n,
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
            transitions: self.data.len(),
            train_epochs,
            train_holdout_loss,
            train_seconds,
            search_seconds,
            real_eval_seconds,
            test_seconds,
            real_coverage: f64::NAN,
        };
        self.model_archive = Some(archive.clone());

        // Retrain for the next search, if there is one.
        self.pending_train = (0, f64::NAN, 0.0);
        let next = k + 1;
        if ctx.continues(next, core.real_evaluations) && next.is_multiple_of(c.loop_.retrain_every) {
            let warm = if c.loop_.warm_start {
                Some(&self.model)
            } else {
                None
            };
            let (model, info, curve) = train_model(cfg, env, &self.data, next, warm, progress)?;
            self.model = model;
            self.pending_train = info;
            self.training.push(TrainingLog {
                iteration: next,
                holdout_loss: curve,
            });
        }
        Ok(m)
    }

    fn save(&self, t: &Path) -> Result<()> {
        write_npz(t.join("data.npz"), &transition_arrays(&self.data))?;
        self.model.save(t.join("model.mbns"))?;
        write_npz(t.join("real.npz"), &traj_arrays(&self.real, &self.real_iteration))?;
        if let Some(ma) = &self.model_archive {
            write_npz(t.join("model_archive.npz"), &traj_arrays(ma, &vec![0; ma.n]))?;
        }
        let ms = ModelState {
            pending_epochs: self.pending_train.0,
            pending_holdout_loss: self.pending_train.1,
            pending_seconds: self.pending_train.2,
            has_model_archive: self.model_archive.is_some(),
        };
        write_npz(t.join("transfers.npz"), &self.transfers.arrays(self.real.bd_dim))?;
        let tp = t.join("training.jsonl");
        std::fs::write(&tp, jsonl(&self.training)).map_err(|e| Error::io(&tp, e))?;
        let sp = t.join("model.json");
        std::fs::write(&sp, to_json(&sp, &ms)?).map_err(|e| Error::io(&sp, e))
    }

    fn write_outputs(&self, _: &Ctx, d: &Path) -> Result<()> {
        write_npz(
            d.join("archive.npz"),
            &traj_arrays(&self.real, &self.real_iteration),
        )?;
        if let Some(ma) = &self.model_archive {
            write_npz(d.join("model_archive.npz"), &traj_arrays(ma, &vec![0; ma.n]))?;
        }
        write_npz(d.join("data.npz"), &transition_arrays(&self.data))?;
        write_npz(d.join("transfers.npz"), &self.transfers.arrays(self.real.bd_dim))?;
        let training = jsonl(&self.training);
        crate::data::npz::write_atomic(&d.join("training.jsonl"), |w| {
            std::io::Write::write_all(w, training.as_bytes())
        })?;
        self.model.save(d.join("model.mbns"))
    }

    fn real_archive_bd(&self) -> &[f64] {
        &self.real.bd
    }

    fn init_name(&self, ctx: &Ctx) -> String {
        ctx.cfg.cfg.init.method.name().to_string()
    }
}
