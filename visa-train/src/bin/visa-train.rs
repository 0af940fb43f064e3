//! `visa-train`: train and check D'Claw policies offline.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use dclaw_sim::{EnvConfig, Task};
use visa_train::{bench, render, simcheck};

#[derive(Parser, Debug)]
#[command(
    name = "visa-train",
    version,
    about = "Offline ViSA / CRL training for the ROBEL D'Claw, and the simulator's checks",
    long_about = "Offline ViSA / CRL training for the ROBEL D'Claw, and the simulator's checks.\n\n\
                  Tasks: dclaw-turn-fixed, dclaw-turn-random, dclaw-turn-uniform, dclaw-screw-fixed, dclaw-screw-random.\n\
                  The learners (train, finetune, export, experiment) arrive with issue 5; this build has the simulator tools."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Replay MuJoCo's recorded open-loop episodes in our simulator and compare.
    ///
    /// Prints the per-step joint-position RMS error against MuJoCo and, per action kind,
    /// the valve statistics: mean |displacement| per episode, median, fraction above 0.5 rad
    /// and mean total travel.
    SimCheck {
        /// The reference traces (columns episode, step, kind, theta0, a0..a8, q0..q8, valve, valve_vel).
        #[arg(long)]
        traces: PathBuf,
        /// Print one JSON object instead of a table.
        #[arg(long)]
        json: bool,
        /// Also write our simulator's trajectories, in the input's columns.
        #[arg(long)]
        write: Option<PathBuf>,
    },
    /// Environment steps per second, on one core and on all cores.
    BenchSim {
        /// Task to step.
        #[arg(long, default_value = "dclaw-turn-uniform")]
        task: Task,
        /// Threads for the all-cores figure (default: every core).
        #[arg(long)]
        threads: Option<usize>,
        /// Seconds per measurement.
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
        /// Draw new dynamics (damping, friction, gains, mount, observation noise) at each reset.
        #[arg(long)]
        random_dynamics: bool,
        /// End with a JSON line: {"env_steps_per_s_one_core": ..., "env_steps_per_s_all_cores": ...}.
        #[arg(long)]
        json: bool,
    },
    /// Time the full learner update (critic, actor, entropy, optimisers) at the standard shapes.
    ///
    /// Shapes: obs 20, goal 2, action 9, MLPs 256×256, repr 64. The last line is the figure:
    /// updates per second, or with --json a JSON object with the key `updates_per_s`.
    BenchUpdate {
        /// Learner to time: visa or crl-cpc (also crl-nce, c-learning, gcbc).
        #[arg(long, default_value = "visa")]
        algo: visa_train::agent::Algo,
        /// Minibatch rows.
        #[arg(long, default_value_t = 256)]
        batch: usize,
        /// Seconds to measure.
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
        /// Threads (default: every core).
        #[arg(long)]
        threads: Option<usize>,
        /// End with a JSON line: {"updates_per_s": ...}.
        #[arg(long)]
        json: bool,
    },
    /// Draw an episode: top view of fingertips, spokes and goal, and the valve angle over time.
    ///
    /// `.png` gives a still with the angle plot; `.gif` an animation of the top view.
    /// Colours: fingertips red, blue, orange; goal green; valve angle blue; marked spoke dark grey.
    Render {
        /// Task.
        #[arg(long, default_value = "dclaw-turn-fixed")]
        task: Task,
        /// Exported policy model to run (deterministically); without it, `--actions` chooses a
        /// built-in policy.
        #[arg(long)]
        policy: Option<PathBuf>,
        /// Built-in policy when no --policy is given: `random` or `zero`.
        #[arg(long, default_value = "random")]
        actions: String,
        /// Episode seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Draw the episode's dynamics at random (ROBEL's RandomDynamics variant).
        #[arg(long)]
        random_dynamics: bool,
        /// Output file, .png or .gif.
        #[arg(long)]
        out: PathBuf,
    },
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::SimCheck { traces, json, write } => {
            let text = std::fs::read_to_string(&traces).with_context(|| format!("read {}", traces.display()))?;
            let reference = dclaw_sim::traces::parse(&text).with_context(|| format!("parse {}", traces.display()))?;
            let ours = simcheck::replay_all(&reference);
            let report = dclaw_sim::traces::compare(&reference, &ours);
            if let Some(path) = write {
                std::fs::write(&path, dclaw_sim::traces::to_csv(&ours))
                    .with_context(|| format!("write {}", path.display()))?;
            }
            if json {
                println!("{}", simcheck::to_json(&report));
            } else {
                print!("{}", simcheck::to_text(&report));
            }
            Ok(())
        }
        Command::BenchSim {
            task,
            threads,
            seconds,
            random_dynamics,
            json,
        } => {
            if !(seconds > 0.0 && seconds <= 600.0) {
                bail!("--seconds must be in (0, 600]");
            }
            let threads = threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
            if threads == 0 {
                bail!("--threads must be at least 1");
            }
            let budget = Duration::from_secs_f64(seconds);
            let config = EnvConfig {
                random_dynamics,
                ..EnvConfig::new(task)
            };
            let one = bench::one_core(config, budget);
            println!(
                "{task}: {one:.0} env steps/s on one core ({:.1} µs per 2.5 ms physics step)",
                1e6 / (one * 40.0)
            );
            let all = bench::all_cores(config, threads, budget);
            println!("{task}: {all:.0} env steps/s on {threads} threads");
            if json {
                println!(
                    "{}",
                    serde_json::json!({"env_steps_per_s_one_core": one, "env_steps_per_s_all_cores": all, "threads": threads, "task": task.name()})
                );
            }
            Ok(())
        }
        Command::BenchUpdate {
            algo,
            batch,
            seconds,
            threads,
            json,
        } => {
            if !(seconds > 0.0 && seconds <= 600.0) {
                bail!("--seconds must be in (0, 600]");
            }
            if batch < 2 {
                bail!("--batch must be at least 2 (the other rows are the negatives)");
            }
            let threads = threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads.max(1)).build()?;
            let config = visa_train::agent::LearnerConfig {
                batch,
                ..visa_train::agent::LearnerConfig::new(algo)
            };
            let macs = bench::macs_per_row(&config) * batch as f64;
            let ups = pool.install(|| bench::updates(config, Duration::from_secs_f64(seconds)))?;
            if macs.is_finite() {
                println!(
                    "{algo} batch {batch}: {:.1} MFLOP per update, {:.1} GFLOP/s on {threads} threads",
                    2.0 * macs / 1e6,
                    2.0 * macs * ups / 1e9
                );
            }
            if json {
                println!(
                    "{}",
                    serde_json::json!({"algo": algo.name(), "batch": batch, "threads": threads, "updates_per_s": ups})
                );
            } else {
                println!("{algo} batch {batch}: {ups:.1} updates/s");
            }
            Ok(())
        }
        Command::Render {
            task,
            policy,
            actions,
            seed,
            random_dynamics,
            out,
        } => {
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
                    render::Policy::Model(&model)
                }
                (None, "random") => render::Policy::Random(seed),
                (None, "zero") => render::Policy::Zero,
                (None, other) => bail!("unknown --actions `{other}`: use random or zero"),
            };
            let frames = render::record(
                EnvConfig {
                    random_dynamics,
                    ..EnvConfig::new(task)
                },
                policy,
                seed,
            );
            render::write(&frames, &out)?;
            println!("wrote {} ({} steps of {task})", out.display(), frames.len() - 1);
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("visa-train: {e:#}");
            ExitCode::FAILURE
        }
    }
}
