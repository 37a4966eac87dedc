//! `train`, `eval`, `ns` and `run`: the study's pipeline from the command line.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use indicatif::ProgressBar;

use super::{parse_opts, progress};
use crate::data::{self, TestTrajectories};
use crate::eval::{ModelClosedLoop, prediction_errors};
use crate::experiment::{self, RunConfig, RunProgress};
use crate::model::{EnsembleModel, Propagation, TrainConfig};
use crate::{env, ns};

#[derive(clap::Args, Debug)]
pub struct TrainArgs {
    /// Transitions (.npz from `mbns gather`: obs, act, next_obs).
    #[arg(long)]
    data: PathBuf,
    /// Output model file.
    #[arg(long)]
    out: PathBuf,
    /// Seed (weights, bootstrap batches, holdout split).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Environment the data comes from; default: the data file's `env`.
    #[arg(long)]
    env: Option<String>,
    /// Training option `key=value` (repeatable), e.g. `members=4`, `hidden=[200,200]`, `max_epochs=50`.
    #[arg(long = "opt", value_name = "KEY=VALUE")]
    opts: Vec<String>,
}

pub fn train(a: TrainArgs, quiet: bool) -> Result<()> {
    super::check_out_file(&a.out)?;
    let d = data::read_transitions(&a.data)?;
    let env_name = match a.env {
        Some(e) => e,
        None => data::npz::Npz::read(&a.data)?
            .string("env")
            .with_context(|| format!("{}: no 'env' array; pass --env", a.data.display()))?,
    };
    let env = env::make(&env_name)?;
    if (d.obs_dim, d.act_dim) != (env.obs_dim(), env.act_dim()) {
        bail!(
            "{}: transitions have {} obs / {} act dimensions, {} has {} / {}",
            a.data.display(),
            d.obs_dim,
            d.act_dim,
            env_name,
            env.obs_dim(),
            env.act_dim()
        );
    }
    let cfg: TrainConfig = parse_opts("model", &a.opts)?;
    let cfg = cfg.check()?;
    super::note_bf16_path(cfg.precision == crate::model::Precision::Bf16, quiet);
    let bar = progress::spinner(quiet, "training");
    let model = crate::model::train(&d, env.name(), &cfg, a.seed, None, &mut |e| {
        bar.set_message(format!(
            "epoch {} · {} steps · train loss {:.4} · holdout loss {:.4}",
            e.epoch, e.steps, e.train_loss, e.holdout_loss
        ))
    })?;
    bar.finish_and_clear();
    model.save(&a.out)?;
    if !quiet {
        let s = &model.summary;
        eprintln!(
            "{} transitions ({} train / {} holdout), {} epochs, {} steps, holdout loss {:.4}, on {} → {}",
            s.n_transitions,
            s.n_train,
            s.n_holdout,
            s.epochs,
            s.steps,
            s.holdout_loss,
            s.kernel,
            a.out.display()
        );
    }
    Ok(())
}

