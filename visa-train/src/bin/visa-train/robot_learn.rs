//! `visa-train robot-learn`: rounds of deploy → log → fine-tune → export on a claw.

use std::process::Command as Process;

use super::*;
use visa_train::run::robot_learn::{self, Layout, RobotLearnConfig, Step};
use visa_train::run::write_atomic;

/// The arguments of `visa-train robot-learn`.
#[derive(clap::Args, Debug)]
pub(crate) struct Args {
    /// Serial device of the claw's bus (a `hil serve --link` pty stands in for one).
    #[arg(long)]
    port: PathBuf,
    /// The run to start from (a `visa-train train` run directory). Without it the policy is
    /// learnt from scratch on the claw, for --task.
    #[arg(long)]
    from: Option<PathBuf>,
    /// Task of a run from scratch (with --from: the run's own).
    #[arg(long, conflicts_with = "from")]
    task: Option<Task>,
    /// Fine-tuning rounds; round 0 evaluates the starting policy, so there are rounds + 1
    /// evaluations on the curve.
    #[arg(long, default_value_t = 3)]
    rounds: u32,
    /// Episodes collected with exploration per round.
    #[arg(long, default_value_t = 20)]
    episodes: u32,
    /// Deterministic evaluation episodes per round, on the same goals every round; they are
    /// logged and trained on too.
    #[arg(long, default_value_t = 20)]
    eval_episodes: u32,
    /// Calibration file the runtime uses (default: ROBEL's).
    #[arg(long)]
    calib: Option<PathBuf>,
    /// Exploration while collecting: the policy's σ times this.
    #[arg(long, default_value_t = 0.3)]
    explore: f64,
    /// Fine-tuning updates on the logs per round (default 1000; 0 with --plant-from-logs, as
    /// `finetune`'s).
    #[arg(long)]
    updates: Option<u64>,
    /// Share of each fine-tuning batch from the run's simulated replay (0 from scratch).
    #[arg(long)]
    sim_mix: Option<f64>,
    /// Behaviour-cloning weight on logged actions while fine-tuning.
    #[arg(long, default_value_t = 0.0)]
    bc: f32,
    /// Of each round's --updates, how many first train only the critics (`finetune
    /// --critic-warmup`).
    #[arg(long, default_value_t = 0)]
    critic_warmup: u64,
    /// Each round, before its updates, fit the simulator's plant to the logs so far and train
    /// --sim-steps in it, every episode starting at the reset pose as the logged ones did
    /// (`finetune --plant-from-logs`).
    #[arg(long)]
    plant_from_logs: bool,
    /// Env steps of each round's simulated stage with --plant-from-logs (200,000).
    #[arg(long, requires = "plant_from_logs")]
    sim_steps: Option<u64>,
    /// Seed of collection goals and exploration (round r collects with seed 1000·seed + r + 1)
    /// and of fine-tuning.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Seed of the evaluation goals, the same every round.
    #[arg(long, default_value_t = 1000)]
    goal_seed: u64,
    /// Simulated evaluation episodes per round (the curve's dashed line).
    #[arg(long, default_value_t = 100)]
    sim_episodes: usize,
    /// The robot binary (default: `visa-runtime` beside this one, else on PATH).
    #[arg(long)]
    runtime: Option<PathBuf>,
    /// Slack on each reply deadline, ms, passed to the runtime (`--margin-ms`).
    #[arg(long, default_value_t = 5.0)]
    margin_ms: f64,
    /// The run directory: robot-learn.json, round*/ (model, logs, simulated evaluation,
    /// fine-tuned run), rounds.csv and curve.png. Rerunning the same command resumes it.
    #[arg(long)]
    out: PathBuf,
}

fn runtime_binary(given: &Option<PathBuf>) -> PathBuf {
    if let Some(p) = given {
        return p.clone();
    }
    let beside = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(|d| d.join("visa-runtime")));
    match beside {
        Some(p) if p.exists() => p,
        _ => PathBuf::from("visa-runtime"),
    }
}

/// Moves a directory a failed or interrupted step left behind out of the way (its logs stay
/// readable, and are never trained on).
fn set_aside(tmp: &Path) -> Result<()> {
    if tmp.exists() {
        let stamp = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        let aside = tmp.with_extension(format!("failed-{stamp}"));
        std::fs::rename(tmp, &aside).with_context(|| format!("move {} aside", tmp.display()))?;
        eprintln!(
            "robot-learn: an unfinished step's output is kept apart in {}",
            aside.display()
        );
    }
    Ok(())
}

