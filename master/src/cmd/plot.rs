//! `aerl plot`: the paper's figures of run directories, as PNG and SVG.

use std::path::PathBuf;

#[derive(clap::Args)]
pub struct PlotArgs {
    /// Run directories, or directories holding runs (searched recursively).
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// Where the figures go (default: plots/ in the first directory given).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also the parameter-diversity figure of each run: t-SNE of its first-layer snapshots.
    #[arg(long)]
    pub diversity: bool,
}

pub fn run(args: PlotArgs) -> anyhow::Result<()> {
    let runs = crate::outputs::find_runs(&args.runs)?;
    let out = args.out.unwrap_or_else(|| args.runs[0].join("plots"));
    let mut files = crate::figures::plot::plot(&runs, &out)?;
    if args.diversity {
        files.extend(crate::figures::plot::diversity(&runs, &out)?);
    }
    for f in files {
        println!("{}", f.display());
    }
    Ok(())
}