#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    /// Model file from `mbns train`.
    #[arg(long)]
    model: PathBuf,
    /// Test trajectories: `params` plus `states` (rollout layout) or `examples` (the study's).
    #[arg(long)]
    trajectories: PathBuf,
    /// n-step horizons (the full horizon is always added).
    #[arg(long, value_delimiter = ',', default_value = "1,20")]
    horizons: Vec<usize>,
    /// How the ensemble predicts: mean, ts1, tsinf, sample.
    #[arg(long, default_value = "mean")]
    propagation: String,
    /// Seed for the stochastic propagation modes.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
    /// Also write per-dimension errors and the error along the trajectory to this .npz.
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn eval(a: EvalArgs) -> Result<()> {
    if let Some(out) = &a.out {
        super::check_out_file(out)?;
    }
    let model = EnsembleModel::load(&a.model)?;
    let test = TestTrajectories::read(&a.trajectories)?;
    let f = data::npz::Npz::read(&a.trajectories)?;
    if let Ok(e) = f.string("env")
        && e != model.env
    {
        bail!(
            "{}: trajectories of '{e}', but the model was trained for '{}'",
            a.trajectories.display(),
            model.env
        );
    }
    if test.obs_dim != model.obs_dim {
        bail!(
            "{}: states have {} dimensions, the model ({}) predicts {}",
            a.trajectories.display(),
            test.obs_dim,
            model.env,
            model.obs_dim
        );
    }
    let mode: Propagation = a.propagation.parse()?;
    if a.horizons.contains(&0) {
        bail!("--horizons: each horizon must be at least 1");
    }
    let longest = test.steps.iter().copied().max().unwrap_or(0);
    if let Some(h) = a.horizons.iter().find(|&&h| h > longest) {
        bail!("--horizons: {h} is longer than the longest test trajectory ({longest} steps)");
    }
    let cl = ModelClosedLoop::new(&model, mode, a.seed);
    let e = prediction_errors(&cl, &test, &a.horizons)?;
    if a.json {
        println!("{}", e.to_json());
    } else {
        println!(
            "{} trajectories, model {} ({}), propagation {}",
            e.trajectories,
            a.model.display(),
            model.env,
            a.propagation
        );
        println!(
            "{:>8} {:>12} {:>12} {:>12} {:>10}",
            "horizon", "mean", "std", "median", "count"
        );
        for h in &e.horizons {
            println!(
                "{:>8} {:>12.6} {:>12.6} {:>12.6} {:>10}",
                h.horizon, h.stats.mean, h.stats.std, h.stats.median, h.stats.count
            );
        }
    }
    if let Some(out) = &a.out {
        use data::npz::Array;
        let mut arrays = vec![];
        let names: Vec<String> = e
            .horizons
            .iter()
            .map(|h| format!("per_dim_{}", h.horizon))
            .collect();
        for (h, name) in e.horizons.iter().zip(&names) {
            arrays.push((name.as_str(), Array::f64(&[h.per_dim.len()], h.per_dim.clone())));
        }
        arrays.push(("along", Array::f64(&[e.along.len()], e.along.clone())));
        arrays.push((
            "full_per_trajectory",
            Array::f64(&[e.trajectories], e.full_per_trajectory.clone()),
        ));
        data::npz::write_npz(out, &arrays)?;
    }
    Ok(())
}

#[derive(clap::Args, Debug)]
pub struct NsArgs {
    /// Environment name.
    #[arg(long)]
    env: String,
    /// Search on this learned model instead of the real environment.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Generations (default 100).
    #[arg(long)]
    generations: Option<usize>,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// NS option `key=value` (repeatable), e.g. `mu=100`, `lambda=200`, `k=15`.
    #[arg(long = "opt", value_name = "KEY=VALUE")]
    opts: Vec<String>,
    /// How the model predicts (with --model): mean, ts1, tsinf, sample.
    #[arg(long, default_value = "mean")]
    propagation: String,
    /// With --model: stop predicted rollouts where the real system would (illegal arm move, catch).
    #[arg(long)]
    model_termination: bool,
    /// With --model: keep each predicted observation consistent (the arm's end effector recomputed
    /// from the predicted joint angles).
    #[arg(long)]
    model_projection: bool,
    /// Output folder: archive.npz, population.npz, log.csv, config.toml.
    #[arg(long)]
    out: PathBuf,
}

