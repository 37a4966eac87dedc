//! The command-line interface: a thin clap layer over the library.
//!
//! Every error is reported as one line on stderr, and the process exits with code 2 for anything
//! caused by the user's input (files, names, values) — which is every error the library returns.

mod bench;
mod progress;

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
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// List the environments with their dimensions, horizon and descriptor bounds.
    Envs,
    /// Run controllers on a real environment and record their trajectories.
    Rollout(RolloutArgs),
    /// Measure speed; prints a table, or one JSON object per line with --json.
    Bench(bench::BenchArgs),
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

/// Parses the command line, runs it, and returns the exit code.
pub fn main() -> i32 {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return code;
        }
    };
    match run(cli) {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("error: {e:#}");
            2
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.cmd {
        Cmd::Envs => envs(),
        Cmd::Rollout(a) => rollout(a, cli.quiet),
        Cmd::Bench(a) => bench::run(a),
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
    data::npz::write_npz(&a.out, &data::trajectory_arrays(&tr))
        .with_context(|| format!("writing {}", a.out.display()))?;
    if !quiet {
        let steps: usize = tr.lengths.iter().sum();
        eprintln!("{n} trajectories, {steps} steps → {}", a.out.display());
    }
    Ok(())
}
