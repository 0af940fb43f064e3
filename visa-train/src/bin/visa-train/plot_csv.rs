//! `visa-train plot-csv`: plot a column of a CSV file against another, one line per value of a label column

use super::*;

/// The arguments of `visa-train plot-csv`.
#[derive(clap::Args, Debug)]
pub(crate) struct Args {
    /// The CSV file (with a header).
    pub(crate) csv: PathBuf,
    /// x column.
    #[arg(long)]
    pub(crate) x: String,
    /// y column.
    #[arg(long)]
    pub(crate) y: String,
    /// Column whose values make separate lines.
    #[arg(long)]
    pub(crate) label: Option<String>,
    /// Average rows that share x (per line), with a ±1 std band.
    #[arg(long)]
    pub(crate) band: bool,
    /// Title.
    #[arg(long, default_value = "")]
    pub(crate) title: String,
    /// Output PNG.
    #[arg(long)]
    pub(crate) out: PathBuf,
}

pub(crate) fn run(args: Args) -> Result<()> {
    let Args {
        csv,
        x,
        y,
        label,
        band,
        title,
        out,
    } = args;
    visa_train::report::plot::csv_plot(&csv, &x, &y, label.as_deref(), band, &title, &out)?;
    println!("wrote {}", out.display());
    Ok(())
}