pub fn ns(a: NsArgs, quiet: bool) -> Result<()> {
    super::check_out_dir(&a.out)?;
    if a.model.is_none() && (a.model_termination || a.model_projection || a.propagation != "mean") {
        bail!("--model-termination, --model-projection and --propagation need --model");
    }
    let env = env::make(&a.env)?;
    let mut cfg: ns::NsConfig = parse_opts("ns", &a.opts)?;
    if let Some(g) = a.generations {
        cfg.generations = g;
    }
    let checked = cfg.check(env.bd_dim())?;
    let mode: Propagation = a.propagation.parse()?;
    let model = a.model.as_ref().map(EnsembleModel::load).transpose()?;
    let bar = progress::bar(quiet, cfg.generations as u64 + 1, "novelty search");
    let mut tick = |r: &ns::GenerationRecord| {
        bar.set_position(r.generation as u64 + 1);
        bar.set_message(format!("archive {} · coverage {:.3}", r.archive_size, r.coverage));
    };
    let res = match &model {
        Some(m) => {
            let path = a
                .model
                .as_ref()
                .map(|p| p.display().to_string())
                .unwrap_or_default();
            let mut ev = crate::model::ModelEvaluator::new(
                m,
                env.as_ref(),
                mode,
                checked.novelty_aggregation != ns::Aggregation::MeanPrediction,
                a.seed,
            )
            .with_context(|| path)?
            .with_termination(a.model_termination)
            .with_projection(a.model_projection);
            ns::run(env.as_ref(), &mut ev, &cfg, a.seed, &mut tick)?
        }
        None => {
            let mut ev = ns::EnvEvaluator::new(env.as_ref());
            ns::run(env.as_ref(), &mut ev, &cfg, a.seed, &mut tick)?
        }
    };
    bar.finish_and_clear();
    let existed = a.out.exists();
    if let Err(e) = ns::write_outputs(&a.out, &res) {
        // Nothing half-written: a folder this command made goes with its partial contents.
        if !existed {
            let _ = std::fs::remove_dir_all(&a.out);
        }
        return Err(e.into());
    }
    if !quiet {
        let last = res.records.last();
        eprintln!(
            "{} generations, archive {}, coverage {:.3}, {:.1} s → {}",
            cfg.generations,
            res.archive.len(),
            last.map_or(0.0, |r| r.coverage),
            res.seconds,
            a.out.display()
        );
    }
    Ok(())
}

#[derive(clap::Args, Debug)]
pub struct RunArgs {
    /// The run configuration (TOML). See `--print-config`.
    config: Option<PathBuf>,
    /// Output folder (default: runs/<config name>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the run in this folder from its last finished iteration.
    #[arg(long, value_name = "DIR")]
    resume: Option<PathBuf>,
    /// Print the full configuration (defaults, or CONFIG resolved) with comments, and exit.
    #[arg(long)]
    print_config: bool,
    /// Override a configuration key (repeatable): `--set seed=7 --set 'model.hidden=[200,200]'
    /// --set loop.method=real-ns`. Values are TOML; a bare word is a string.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
}

struct Bars {
    bar: ProgressBar,
    quiet: bool,
}

impl RunProgress for Bars {
    fn phase(&mut self, iteration: usize, phase: &str, len: u64) {
        self.bar.finish_and_clear();
        self.bar = if len > 1 {
            progress::bar(self.quiet, len, &format!("iter {iteration} {phase}"))
        } else {
            progress::spinner(self.quiet, &format!("iter {iteration} {phase}"))
        };
    }
    fn tick(&mut self, msg: &str) {
        self.bar.inc(1);
        self.bar.set_message(msg.to_string());
    }
    fn iteration(&mut self, m: &experiment::IterationMetrics) {
        self.bar.finish_and_clear();
        if !self.quiet {
            let test = if m.test_bd_error_median.is_finite() {
                format!(", on the test set {:.4}", m.test_bd_error_median)
            } else {
                String::new()
            };
            eprintln!(
                "iteration {}: {} real evaluations, real archive {} (coverage {:.3}), descriptor error median {:.4}{test}",
                m.iteration,
                m.real_evaluations,
                m.real_archive_size,
                m.real_archive_coverage,
                m.bd_error_median
            );
        }
    }
}

