//! `mbns ratio`: real evaluations saved — each run's real coverage against the real-system
//! baseline runs of the same seed (issue 12's measure).

use std::path::PathBuf;

use anyhow::Result;

use crate::experiment::efficiency::{RunCoverage, ratios};

#[derive(clap::Args, Debug)]
pub struct RatioArgs {
    /// Run folders (`mbns run` output) to measure.
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// Baseline run folders (e.g. `loop.method = "real-ns"` with a long `loop.real_budget`); each
    /// run is compared with the baselines of its seed.
    #[arg(long, num_args = 1.., required = true)]
    pub baselines: Vec<PathBuf>,
    /// One JSON object per run, then one with the median.
    #[arg(long)]
    pub json: bool,
}

pub fn ratio(a: RatioArgs) -> Result<()> {
    let read = |ds: &[PathBuf]| {
        ds.iter()
            .map(|d| RunCoverage::read(d))
            .collect::<crate::Result<Vec<_>>>()
    };
    let (runs, baselines) = (read(&a.runs)?, read(&a.baselines)?);
    let (reports, median) = ratios(&runs, &baselines)?;
    let fmt = |n: Option<usize>, len: usize| n.map_or(format!(">{len}"), |n| n.to_string());
    for r in &reports {
        if a.json {
            println!("{}", serde_json::to_string(r)?);
            continue;
        }
        let per: Vec<String> = r
            .baselines
            .iter()
            .map(|b| format!("{} {}", b.dir.display(), fmt(b.evaluations, b.length)))
            .collect();
        println!(
            "{}  seed {}  {} real evaluations  coverage {:.2} ({} cells)  ratio {}{:.2}  [{}]",
            r.dir.display(),
            r.seed,
            r.real_evaluations,
            r.coverage,
            r.filled,
            if r.ratio.lower_bound { ">" } else { "" },
            r.ratio.ratio,
            per.join(", ")
        );
    }
    if a.json {
        println!(
            "{}",
            serde_json::json!({ "median_ratio": median, "runs": reports.len() })
        );
    } else {
        println!("median ratio over {} runs: {median:.2}", reports.len());
    }
    Ok(())
}
