//! `sweep` and `report`: grids of seeded runs comparing initializers, and their tables and plots.

use std::path::PathBuf;
use std::sync::Mutex;

use anyhow::{Context, Result};
use indicatif::ProgressBar;

use super::progress;
use crate::experiment::report;
use crate::experiment::sweep::{self, CellResult, Shard, Sweep, SweepProgress};

#[derive(clap::Args, Debug)]
pub struct SweepArgs {
    /// Sweep file: a run configuration plus a `[sweep]` table (envs, methods, inits, episodes,
    /// repetitions, other keys as lists).
    config: PathBuf,
    /// Output folder; default `sweeps/<config file stem>`.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Run only the cells with `index % N == I`, into the same folder layout.
    #[arg(long, value_name = "I/N")]
    shard: Option<String>,
    /// Write a Slurm array script of N shards (`DIR/sweep.sbatch`) instead of running.
    #[arg(long, value_name = "N")]
    emit_slurm: Option<usize>,
    /// The `mbns` binary the emitted Slurm script runs (default: this one, by its absolute path).
    #[arg(long, value_name = "PATH", requires = "emit_slurm")]
    mbns_binary: Option<PathBuf>,
    /// Override a key of the sweep file (repeatable), run keys or `sweep.*` keys:
    /// `--set sweep.repetitions=1 --set model.members=2`. Values are TOML; a bare word is a string.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
}

#[derive(clap::Args, Debug)]
pub struct ReportArgs {
    /// A sweep output folder.
    dir: PathBuf,
    /// Skip the PNG plots.
    #[arg(long)]
    no_plots: bool,
}

struct Bar {
    bar: ProgressBar,
    quiet: bool,
    spent: Mutex<f64>,
}

impl SweepProgress for Bar {
    fn begin(&self, pending: usize, finished: usize) {
        self.bar.set_length(pending as u64);
        if !self.quiet {
            eprintln!("{pending} cells to run ({finished} already finished)");
        }
    }
    fn message(&self, msg: &str) {
        self.bar.set_message(msg.to_string());
        if !self.quiet && self.bar.is_hidden() {
            eprintln!("{msg}");
        }
    }
    fn cell(&self, r: &CellResult) {
        let mut s = self.spent.lock().unwrap_or_else(|e| e.into_inner());
        *s += r.seconds;
        self.bar.set_message(format!("{} ({:.0} s)", r.id, r.seconds));
        self.bar.inc(1);
    }
}

pub fn sweep(a: SweepArgs, quiet: bool) -> Result<()> {
    let sw = Sweep::from_file_with(&a.config, &a.set)?;
    let shard: Option<Shard> = a.shard.as_deref().map(str::parse).transpose()?;
    let stem = a.config.file_stem().and_then(|s| s.to_str()).unwrap_or("sweep");
    let dir = a.out.unwrap_or_else(|| PathBuf::from("sweeps").join(stem));
    if let Some(n) = a.emit_slurm {
        if n == 0 {
            anyhow::bail!("--emit-slurm: the number of shards must be at least 1");
        }
        if n > sw.cells.len() {
            anyhow::bail!(
                "--emit-slurm: {n} shards for {} cells would leave tasks with nothing to run (at most {})",
                sw.cells.len(),
                sw.cells.len()
            );
        }
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let cfg = std::fs::canonicalize(&a.config).unwrap_or(a.config.clone());
        let out = std::fs::canonicalize(&dir).unwrap_or(dir.clone());
        let p = dir.join("sweep.sbatch");
        let bin = match &a.mbns_binary {
            Some(b) => std::fs::canonicalize(b).with_context(|| format!("--mbns-binary {}", b.display()))?,
            None => std::env::current_exe().context("locating the running mbns binary")?,
        };
        let text = sweep::slurm_script(&bin, &cfg, &out, n, &a.set);
        crate::data::npz::write_atomic(&p, |w| std::io::Write::write_all(w, text.as_bytes()))?;
        eprintln!(
            "{} cells in {n} shards → {}\nsubmit: sbatch {}\nthen, when every task has finished: mbns report {}",
            sw.cells.len(),
            p.display(),
            p.display(),
            out.display()
        );
        return Ok(());
    }
    super::note_bf16_path(sw.any_bf16, quiet);
    let bar = Bar {
        bar: progress::bar(quiet, 0, "sweep"),
        quiet,
        spent: Mutex::new(0.0),
    };
    let t0 = std::time::Instant::now();
    let o = sweep::run(&sw, &dir, shard, &bar)?;
    bar.bar.finish_and_clear();
    if !quiet {
        let spent = *bar.spent.lock().unwrap_or_else(|e| e.into_inner());
        eprintln!(
            "{} cells{}: {} ran, {} already finished; {:.1} s wall, {:.1} s summed over cells → {}",
            o.selected,
            shard.map_or(String::new(), |s| format!(" in shard {}/{}", s.index, s.count)),
            o.ran,
            o.skipped,
            t0.elapsed().as_secs_f64(),
            spent,
            dir.display()
        );
        eprintln!("tables and plots: mbns report {}", dir.display());
    }
    Ok(())
}

pub fn report(a: ReportArgs, quiet: bool) -> Result<()> {
    let o = report::report(&a.dir, !a.no_plots)?;
    for w in &o.warnings {
        eprintln!("warning: {w}");
    }
    if !quiet {
        eprintln!("{} of {} cells → {} files:", o.cells, o.expected, o.files.len());
        for f in &o.files {
            eprintln!("  {}", f.display());
        }
    }
    Ok(())
}
