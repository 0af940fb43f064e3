//! `visa-train curves`: overlay learning curves of runs: success against env steps, runs that differ only in

use super::*;

/// The arguments of `visa-train curves`.
#[derive(clap::Args, Debug)]
pub(crate) struct Args {
    /// Run directories (each holds config.json and metrics.csv).
    #[arg(required = true)]
    pub(crate) dirs: Vec<PathBuf>,
    /// Output PNG.
    #[arg(long)]
    pub(crate) out: PathBuf,
}

pub(crate) fn run(args: Args) -> Result<()> {
    let Args { dirs, out } = args;
    visa_train::report::plot::curves(&dirs, &out)?;
    println!("wrote {}", out.display());
    Ok(())
}
