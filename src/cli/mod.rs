//! The command-line interface: a thin clap layer over the library.
//!
//! Every error is reported as one line on stderr, and the process exits with code 2 for anything
//! caused by the user's input (files, names, values) — which is every error the library returns.

mod bench;
mod lock;
mod pipeline;
mod plot;
mod progress;
mod ratio;
mod sweep;

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};

use crate::{data, env, policy};

/// Model-based Novelty Search.
#[derive(Parser, Debug)]
#[command(name = "mbns", version, about, propagate_version = true)]
struct Cli {
    /// Hide progress bars.
    #[arg(long, short, global = true)]
    quiet: bool,
    /// Memory the command may use (bytes, or K/M/G/T, KiB/MiB/GiB/TiB): sizes implying more are
    /// refused before allocating. Default: `MBNS_MAX_MEMORY`, else the lower of the cgroup limit
    /// and MemAvailable.
    #[arg(long, global = true, value_name = "SIZE")]
    max_memory: Option<String>,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// List the environments with their dimensions, horizon and descriptor bounds.
    Envs,
    /// Run controllers on a real environment and record their trajectories.
    Rollout(RolloutArgs),
    /// Gather transitions on a real environment with an initializer (random actions, policies, ...).
    Gather(GatherArgs),
    /// Train the probabilistic ensemble on gathered transitions.
    Train(pipeline::TrainArgs),
    /// The study's prediction errors of a model on test trajectories.
    Eval(pipeline::EvalArgs),
    /// Novelty Search on the real environment or on a learned model.
    Ns(pipeline::NsArgs),
    /// The full model-based NS loop from a TOML configuration, with checkpoints and resume.
    Run(pipeline::RunArgs),
    /// A grid of seeded runs comparing initializers (envs × inits × budgets × repetitions × keys).
    Sweep(sweep::SweepArgs),
    /// Merge a sweep's cells into results.csv, report.md (the study's tables) and PNG plots.
    Report(sweep::ReportArgs),
    /// PNG figures of a run or NS folder: coverage, descriptor map, imagination gap, learning, behaviours.
    Plot(plot::PlotArgs),
    /// Measure speed; prints a table, or one JSON object per line with --json.
    Bench(bench::BenchArgs),
    /// Real evaluations saved: each run's real coverage against baseline runs of its seed.
    Ratio(ratio::RatioArgs),
}

#[derive(clap::Args, Debug)]
struct RolloutArgs {
    /// Environment name (see `mbns envs`); `redundant_arm:N` for N joints.
    #[arg(long)]
    env: String,
    /// Controller parameters: an (N, P) float .npy, or an .npz with a `params` array.
    #[arg(long)]
    params: PathBuf,
    /// Output .npz: states, actions, lengths, params, bd.
    #[arg(long)]
    out: PathBuf,
}

#[derive(clap::Args, Debug)]
struct GatherArgs {
    /// Environment name (see `mbns envs`).
    #[arg(long)]
    env: String,
    /// Initializer: random-actions, random-policies, rarph, brownian, colored-noise, levy.
    #[arg(long)]
    init: String,
    /// Number of episodes (the budget).
    #[arg(long)]
    episodes: usize,
    /// Seed; the same seed gives the same file.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Initializer option `key=value` (repeatable), e.g. `repeat=5`, `rarph_fraction=0.5`, `beta=1`.
    #[arg(long = "opt", value_name = "KEY=VALUE")]
    opts: Vec<String>,
    /// Output .npz: obs, act, next_obs, episode, lengths, method, seed.
    #[arg(long)]
    out: PathBuf,
}

