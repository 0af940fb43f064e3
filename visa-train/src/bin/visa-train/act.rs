//! `visa-train act`: a run's deterministic policy on stdin/stdout, for peers in other languages.

use super::*;

/// The arguments of `visa-train act`.
#[derive(clap::Args, Debug)]
pub(crate) struct Args {
    /// The run directory (its learner.bin, or checkpoint.bin).
    pub(crate) run: PathBuf,
}

pub(crate) fn run(args: Args) -> Result<()> {
    let ck = run::Checkpoint::load_learner(&args.run).with_context(|| format!("load {}", args.run.display()))?;
    let d = ck.config.learner.dims;
    eprintln!(
        "serving {} ({} run, {} env steps): {} state + {} goal numbers a line in, {} action numbers out",
        args.run.display(),
        ck.config.task,
        ck.env_steps,
        d.state,
        d.goal,
        d.action
    );
    let answered = run::act::serve(&ck.agent, std::io::stdin().lock(), std::io::stdout().lock())?;
    eprintln!("answered {answered} requests");
    Ok(())
}
