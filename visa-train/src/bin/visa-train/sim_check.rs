//! `visa-train sim-check`: replay MuJoCo's recorded open-loop episodes in our simulator and compare.

use super::*;

/// The arguments of `visa-train sim-check`.
#[derive(clap::Args, Debug)]
pub(crate) struct Args {
    /// The reference traces (columns episode, step, kind, theta0, a0..a8, q0..q8, valve, valve_vel).
    #[arg(long)]
    pub(crate) traces: PathBuf,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub(crate) json: bool,
    /// Also write our simulator's trajectories, in the input's columns.
    #[arg(long)]
    pub(crate) write: Option<PathBuf>,
}

pub(crate) fn run(args: Args) -> Result<()> {
    let Args { traces, json, write } = args;
    let text = std::fs::read_to_string(&traces).with_context(|| format!("read {}", traces.display()))?;
    let reference = dclaw_sim::traces::parse(&text).with_context(|| format!("parse {}", traces.display()))?;
    let ours = visa_train::report::simcheck::replay_all(&reference);
    let report = dclaw_sim::traces::compare(&reference, &ours);
    if let Some(path) = write {
        std::fs::write(&path, dclaw_sim::traces::to_csv(&ours)).with_context(|| format!("write {}", path.display()))?;
    }
    if json {
        println!("{}", visa_train::report::simcheck::to_json(&report));
    } else {
        print!("{}", visa_train::report::simcheck::to_text(&report));
    }
    Ok(())
}