/// Episodes on the robot: `visa-runtime` logging into `dest` (complete only if it ran every
/// episode; otherwise its logs are set aside and the run stops).
fn deploy(args: &Args, model: &Path, episodes: u32, explore: f64, seed: u64, dest: &Path, what: &str) -> Result<()> {
    let tmp = dest.with_extension("tmp");
    set_aside(&tmp)?;
    let runtime = runtime_binary(&args.runtime);
    let mut cmd = Process::new(&runtime);
    cmd.arg("--port")
        .arg(&args.port)
        .arg("--model")
        .arg(model)
        .args(["--episodes", &episodes.to_string()])
        .args(["--explore", &explore.to_string()])
        .args(["--seed", &seed.to_string()])
        .args(["--goal", "random"])
        .args(["--margin-ms", &args.margin_ms.to_string()])
        .arg("--log")
        .arg(&tmp);
    if let Some(c) = &args.calib {
        cmd.arg("--calib").arg(c);
    }
    eprintln!("robot-learn: {what}: {episodes} episode(s) on the claw");
    let status = cmd
        .status()
        .with_context(|| format!("start {} (give --runtime PATH)", runtime.display()))?;
    if !status.success() {
        let meaning = robot_learn::runtime_exit_meaning(status.code());
        set_aside(&tmp)?;
        bail!(
            "visa-runtime stopped during {what}: {meaning}. Fix the cause and rerun the same command: robot-learn resumes at this step"
        );
    }
    let (complete, _, _) = robot_learn::robot_outcome(&tmp)?;
    if complete < episodes as usize {
        set_aside(&tmp)?;
        bail!("{what} ended after {complete} of {episodes} episodes (interrupted?); rerun the same command to redo this step");
    }
    std::fs::rename(&tmp, dest).with_context(|| format!("rename {}", tmp.display()))
}

