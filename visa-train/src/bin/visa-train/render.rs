//! `visa-train render`: draw an episode: top view of fingertips, spokes and goal, and the valve angle over time.

use super::*;

/// The arguments of `visa-train render`.
#[derive(clap::Args, Debug)]
pub(crate) struct Args {
    /// Task.
    #[arg(long, default_value = "dclaw-turn-fixed")]
    pub(crate) task: Task,
    /// Exported policy model to run (deterministically); without it, `--actions` chooses a
    /// built-in policy.
    #[arg(long)]
    pub(crate) policy: Option<PathBuf>,
    /// Built-in policy when no --policy is given: `random` or `zero`.
    #[arg(long, default_value = "random")]
    pub(crate) actions: String,
    /// Episode seed.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Draw the episode's dynamics at random (ROBEL's RandomDynamics variant).
    #[arg(long)]
    pub(crate) random_dynamics: bool,
    /// Output file, .png or .gif.
    #[arg(long)]
    pub(crate) out: PathBuf,
}

pub(crate) fn run(args: Args) -> Result<()> {
    let Args {
        task,
        policy,
        actions,
        seed,
        random_dynamics,
        out,
    } = args;
    let bytes = match &policy {
        Some(p) => std::fs::read(p).with_context(|| format!("read {}", p.display()))?,
        None => Vec::new(),
    };
    let mut storage = vec![0f32; bytes.len() + 1024];
    let model;
    let policy = match (&policy, actions.as_str()) {
        (Some(p), _) => {
            model = visa_runtime::model::Policy::load(&bytes, &mut storage)
                .with_context(|| format!("load model {}", p.display()))?;
            visa_train::report::render::Policy::Model(&model)
        }
        (None, "random") => visa_train::report::render::Policy::Random(seed),
        (None, "zero") => visa_train::report::render::Policy::Zero,
        (None, other) => bail!("unknown --actions `{other}`: use random or zero"),
    };
    let frames = visa_train::report::render::record(
        EnvConfig {
            random_dynamics,
            ..EnvConfig::new(task)
        },
        policy,
        seed,
    );
    visa_train::report::render::write(&frames, &out)?;
    println!("wrote {} ({} steps of {task})", out.display(), frames.len() - 1);
    Ok(())
}