/// Parses `key=value` options into a serde struct through TOML, so types and unknown keys are
/// checked with errors that name the key.
pub(crate) fn parse_opts<T: serde::de::DeserializeOwned>(section: &str, opts: &[String]) -> Result<T> {
    let mut doc = String::new();
    for o in opts {
        let Some((k, v)) = o.split_once('=') else {
            bail!("--opt '{o}': expected KEY=VALUE");
        };
        let v = v.trim();
        // Bare words are strings; numbers, booleans and arrays pass through.
        let v = if v.parse::<f64>().is_ok()
            || v == "true"
            || v == "false"
            || v.starts_with('[')
            || v.starts_with('"')
        {
            v.to_string()
        } else {
            format!("{v:?}")
        };
        doc.push_str(&format!("{} = {v}\n", k.trim()));
    }
    toml::from_str(&doc).map_err(|e| {
        let keys: Vec<&str> = doc
            .lines()
            .filter_map(|l| l.split_once(" = ").map(|(k, _)| k))
            .collect();
        // An unknown field is named by the message (its span covers the whole table): the
        // option whose last component it is.
        let unknown = e
            .message()
            .strip_prefix("unknown field `")
            .and_then(|r| r.split('`').next())
            .and_then(|f| keys.iter().find(|k| **k == f || k.ends_with(&format!(".{f}"))));
        // Otherwise the key on the line the error points at (lines counted by newlines before
        // the span, so a span at a line's start is that line).
        let key = unknown.copied().or_else(|| {
            e.span()
                .map(|sp| doc[..sp.start.min(doc.len())].matches('\n').count())
                .and_then(|line| doc.lines().nth(line))
                .and_then(|l| l.split_once(" = "))
                .map(|(k, _)| k)
        });
        let key = key.map_or_else(|| format!("{section} option: "), |k| format!("{section}.{k}: "));
        anyhow::anyhow!("{key}{}", e.message().trim())
    })
}

/// A one-line note on stderr when bf16 was asked for and this CPU has no AMX: bf16 then runs
/// widened to f32 (`bf16_portable`), slower than f32 and with sums in another order than
/// `bf16_amx`'s, so its numbers are not those of an AMX machine.
pub(crate) fn note_bf16_path(bf16: bool, quiet: bool) {
    use crate::model::kernels::bf16::Bf16Path;
    if bf16 && !quiet && Bf16Path::detect() == Bf16Path::Portable {
        eprintln!(
            "note: model.precision = \"bf16\" runs on bf16_portable here (no AMX): slower than f32 on this CPU, and its numbers differ from bf16_amx's"
        );
    }
}

/// Checks, before any work, that an output file can be written: an existing path must be a
/// regular file (never a device, FIFO or socket, which the rename would replace) and its folder
/// must exist.
pub(crate) fn check_out_file(p: &std::path::Path) -> Result<()> {
    data::npz::check_output(p)?;
    let dir = match p.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => std::path::Path::new("."),
    };
    if !dir.is_dir() {
        bail!("{}: the folder {} does not exist", p.display(), dir.display());
    }
    Ok(())
}

/// Checks, before any work, that an output folder can be made: an existing path must be a folder.
pub(crate) fn check_out_dir(p: &std::path::Path) -> Result<()> {
    if p.exists() && !p.is_dir() {
        bail!("{}: exists and is not a folder", p.display());
    }
    Ok(())
}

/// Parses the command line, runs it, and returns the exit code.
pub fn main() -> i32 {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) if e.use_stderr() => {
            eprintln!("{}", clap_one_line(&e.render().to_string()));
            return 2;
        }
        Err(e) => {
            // --help and --version.
            let _ = e.print();
            return 0;
        }
    };
    match run(cli) {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("error: {}", error_line(&e));
            2
        }
    }
}

/// clap's error as one line: its message and tips joined, usage dropped, a `--help` hint added.
fn clap_one_line(text: &str) -> String {
    let parts: Vec<&str> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with("Usage:") && !l.starts_with("For more information"))
        .collect();
    format!("{} (see --help)", parts.join(" "))
}

/// An error and its causes on one line, skipping a cause already in the text before it (the
/// library's I/O errors include their OS message, which is also their source).
fn error_line(e: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in e.chain() {
        let c = cause.to_string();
        if line.contains(&c) {
            continue;
        }
        if !line.is_empty() {
            line.push_str(": ");
        }
        line.push_str(&c);
    }
    line.lines().map(str::trim).collect::<Vec<_>>().join(" ")
}

