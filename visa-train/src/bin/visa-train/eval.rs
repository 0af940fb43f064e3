//! `visa-train eval`: evaluate a run's deterministic policy: success rate and final angle error.

use super::*;

/// The arguments of `visa-train eval`.
#[derive(clap::Args, Debug)]
pub(crate) struct Args {
    /// Run directory (holds checkpoint.bin).
    pub(crate) dir: PathBuf,
    /// Episodes.
    #[arg(long, default_value_t = 50)]
    pub(crate) episodes: usize,
    /// Task (default: the run's own).
    #[arg(long)]
    pub(crate) task: Option<Task>,
    /// Draw new dynamics at each reset.
    #[arg(long)]
    pub(crate) random_dynamics: bool,
    /// Seed of the evaluation episodes.
    #[arg(long, default_value_t = 12345)]
    pub(crate) seed: u64,
    /// Print one JSON object.
    #[arg(long)]
    pub(crate) json: bool,
    /// Also write one CSV row per episode (start angle, goal, initial and final error,
    /// success), to see where the policy fails.
    #[arg(long, value_name = "FILE")]
    pub(crate) episodes_csv: Option<PathBuf>,
}

pub(crate) fn run(args: Args) -> Result<()> {
    let Args {
        dir,
        episodes,
        task,
        random_dynamics,
        seed,
        json,
        episodes_csv,
    } = args;
    if episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let ck = run::Checkpoint::load(&dir)?;
    let task = match task {
        Some(t) => t,
        None => ck.config.task()?,
    };
    // The run's own plant (--plant), on whichever task.
    let env = EnvConfig {
        random_dynamics,
        plant: ck.config.env()?.plant,
        ..EnvConfig::new(task)
    };
    let outcomes = run::evaluate_episodes(&ck.agent, env, episodes, seed)?;
    if let Some(path) = episodes_csv {
        write_episodes_csv(&path, &outcomes)?;
    }
    let e = run::Evaluation::of(&outcomes);
    let bins = run::Evaluation::by_distance(&outcomes);
    if json {
        let by_distance: serde_json::Map<String, serde_json::Value> = bins
            .iter()
            .map(|(bin, b)| {
                let v = serde_json::json!({"episodes": b.episodes, "success": b.success, "success_unit_circle": b.success_unit_circle, "final_error": b.final_error});
                (bin.name().to_string(), v)
            })
            .collect();
        println!(
            "{}",
            serde_json::json!({"task": task.name(), "episodes": episodes, "success": e.success, "success_unit_circle": e.success_unit_circle, "final_error": e.final_error, "by_distance": by_distance})
        );
    } else {
        println!(
            "{task}: success {:.1}% (unit circle {:.1}%), mean final error {:.3} rad over {episodes} episodes",
            100.0 * e.success,
            100.0 * e.success_unit_circle,
            e.final_error
        );
        let thirds = ["[0, π/3)", "[π/3, 2π/3)", "[2π/3, π]"];
        for ((bin, b), range) in bins.iter().zip(thirds) {
            if b.episodes == 0 {
                println!("  {:<6} goal {range:<12} rad from the valve: no episodes", bin.name());
            } else {
                println!(
                    "  {:<6} goal {range:<12} rad from the valve: success {:.1}%, final error {:.3} rad over {} episodes",
                    bin.name(),
                    100.0 * b.success,
                    b.final_error,
                    b.episodes
                );
            }
        }
    }
    Ok(())
}
