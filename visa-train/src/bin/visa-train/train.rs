//! `visa-train train`: train a goal-conditioned policy in simulation.

use super::*;

/// `visa-train train` settings. Every default is the library's (`TrainConfig::main_job`);
/// `--print-config` shows them.
#[derive(clap::Args, Debug)]
pub(crate) struct Args {
    /// Task: dclaw-turn-uniform (the default), dclaw-turn-fixed, dclaw-turn-random,
    /// dclaw-screw-fixed, dclaw-screw-random; or a Fetch task: fetch-push, fetch-push-hard,
    /// fetch-pick-place, fetch-pick-place-hard (gymnasium-robotics' scenes in fetch-sim's
    /// plant; no angle octaves, no claw symmetry, and no exported model: a Fetch policy has
    /// no robot here, and `eval`, `render` and `act` read its run;
    /// `scripts/fetch_policy_mujoco.py` runs it in MuJoCo).
    #[arg(long)]
    task: Option<AnyTask>,
    /// Learner: visa (the default), crl-nce, crl-cpc, c-learning, gcbc.
    #[arg(long)]
    algo: Option<Algo>,
    /// Environment steps to train for (with --resume: the new total). Default: 1.2M.
    #[arg(long)]
    env_steps: Option<u64>,
    /// Seed of networks, collection and evaluation (0).
    #[arg(long)]
    seed: Option<u64>,
    /// Run directory (default: runs/<task>-<algo>-s<seed>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the run in this directory exactly where its checkpoint left it. Takes
    /// --env-steps (a new total) and --precision (a new rounding, e.g. to move to a machine
    /// without AMX); every other setting is the run's own, and giving one is refused.
    #[arg(long, conflicts_with = "out")]
    resume: Option<PathBuf>,
    /// Start a new run from the networks and optimisers of this finished run (and so its
    /// task family and learner settings; learner flags other than --precision are refused),
    /// with an empty replay buffer collected in this run's simulator by its actor: adapts a
    /// policy to an identified plant (`--plant` from `visa-calib sysid`) in a fraction of a
    /// run from scratch. --env-steps counts this run's own steps (default with it: 200,000).
    /// Writes DIR/init-from.json, so `finetune` accepts logs of the source's exports.
    #[arg(long, value_name = "RUN", conflicts_with = "resume")]
    init_from: Option<PathBuf>,
    /// Print the settings this command line resolves to (JSON, every default filled in) and
    /// exit without training.
    #[arg(long)]
    print_config: bool,
    /// Draw new dynamics at each reset (ROBEL's RandomDynamics).
    #[arg(long)]
    random_dynamics: bool,
    /// Train across every sim-to-real gap at its preset magnitude (`--gaps all`): servo
    /// gain and damping, valve damping and friction, up to one tick of latency, encoder
    /// noise, 0.05 rad calibration offsets and 10 % control-period jitter.
    #[arg(long, conflicts_with = "gaps")]
    robust: bool,
    /// The sim-to-real gaps to draw at each reset: all, none, or a comma-separated list of
    /// servo-gain, servo-damping, valve-damping, valve-friction, latency, encoder-noise,
    /// calibration-offset, jitter (magnitudes in dclaw-sim's `gaps` module). Default: none.
    #[arg(long, value_name = "LIST", value_parser = parse_gaps)]
    gaps: Option<dclaw_sim::Gaps>,
    /// A calibration file whose plant block (`visa-calib sysid`) centres the simulator's
    /// dynamics: the plant of every episode, and the centre of --random-dynamics. Its servo
    /// gain, dead time (up to one control period) and valve hinge are used; its time constant
    /// is not (the simulated servo is a PD law, not a first-order lag).
    #[arg(long)]
    plant: Option<PathBuf>,
    /// Start every episode's fingers at the reset pose, where `visa-runtime` starts them on
    /// the robot, rather than where the task draws them (Turn draws them uniformly); the
    /// valve and goal are drawn as without it. For runs bound for a claw. The run's own
    /// evaluations start there too; `eval` does with --reset-pose (without it, it draws the
    /// fingers as the task does, paired with every other run's episodes).
    #[arg(long)]
    reset_pose: bool,
    /// Environments collected in parallel per iteration (16).
    #[arg(long)]
    envs: Option<usize>,
    /// Random-action transitions before learning starts (10,000).
    #[arg(long)]
    warmup: Option<u64>,
    /// Gradient updates per environment step, the update-to-data ratio (0.25).
    #[arg(long)]
    utd: Option<f64>,
    /// Environment steps between evaluations (10,000).
    #[arg(long)]
    eval_every: Option<u64>,
    /// Environment steps between checkpoints (100,000); the run also checkpoints when it
    /// ends. A resumed run drops the metrics rows written after its checkpoint.
    #[arg(long)]
    checkpoint_every: Option<u64>,
    /// Episodes per evaluation (20).
    #[arg(long)]
    eval_episodes: Option<usize>,
    /// Replay capacity, transitions (1,000,000).
    #[arg(long)]
    buffer: Option<usize>,
    #[command(flatten)]
    learner: LearnerArgs,
}