fn run(cli: Cli) -> Result<()> {
    if let Some(m) = &cli.max_memory {
        // The flag wins over MBNS_MAX_MEMORY (read only when nothing overrides it).
        crate::limits::set_max_memory(crate::limits::parse_size(m)?);
    }
    match cli.cmd {
        Cmd::Envs => envs(),
        Cmd::Rollout(a) => rollout(a, cli.quiet),
        Cmd::Gather(a) => gather(a, cli.quiet),
        Cmd::Train(a) => pipeline::train(a, cli.quiet),
        Cmd::Eval(a) => pipeline::eval(a),
        Cmd::Ns(a) => pipeline::ns(a, cli.quiet),
        Cmd::Run(a) => pipeline::run(a, cli.quiet),
        Cmd::Sweep(a) => sweep::sweep(a, cli.quiet),
        Cmd::Report(a) => sweep::report(a, cli.quiet),
        Cmd::Plot(a) => plot::plot(a, cli.quiet),
        Cmd::Bench(a) => bench::run(a),
        Cmd::Ratio(a) => ratio::ratio(a),
    }
}

fn envs() -> Result<()> {
    println!(
        "{:<24} {:>4} {:>4} {:>7} {:>7}  {:<22} description",
        "name", "obs", "act", "horizon", "params", "descriptor bounds"
    );
    for entry in env::REGISTRY {
        let e = (entry.make)();
        let ctrl = policy::Controller::new(e.obs_dim(), e.act_dim());
        let bounds: Vec<String> = e
            .bd_bounds()
            .iter()
            .map(|b| format!("[{}, {}]", b[0], b[1]))
            .collect();
        let bounds = if bounds.iter().all(|b| *b == bounds[0]) {
            format!("{}^{}", bounds[0], bounds.len())
        } else {
            bounds.join(" x ")
        };
        println!(
            "{:<24} {:>4} {:>4} {:>7} {:>7}  {:<22} {}",
            entry.name,
            e.obs_dim(),
            e.act_dim(),
            e.horizon(),
            ctrl.n_params(),
            bounds,
            entry.about
        );
    }
    Ok(())
}

fn rollout(a: RolloutArgs, quiet: bool) -> Result<()> {
    check_out_file(&a.out)?;
    let env = env::make(&a.env)?;
    let (n, p, params) = data::npz::read_params(&a.params)?;
    let ctrl = policy::Controller::new(env.obs_dim(), env.act_dim());
    if p != ctrl.n_params() {
        bail!(
            "{}: parameters have {p} columns, but the {} controller has {} parameters",
            a.params.display(),
            env.name(),
            ctrl.n_params()
        );
    }
    if n == 0 {
        bail!("{}: no parameter rows", a.params.display());
    }
    let bar = progress::spinner(quiet, &format!("rolling out {n} controllers on {}", env.name()));
    let tr = policy::rollout(env.as_ref(), &params);
    bar.finish_and_clear();
    let mut arrays = data::trajectory_arrays(&tr);
    arrays.push(("env", data::npz::Array::string(env.name())));
    data::npz::write_npz(&a.out, &arrays).with_context(|| format!("writing {}", a.out.display()))?;
    if !quiet {
        let steps: usize = tr.lengths.iter().sum();
        eprintln!("{n} trajectories, {steps} steps → {}", a.out.display());
    }
    Ok(())
}

fn gather(a: GatherArgs, quiet: bool) -> Result<()> {
    check_out_file(&a.out)?;
    let env = env::make(&a.env)?;
    let opts: toml::Table = parse_opts("init", &a.opts)?;
    let method = crate::init::InitMethod::from_parts(&a.init, &opts)?;
    let init = method.build()?;
    if a.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let bar = progress::spinner(
        quiet,
        &format!("{} episodes of {} on {}", a.episodes, a.init, env.name()),
    );
    let tr = init.gather(env.as_ref(), a.episodes, a.seed)?;
    bar.finish_and_clear();
    let mut d = data::Transitions::new(env.obs_dim(), env.act_dim());
    d.extend_from(&tr);
    let mut arrays = data::transition_arrays(&d);
    use data::npz::Array;
    arrays.push(("method", Array::string(&a.init)));
    arrays.push(("seed", Array::scalar_i64(a.seed as i64)));
    arrays.push(("env", Array::string(env.name())));
    arrays.push((
        "init_options",
        Array::string(&serde_json::to_string(&method.options_table())?),
    ));
    data::npz::write_npz(&a.out, &arrays)?;
    if !quiet {
        eprintln!(
            "{} episodes, {} transitions → {}",
            a.episodes,
            d.len(),
            a.out.display()
        );
    }
    Ok(())
}
