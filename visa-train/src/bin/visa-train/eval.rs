//! `visa-train eval`: evaluate a deterministic policy, a run's or an exported model's:
//! success rate and final angle error, overall and by goal distance.

use super::*;

/// The arguments of `visa-train eval`.
#[derive(clap::Args, Debug)]
pub(crate) struct Args {
    /// A run directory (its checkpoint.bin or learner.bin), or an exported model (`.visa`), which is
    /// evaluated through the runtime's own inference, as the robot runs it.
    #[arg(required_unless_present_any = ["baseline", "paths"])]
    pub(crate) dir: Option<PathBuf>,
    /// Evaluate no policy but a baseline on the same episodes: `random` (uniform actions) or
    /// `zero` (nothing moves: the success of goals that start met). Needs --task.
    #[arg(long, value_enum, conflicts_with = "dir", requires = "task")]
    pub(crate) baseline: Option<run::Baseline>,
    /// Judge no policy but block paths recorded elsewhere (MuJoCo's, from
    /// `scripts/fetch_policy_mujoco.py --paths`) by a Fetch task's rules, the Hard variants'
    /// included: a CSV of `seed,step,block_x,block_y,block_z,goal_x,goal_y,goal_z`, the
    /// reset's row and one after each of the 50 actions per episode. Needs --task; the
    /// episodes are the file's.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["dir", "baseline", "episodes", "seed", "random_dynamics", "robust", "gaps", "plant", "reset_pose"], requires = "task")]
    pub(crate) paths: Option<PathBuf>,
    /// Episodes.
    #[arg(long, default_value_t = 50)]
    pub(crate) episodes: usize,
    /// Task (default: the run's or the model's own): another of the same family (a claw
    /// task for a claw policy, a Fetch task for a Fetch policy).
    #[arg(long)]
    pub(crate) task: Option<AnyTask>,
    /// Draw new dynamics at each reset (ROBEL's RandomDynamics).
    #[arg(long)]
    pub(crate) random_dynamics: bool,
    /// Evaluate across every sim-to-real gap at its preset magnitude (`--gaps all`).
    #[arg(long, conflicts_with = "gaps")]
    pub(crate) robust: bool,
    /// Sim-to-real gaps to draw at each reset, as `train --gaps` (all, none, or a list);
    /// the episodes' starts and goals are the same with and without them. Default: none.
    #[arg(long, value_name = "LIST", value_parser = parse_gaps)]
    pub(crate) gaps: Option<dclaw_sim::Gaps>,
    /// A calibration file whose plant block centres the simulator (default: the run's own
    /// plant; for a model file, ROBEL's nominal plant).
    #[arg(long)]
    pub(crate) plant: Option<PathBuf>,
    /// Start every episode's fingers at the reset pose, as visa-runtime does on the robot (the
    /// simulator's Turn draws them uniformly); the valve, the goal and any gaps are the same
    /// seed's either way, so the two evaluations pair episode for episode.
    #[arg(long)]
    pub(crate) reset_pose: bool,
    /// Seed of the evaluation episodes.
    #[arg(long, default_value_t = 12345)]
    pub(crate) seed: u64,
    /// Print one JSON object.
    #[arg(long)]
    pub(crate) json: bool,
    /// Also write one CSV row per episode (start angle, goal, initial and final error,
    /// success; for Fetch the block's start, goal and end), to see where the policy fails.
    #[arg(long, value_name = "FILE")]
    pub(crate) episodes_csv: Option<PathBuf>,
}

/// What is evaluated.
enum Subject<'s> {
    Run(Box<run::Checkpoint>),
    Model(Box<visa_runtime::model::Policy<'s>>),
    Baseline(run::Baseline),
}