/// A warm start's default budget: a sixth of the main job's 1.2M, the budget measured in
/// results/sim-to-real/plant (15–20 minutes on one core; +14 and +18 points on the weak and
/// stiff HIL claws).
pub(crate) const INIT_FROM_ENV_STEPS: u64 = 200_000;

impl Args {
    /// The settings of a fresh run; with `source` (`--init-from`), its task and learner.
    fn config(&self, source: Option<&TrainConfig>) -> Result<TrainConfig> {
        let main = TrainConfig::main_job();
        let mut c = match source {
            Some(src) => {
                if self.algo.is_some() {
                    bail!(
                        "--init-from keeps the run's learner ({}); --algo cannot change it",
                        src.learner.algo
                    );
                }
                let given = self.learner.given_except_precision();
                if !given.is_empty() {
                    bail!(
                        "--init-from keeps the run's learner settings; it does not take {}",
                        given.join(", ")
                    );
                }
                let mut learner = src.learner.clone();
                learner.precision = self.learner.precision.unwrap_or(learner.precision);
                let task = match self.task {
                    Some(t) => t,
                    None => src.any_task()?,
                };
                let mut c = TrainConfig::new(task, learner);
                c.env_steps = INIT_FROM_ENV_STEPS;
                c
            }
            None => {
                let algo = self.algo.unwrap_or(main.learner.algo);
                let task = match self.task {
                    Some(t) => t,
                    None => main.any_task()?,
                };
                TrainConfig::new(task, self.learner.learner(algo, task.dims())?)
            }
        };
        c.random_dynamics = self.random_dynamics;
        c.reset_pose = self.reset_pose;
        c.gaps = if self.robust {
            dclaw_sim::Gaps::robust()
        } else {
            self.gaps.unwrap_or(c.gaps)
        };
        if let Some(path) = &self.plant {
            let calib = calib::Calibration::load(path).with_context(|| format!("--plant {}", path.display()))?;
            c.plant = Some(run::Plant::from_calibration(&calib).with_context(|| {
                format!(
                    "--plant {}: the file has no [plant] block (run visa-calib sysid)",
                    path.display()
                )
            })?);
        }
        c.env_steps = self.env_steps.unwrap_or(c.env_steps);
        c.seed = self.seed.unwrap_or(c.seed);
        c.envs = self.envs.unwrap_or(c.envs);
        c.warmup = self.warmup.unwrap_or(c.warmup);
        c.utd = self.utd.unwrap_or(c.utd);
        c.eval_every = self.eval_every.unwrap_or(c.eval_every);
        c.checkpoint_every = self.checkpoint_every.unwrap_or(c.checkpoint_every);
        c.eval_episodes = self.eval_episodes.unwrap_or(c.eval_episodes);
        c.buffer = self.buffer.unwrap_or(c.buffer);
        c.validate()?;
        Ok(c)
    }

    /// The flags given that `--resume` would have to ignore: a resumed run keeps its own.
    fn ignored_by_resume(&self) -> Vec<&'static str> {
        let run = [
            ("--task", self.task.is_some()),
            ("--algo", self.algo.is_some()),
            ("--seed", self.seed.is_some()),
            ("--print-config", self.print_config),
            ("--random-dynamics", self.random_dynamics),
            ("--robust", self.robust),
            ("--gaps", self.gaps.is_some()),
            ("--plant", self.plant.is_some()),
            ("--reset-pose", self.reset_pose),
            ("--envs", self.envs.is_some()),
            ("--warmup", self.warmup.is_some()),
            ("--utd", self.utd.is_some()),
            ("--eval-every", self.eval_every.is_some()),
            ("--checkpoint-every", self.checkpoint_every.is_some()),
            ("--eval-episodes", self.eval_episodes.is_some()),
            ("--buffer", self.buffer.is_some()),
        ];
        let mut given: Vec<&'static str> = run.iter().filter(|(_, g)| *g).map(|(f, _)| *f).collect();
        given.extend(self.learner.given_except_precision());
        given
    }
}

