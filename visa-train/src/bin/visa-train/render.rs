//! `visa-train render`: draw an episode: top view of fingertips, spokes and goal, and the valve angle over time.

use super::*;

/// The arguments of `visa-train render`.
#[derive(clap::Args, Debug)]
pub(crate) struct Args {
    /// Task: a claw task, or a Fetch task (fetch-push, fetch-push-hard, fetch-pick-place,
    /// fetch-pick-place-hard), drawn from above with the heights beside.
    #[arg(long, default_value = "dclaw-turn-fixed")]
    pub(crate) task: AnyTask,
    /// Policy to run, deterministically: for a claw task an exported model (`.visa`), for a
    /// Fetch task a run directory (its checkpoint.bin or learner.bin: Fetch runs export no
    /// model). Without it, `--actions` chooses a built-in policy.
    #[arg(long)]
    pub(crate) policy: Option<PathBuf>,
    /// Built-in policy when no --policy is given: `random` or `zero`; for Fetch tasks also
    /// `push` and `pick`, the scripted pusher and picker of `scripts/fetch_traces.py`.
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
    let task = match task {
        AnyTask::Fetch(fetch) => return render_fetch(fetch, policy.as_deref(), &actions, seed, random_dynamics, &out),
        AnyTask::Claw(task) => task,
    };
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

fn render_fetch(
    task: fetch_sim::FetchTask,
    policy: Option<&Path>,
    actions: &str,
    seed: u64,
    random_dynamics: bool,
    out: &Path,
) -> Result<()> {
    use visa_train::report::render_fetch::{record, write, FetchPolicy};
    if random_dynamics {
        bail!("--random-dynamics is the claw's: a Fetch plant has no dynamics draws");
    }
    let ck = match policy {
        Some(dir) => {
            let ck = run::Checkpoint::load_learner(dir).with_context(|| format!("--policy {}", dir.display()))?;
            if ck.config.learner.dims != visa_train::env::Dims::FETCH {
                bail!(
                    "--policy {}: a {} run cannot act in {task}",
                    dir.display(),
                    ck.config.task
                );
            }
            Some(ck)
        }
        None => None,
    };
    let policy = match (&ck, actions) {
        (Some(ck), _) => FetchPolicy::Agent(&ck.agent),
        (None, actions) => match actions {
            "random" => FetchPolicy::Random(seed),
            "zero" => FetchPolicy::Zero,
            "push" => FetchPolicy::Scripted(fetch_sim::scripted::Script::Push),
            "pick" => FetchPolicy::Scripted(fetch_sim::scripted::Script::Pick),
            other => bail!("unknown --actions `{other}` for a Fetch task: use random, zero, push or pick"),
        },
    };
    let ep = record(task, policy, seed);
    write(&ep, out)?;
    println!(
        "wrote {} ({} steps of {task}, {})",
        out.display(),
        ep.frames.len() - 1,
        if ep.success { "a success" } else { "not a success" }
    );
    Ok(())
}