pub(crate) fn run(args: Args) -> Result<()> {
    let task = match (&args.from, args.task) {
        (Some(from), _) => run::Checkpoint::load(from)?.config.task()?,
        (None, Some(t)) => t,
        (None, None) => bail!("give --from RUN, or --task for a policy learnt from scratch"),
    };
    let config = RobotLearnConfig {
        from: args.from.clone(),
        task: task.name().to_string(),
        rounds: args.rounds,
        episodes: args.episodes,
        eval_episodes: args.eval_episodes,
        explore: args.explore,
        calib: args.calib.clone(),
        updates: args.updates.unwrap_or(if args.plant_from_logs { 0 } else { 1000 }),
        sim_mix: args.sim_mix.unwrap_or(if args.from.is_some() { 0.5 } else { 0.0 }),
        bc: args.bc,
        critic_warmup: args.critic_warmup,
        sim_steps: fitted_stage_steps(args.plant_from_logs, args.sim_steps)?,
        seed: args.seed,
        goal_seed: args.goal_seed,
        sim_episodes: args.sim_episodes,
    };
    config.validate()?;
    let layout = Layout { dir: args.out.clone() };
    std::fs::create_dir_all(&args.out).with_context(|| format!("create {}", args.out.display()))?;
    if layout.config().exists() {
        let text = std::fs::read_to_string(layout.config())?;
        let stored: RobotLearnConfig =
            serde_json::from_str(&text).with_context(|| format!("{} does not parse", layout.config().display()))?;
        config.continues(&stored)?;
        eprintln!("robot-learn: resuming {}", args.out.display());
    }
    write_atomic(&layout.config(), serde_json::to_string_pretty(&config)?.as_bytes())?;
    while let Some(step) = layout.next_step(&config) {
        match step {
            Step::Start => {
                std::fs::create_dir_all(layout.round(0))?;
                let ck = match &config.from {
                    Some(from) => run::Checkpoint::load(from)?,
                    None => {
                        let tc = TrainConfig::new(task, LearnerConfig::main_job(Algo::Visa));
                        let ck = run::Checkpoint {
                            format: run::CHECKPOINT_FORMAT.to_string(),
                            agent: visa_train::learners::Agent::new(tc.learner.clone(), config.seed),
                            buffer: visa_train::replay::ReplayBuffer::new(tc.buffer),
                            config: tc,
                            env_steps: 0,
                            episodes: 0,
                            iteration: 0,
                            last_eval: None,
                        };
                        ck.save(&layout.round(0))?;
                        ck
                    }
                };
                let model = run::export::model_bytes(&ck.agent, task, DType::F32)?;
                write_atomic(&layout.model(0), &model)?;
            }
            Step::Simulate(r) => {
                let ck = run::Checkpoint::load(&layout.run_of(r, &config))?;
                eprintln!("robot-learn: round {r}: {} simulated episodes", config.sim_episodes);
                let e = run::evaluate(&ck.agent, ck.config.sim()?, config.sim_episodes, 12345)?;
                write_atomic(&layout.sim(r), serde_json::to_string(&e)?.as_bytes())?;
            }
            Step::Evaluate(r) => deploy(
                &args,
                &layout.model(r),
                config.eval_episodes,
                0.0,
                config.goal_seed,
                &layout.eval_logs(r),
                &format!("round {r}'s evaluation"),
            )?,
            Step::Collect(r) => deploy(
                &args,
                &layout.model(r),
                config.episodes,
                config.explore,
                1000 * config.seed + u64::from(r) + 1,
                &layout.collect_logs(r),
                &format!("round {r}'s collection"),
            )?,
            Step::Finetune(r) => {
                let logs = layout.logs_through(r)?;
                let dest = layout.round(r + 1);
                let tmp = dest.with_extension("tmp");
                if tmp.exists() {
                    std::fs::remove_dir_all(&tmp).with_context(|| format!("remove {}", tmp.display()))?;
                }
                eprintln!("robot-learn: round {r}: fine-tuning on {} log file(s)", logs.len());
                let ft = visa_train::run::finetune::FinetuneConfig {
                    algo: None,
                    bc: config.bc,
                    updates: config.updates,
                    sim_mix: config.sim_mix,
                    holdout: 0.2,
                    seed: config.seed + u64::from(r),
                    any_model: false,
                    calibration: config.calib.clone(),
                    critic_warmup: config.critic_warmup,
                    lr_actor: None,
                    lr_critic: None,
                    sim_steps: config.sim_steps,
                    // The claw keeps the calibration robot-learn was given: a round that
                    // changed it would split the next round's logs from the earlier ones.
                    fit_offsets: false,
                    // The simulated stage starts where the claw's episodes do, as `finetune
                    // --plant-from-logs` does by default.
                    reset_pose: config.sim_steps > 0,
                };
                let bar = progress_bar(config.updates, "updates");
                struct P(indicatif::ProgressBar, Bar);
                impl visa_train::run::finetune::FinetuneProgress for P {
                    fn update(&mut self, done: u64, _: u64, _: f32) {
                        self.0.set_position(done);
                    }
                    fn stage(&mut self, what: &str) {
                        eprintln!("robot-learn: {what}");
                    }
                    fn training(&mut self) -> &mut dyn run::Progress {
                        &mut self.1
                    }
                }
                let mut p = P(bar, Bar::new(config.sim_steps, 0));
                let result = visa_train::run::finetune::finetune(&logs, &layout.run_of(r, &config), &tmp, ft, &mut p);
                p.0.finish_and_clear();
                p.1.bar.finish_and_clear();
                let (ck, report) = result?;
                for w in &report.warnings {
                    eprintln!("robot-learn: warning: {w}");
                }
                let model = run::export::model_bytes(&ck.agent, task, DType::F32)?;
                std::fs::write(tmp.join("policy.visa"), model).context("write policy.visa")?;
                std::fs::rename(&tmp, &dest).with_context(|| format!("rename {}", tmp.display()))?;
            }
        }
        let records = layout.records(&config)?;
        write_atomic(
            &args.out.join("rounds.csv"),
            robot_learn::records_csv(&records).as_bytes(),
        )?;
        robot_learn::curve(&records, &format!("{} on the claw", task.name())).save(
            &args.out.join("curve.png"),
            640,
            400,
        )?;
    }
    let records = layout.records(&config)?;
    for r in &records {
        println!(
            "round {}: robot {:.0}% of {} (final error {:.3} rad), simulation {:.0}%, {} logged episodes",
            r.round,
            100.0 * r.robot_success,
            r.robot_episodes,
            r.robot_final_error,
            100.0 * r.sim.success,
            r.logged_episodes
        );
    }
    println!(
        "wrote {} and {}",
        args.out.join("rounds.csv").display(),
        args.out.join("curve.png").display()
    );
    Ok(())
}