pub(crate) fn run(args: &Args) -> Result<()> {
    let mut run = match &args.resume {
        Some(dir) => {
            let ignored = args.ignored_by_resume();
            if !ignored.is_empty() {
                bail!(
                    "--resume continues {} with its own settings; it takes only --env-steps and --precision, not {}",
                    dir.display(),
                    ignored.join(", ")
                );
            }
            let mut run = run::Run::resume(dir)?;
            if let Some(n) = args.env_steps {
                run.set_env_steps(n)?;
            }
            if let Some(p) = args.learner.precision {
                run.set_precision(p)?;
            }
            eprintln!(
                "resuming {} at {} env steps, {} updates",
                dir.display(),
                run.state.env_steps,
                run.state.agent.updates()
            );
            run
        }
        None => {
            let source = match &args.init_from {
                Some(dir) => {
                    Some(run::Checkpoint::load_learner(dir).with_context(|| format!("--init-from {}", dir.display()))?)
                }
                None => None,
            };
            let config = args.config(source.as_ref().map(|s| &s.config))?;
            if args.print_config {
                println!("{}", serde_json::to_string_pretty(&config)?);
                return Ok(());
            }
            let out = args.out.clone().unwrap_or_else(|| {
                PathBuf::from(format!("runs/{}-{}-s{}", config.task, config.learner.algo, config.seed))
            });
            let precision = match config.learner.precision {
                Precision::F32 => format!("f32 on {}", visa_train::nn::gemm::f32_backend()),
                Precision::Bf16 => format!("bf16 on {}", visa_train::nn::gemm::bf16_backend()),
            };
            eprintln!(
                "training {} on {} for {} env steps into {} (batch {}, utd {}, {precision} products)",
                config.learner.algo,
                config.task,
                config.env_steps,
                out.display(),
                config.learner.sampling.batch,
                config.utd
            );
            match (source, &args.init_from) {
                (Some(src), Some(dir)) => {
                    eprintln!(
                        "starting from {} ({} env steps, {} updates): its learner, a fresh buffer",
                        dir.display(),
                        src.env_steps,
                        src.agent.updates()
                    );
                    run::Run::init_from(dir, src, config, &out)?
                }
                _ => run::Run::create(config, &out)?,
            }
        }
    };
    let mut bar = Bar::new(run.state.config.env_steps, run.state.env_steps);
    bar.fetch = matches!(run.state.config.any_task()?, AnyTask::Fetch(_));
    let result = run.train(&mut bar);
    bar.bar.finish_and_clear();
    result?;
    let dir = run.dir().to_path_buf();
    let curve = dir.join("curve.png");
    visa_train::report::plot::curves(std::slice::from_ref(&dir), &curve).context("draw the learning curve")?;
    let wrote = match run.state.config.any_task()? {
        AnyTask::Claw(task) => {
            let model = visa_train::run::export::model_bytes(&run.state.agent, task, DType::F32)?;
            std::fs::write(dir.join("policy.visa"), model).context("write policy.visa")?;
            format!(" and {}", dir.join("policy.visa").display())
        }
        AnyTask::Fetch(_) => String::new(),
    };
    if let Some(e) = run.state.last_eval {
        let fetch = matches!(run.state.config.sim()?, Sim::Fetch(_));
        let success = success_text(&e, fetch, 0);
        let unit = error_unit(fetch);
        println!(
            "final: success {success}, final error {:.3} {unit} over {} episodes; {} env steps, {} updates",
            e.final_error,
            e.episodes,
            run.state.env_steps,
            run.state.agent.updates()
        );
    }
    println!(
        "wrote {}, {}{wrote}",
        dir.join("metrics.csv").display(),
        curve.display(),
    );
    Ok(())
}