pub(crate) fn run(args: Args) -> Result<()> {
    let Args {
        dir,
        baseline,
        paths,
        episodes,
        task,
        random_dynamics,
        robust,
        gaps,
        plant,
        reset_pose,
        seed,
        json,
        episodes_csv,
    } = args;
    if episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    if let Some(path) = paths {
        return judge_paths(
            &path,
            task.expect("clap requires --task with --paths"),
            json,
            episodes_csv,
        );
    }
    let dir = dir.unwrap_or_default();
    let bytes = if dir.is_file() {
        Some(std::fs::read(&dir).with_context(|| format!("read {}", dir.display()))?)
    } else {
        None
    };
    let mut storage = vec![0f32; bytes.as_ref().map_or(0, |b| b.len() + 1024)];
    let subject = match (&bytes, baseline) {
        (_, Some(b)) => Subject::Baseline(b),
        (Some(b), None) => Subject::Model(Box::new(
            visa_runtime::model::Policy::load(b, &mut storage)
                .map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?,
        )),
        (None, None) => Subject::Run(Box::new(run::Checkpoint::load_learner(&dir)?)),
    };
    let own_task = match &subject {
        Subject::Baseline(_) => task.expect("clap requires --task with --baseline"),
        Subject::Run(ck) => ck.config.any_task()?,
        Subject::Model(p) => AnyTask::Claw(
            p.task
                .parse::<Task>()
                .map_err(|e| anyhow::anyhow!("{}: the model's task: {e}", dir.display()))?,
        ),
    };
    let task = task.unwrap_or(own_task);
    if task.dims() != own_task.dims() {
        bail!("--task {task}: a policy trained on {own_task} cannot act there (another task family)");
    }
    let sim = match task {
        AnyTask::Fetch(t) => {
            if random_dynamics || robust || gaps.is_some() || plant.is_some() || reset_pose {
                bail!(
                    "--random-dynamics, --robust, --gaps, --plant and --reset-pose are the claw's; {t} takes none of them"
                );
            }
            Sim::Fetch(t)
        }
        AnyTask::Claw(task) => {
            if let Subject::Run(ck) = &subject {
                if ck.config.reset_pose && !reset_pose {
                    eprintln!(
                        "note: {} trained from the reset pose; these episodes draw the fingers as {task} does (--reset-pose starts them there)",
                        dir.display()
                    );
                }
            }
            let plant = match (&plant, &subject) {
                (Some(path), _) => {
                    let calib =
                        calib::Calibration::load(path).with_context(|| format!("--plant {}", path.display()))?;
                    let p = calib.plant.as_ref().with_context(|| {
                        format!(
                            "--plant {}: the file has no [plant] block (run visa-calib sysid)",
                            path.display()
                        )
                    })?;
                    let centre = dclaw_sim::PlantCentre::from_plant(p);
                    centre
                        .check()
                        .map_err(|e| anyhow::anyhow!("--plant {}: {e}", path.display()))?;
                    centre
                }
                (None, Subject::Run(ck)) => ck.config.env()?.plant,
                (None, Subject::Model(_) | Subject::Baseline(_)) => dclaw_sim::PlantCentre::default(),
            };
            Sim::Claw(EnvConfig {
                random_dynamics,
                plant,
                gaps: if robust {
                    dclaw_sim::Gaps::robust()
                } else {
                    gaps.unwrap_or_default()
                },
                finger_start: reset_pose.then_some(visa_runtime::contract::RESET_POSE),
                ..EnvConfig::new(task)
            })
        }
    };
    let outcomes = match (&subject, sim) {
        (Subject::Model(p), Sim::Claw(env)) => run::evaluate_model(p, env, episodes, seed)?,
        (Subject::Model(_), Sim::Fetch(_)) => unreachable!("a model file is the claw's"),
        (Subject::Run(ck), _) => run::evaluate_episodes(&ck.agent, sim, episodes, seed)?,
        (Subject::Baseline(b), _) => run::evaluate_baseline(*b, sim, episodes, seed)?,
    };
    report(task, sim, &outcomes, json, episodes_csv)
}

/// `eval --paths`: another simulator's episodes judged by fetch-sim's rules.
fn judge_paths(path: &Path, task: AnyTask, json: bool, episodes_csv: Option<PathBuf>) -> Result<()> {
    let AnyTask::Fetch(fetch) = task else {
        bail!("--paths judges block paths by a Fetch task's rules; {task} is the claw's");
    };
    let text = std::fs::read_to_string(path).with_context(|| format!("read {}", path.display()))?;
    let paths = run::paths::parse_paths(&text).with_context(|| format!("{}", path.display()))?;
    let outcomes = run::paths::judge_paths(fetch, &paths);
    report(task, Sim::Fetch(fetch), &outcomes, json, episodes_csv)
}

/// Prints the evaluation (or its JSON) and writes the episodes CSV.
fn report(
    task: AnyTask,
    sim: Sim,
    outcomes: &[run::EpisodeOutcome],
    json: bool,
    episodes_csv: Option<PathBuf>,
) -> Result<()> {
    let episodes = outcomes.len();
    if let Some(path) = episodes_csv {
        write_episodes_csv(&path, outcomes)?;
    }
    let e = run::Evaluation::of(outcomes);
    let bins = run::Evaluation::by_distance(outcomes);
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
        let fetch = matches!(sim, Sim::Fetch(_));
        let unit = error_unit(fetch);
        let (from, distance, thirds) = if fetch {
            (
                "the block",
                "block-to-goal distance",
                ["[0, 0.1)", "[0.1, 0.2)", "[0.2, …)"],
            )
        } else {
            ("the valve", "error", ["[0, π/3)", "[π/3, 2π/3)", "[2π/3, π]"])
        };
        println!(
            "{task}: success {}, mean final {distance} {:.3} {unit} over {episodes} episodes",
            success_text(&e, fetch, 0),
            e.final_error
        );
        for ((bin, b), range) in bins.iter().zip(thirds) {
            if b.episodes == 0 {
                println!("  {:<6} goal {range:<12} {unit} from {from}: no episodes", bin.name());
            } else {
                println!(
                    "  {:<6} goal {range:<12} {unit} from {from}: success {:.1}%, final error {:.3} {unit} over {} episodes",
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
