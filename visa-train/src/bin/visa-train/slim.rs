//! `visa-train slim`: keep a finished run's learner and let its replay buffer go.

use super::*;

/// The arguments of `visa-train slim`.
#[derive(clap::Args, Debug)]
pub(crate) struct Args {
    /// Run directories holding checkpoint.bin.
    #[arg(required = true)]
    pub(crate) dirs: Vec<PathBuf>,
    /// Also delete checkpoint.bin, once learner.bin has been written and read back as the same
    /// learner.
    #[arg(long)]
    pub(crate) drop_checkpoint: bool,
}

pub(crate) fn run(args: Args) -> Result<()> {
    for dir in &args.dirs {
        let ck = run::Checkpoint::load(dir)?;
        ck.save_learner(dir)?;
        let back = run::Checkpoint::read_learner_file(dir)?;
        if back.agent != ck.agent || back.config != ck.config || back.env_steps != ck.env_steps {
            bail!("{}: learner.bin did not read back as the run's learner", dir.display());
        }
        let size = |f: &str| std::fs::metadata(dir.join(f)).map(|m| m.len() as f64 / 1e6);
        let (full, lean) = (size(run::CHECKPOINT_FILE)?, size(run::LEARNER_FILE)?);
        if args.drop_checkpoint {
            std::fs::remove_file(dir.join(run::CHECKPOINT_FILE))
                .with_context(|| format!("delete {}", dir.join(run::CHECKPOINT_FILE).display()))?;
        }
        println!(
            "{}: learner.bin {lean:.1} MB (checkpoint.bin {full:.1} MB{}) at {} env steps",
            dir.display(),
            if args.drop_checkpoint { ", deleted" } else { ", kept" },
            ck.env_steps
        );
    }
    Ok(())
}
