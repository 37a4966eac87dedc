//! `mbns plot`: PNG figures of a run or NS folder.

use std::path::PathBuf;

use anyhow::Result;

#[derive(clap::Args, Debug)]
pub struct PlotArgs {
    /// A folder written by `mbns run` or `mbns ns` (or an example archive).
    pub dir: PathBuf,
    /// Where the PNGs go (default: DIR/plots).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Other run or NS folders of the same environment, drawn on the coverage figure.
    #[arg(long, num_args = 1..)]
    pub compare: Vec<PathBuf>,
}

pub fn plot(a: PlotArgs, quiet: bool) -> Result<()> {
    let files = crate::experiment::plot::plot(&a.dir, a.out.as_deref(), &a.compare)?;
    if !quiet {
        for f in files {
            eprintln!("{}", f.display());
        }
    }
    Ok(())
}