pub fn run(a: RunArgs, quiet: bool) -> Result<()> {
    let (cfg, dir, resume) = match (&a.resume, &a.config) {
        (Some(_), _) if !a.set.is_empty() => {
            bail!("--set with --resume: a resumed run keeps the configuration it started with")
        }
        (Some(dir), None) => {
            let cfg = RunConfig::from_run_folder(dir)?;
            (cfg, dir.clone(), true)
        }
        (Some(_), Some(_)) => bail!("give either CONFIG or --resume DIR, not both"),
        (None, Some(path)) => {
            let cfg = RunConfig::from_file_with(path, &a.set)?;
            let dir = a
                .out
                .clone()
                .unwrap_or_else(|| experiment::config::default_out_dir(path));
            (cfg, dir, false)
        }
        (None, None) if a.print_config => (RunConfig::default(), PathBuf::new(), false),
        (None, None) => bail!("missing CONFIG (or --resume DIR); see `mbns run --help`"),
    };
    if a.print_config {
        print!("{}", experiment::config::annotated(&cfg));
        return Ok(());
    }
    // Everything is checked before anything is written.
    let checked = cfg.check()?;
    super::note_bf16_path(cfg.model.precision == crate::model::Precision::Bf16, quiet);
    if !resume && cfg == RunConfig::default() {
        eprintln!(
            "note: {} sets nothing: running the study's default configuration (mbns run --print-config shows it)",
            a.config.as_deref().unwrap_or(Path::new("CONFIG")).display()
        );
    }
    let t0 = std::time::Instant::now();
    let mut bars = Bars {
        bar: ProgressBar::hidden(),
        quiet,
    };
    // One writer per folder; the lock is held until this function returns.
    let existed = dir.exists();
    let lock = super::lock::lock_run_dir(&dir)?;
    let summary = match experiment::run(&checked, &dir, resume, &mut bars) {
        Ok(s) => s,
        Err(e) => {
            // A failed fresh run removes the folder it made, unless an iteration finished: its
            // checkpoint is what `--resume` needs.
            let finished = std::fs::read_dir(dir.join("checkpoints"))
                .map(|r| {
                    r.flatten()
                        .any(|e| !e.file_name().to_string_lossy().starts_with('.'))
                })
                .unwrap_or(false);
            if !existed && !finished {
                drop(lock);
                let _ = std::fs::remove_dir_all(&dir);
            }
            return Err(e.into());
        }
    };
    bars.bar.finish_and_clear();
    if !quiet {
        eprintln!(
            "\ndone in {:.1} s: {} ({}), seed {}",
            t0.elapsed().as_secs_f64(),
            summary.env,
            summary.init,
            summary.seed
        );
        eprintln!(
            "  real evaluations {} · real archive {} · coverage {:.3} · descriptor error median {:.4}",
            summary.real_evaluations,
            summary.real_archive_size,
            summary.real_archive_coverage,
            summary.final_bd_error_median
        );
        for h in &summary.final_prediction_errors {
            eprintln!(
                "  prediction error {:>4}: mean {:.5} ± {:.5} (median {:.5})",
                h.horizon, h.mean, h.std, h.median
            );
        }
        if summary.final_test_bd_error_median.is_finite() {
            eprintln!(
                "  fixed test set: descriptor error median {:.4}",
                summary.final_test_bd_error_median
            );
            for h in &summary.final_test_prediction_errors {
                eprintln!(
                    "  test prediction error {:>4}: mean {:.5} ± {:.5} (median {:.5})",
                    h.horizon, h.mean, h.std, h.median
                );
            }
        }
        let d = dir.display();
        eprintln!("  {d}/config.toml       resolved configuration");
        eprintln!("  {d}/metrics.jsonl     one line per iteration");
        eprintln!("  {d}/summary.json      headline figures");
        eprintln!("  {d}/archive.npz       real archive (rollout layout)");
        eprintln!("  {d}/model_archive.npz last search on the model (predicted trajectories)");
        eprintln!("  {d}/data.npz          all real transitions");
        eprintln!("  {d}/model.mbns        the last model");
    }
    Ok(())
}
