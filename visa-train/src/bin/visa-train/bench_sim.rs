//! `visa-train bench-sim`: environment steps per second, on one core and on all cores.

use super::*;

/// The arguments of `visa-train bench-sim`.
#[derive(clap::Args, Debug)]
pub(crate) struct Args {
    /// Task to step: a claw task or a Fetch task (fetch-push, fetch-push-hard,
    /// fetch-pick-place, fetch-pick-place-hard).
    #[arg(long, default_value = "dclaw-turn-uniform")]
    pub(crate) task: AnyTask,
    /// Threads for the all-cores figure (default: every core).
    #[arg(long)]
    pub(crate) threads: Option<usize>,
    /// Seconds per measurement.
    #[arg(long, default_value_t = 3.0)]
    pub(crate) seconds: f64,
    /// Draw new dynamics (damping, friction, gains, mount, observation noise) at each reset
    /// (claw tasks only).
    #[arg(long)]
    pub(crate) random_dynamics: bool,
    /// End with a JSON line: {"env_steps_per_s_one_core": ..., "env_steps_per_s_all_cores": ...}.
    #[arg(long)]
    pub(crate) json: bool,
}

pub(crate) fn run(args: Args) -> Result<()> {
    let Args {
        task,
        threads,
        seconds,
        random_dynamics,
        json,
    } = args;
    if !(seconds > 0.0 && seconds <= 600.0) {
        bail!("--seconds must be in (0, 600]");
    }
    let threads = threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    if threads == 0 {
        bail!("--threads must be at least 1");
    }
    let budget = Duration::from_secs_f64(seconds);
    let (one, all) = match task {
        AnyTask::Claw(task) => {
            let config = EnvConfig {
                random_dynamics,
                ..EnvConfig::new(task)
            };
            let one = visa_train::report::bench::one_core(config, budget);
            println!(
                "{task}: {one:.0} env steps/s on one core ({:.1} µs per 2.5 ms physics step)",
                1e6 / (one * 40.0)
            );
            (one, visa_train::report::bench::all_cores(config, threads, budget))
        }
        AnyTask::Fetch(fetch) => {
            if random_dynamics {
                bail!("--random-dynamics is the claw's: a Fetch plant has no dynamics draws");
            }
            let one = visa_train::report::bench::fetch_one_core(fetch, budget);
            println!(
                "{task}: {one:.0} env steps/s on one core ({:.2} µs per 2 ms physics step; MuJoCo through gymnasium-robotics: 509 on this project's 2-core VM, fetch-sim/PERF.md)",
                1e6 / (one * fetch_sim::task::SUBSTEPS as f64)
            );
            (one, visa_train::report::bench::fetch_all_cores(fetch, threads, budget))
        }
    };
    println!("{task}: {all:.0} env steps/s on {threads} threads");
    if json {
        println!(
            "{}",
            serde_json::json!({"env_steps_per_s_one_core": one, "env_steps_per_s_all_cores": all, "threads": threads, "task": task.to_string()})
        );
    }
    Ok(())
}
