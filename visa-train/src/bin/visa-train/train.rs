//! `visa-train train`: train a goal-conditioned policy in simulation.

use super::*;

/// `visa-train train` settings; every learner setting of `algorithm.md` has a flag.
#[derive(clap::Args, Debug)]
pub(crate) struct Args {
    /// Task: dclaw-turn-uniform, dclaw-turn-fixed, dclaw-turn-random, dclaw-screw-fixed, dclaw-screw-random.
    #[arg(long, default_value = "dclaw-turn-uniform")]
    task: Task,
    /// Learner: visa, crl-nce, crl-cpc, c-learning, gcbc.
    #[arg(long, default_value = "visa")]
    algo: Algo,
    /// Environment steps to train for (with --resume: the new total). Default: 1.2M.
    #[arg(long)]
    env_steps: Option<u64>,
    /// Seed of networks, collection and evaluation.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Run directory (default: runs/<task>-<algo>-s<seed>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the run in this directory exactly where its checkpoint left it.
    #[arg(long, conflicts_with = "out")]
    resume: Option<PathBuf>,
    /// Draw new dynamics at each reset (ROBEL's RandomDynamics).
    #[arg(long)]
    random_dynamics: bool,
    /// A calibration file whose plant block (`visa-calib sysid`) centres the simulator's
    /// dynamics: the plant of every episode, and the centre of --random-dynamics.
    #[arg(long)]
    plant: Option<PathBuf>,
    /// Environments collected in parallel per iteration.
    #[arg(long, default_value_t = 16)]
    envs: usize,
    /// Random-action transitions before learning starts.
    #[arg(long, default_value_t = 10_000)]
    warmup: u64,
    /// Gradient updates per environment step (update-to-data ratio).
    #[arg(long, default_value_t = 0.25)]
    utd: f64,
    /// Environment steps between evaluations.
    #[arg(long, default_value_t = 10_000)]
    eval_every: u64,
    /// Environment steps between checkpoints; the run also checkpoints when it ends. A
    /// resumed run drops the metrics rows written after its checkpoint.
    #[arg(long, default_value_t = 100_000)]
    checkpoint_every: u64,
    /// Episodes per evaluation.
    #[arg(long, default_value_t = 20)]
    eval_episodes: usize,
    /// Replay capacity, transitions.
    #[arg(long, default_value_t = 1_000_000)]
    buffer: usize,
    /// Discount of the future-state distribution: positives lie a geometric number of steps
    /// ahead, 1/(1 − γ) on average (100 at the paper's 0.99, truncated by the episode's end).
    /// 0.95 ended within the seeds' range of 0.99 on the main job (results/main-job).
    #[arg(long, default_value_t = 0.99)]
    gamma: f64,
    /// Minibatch rows (default: 128 for visa, 256 otherwise, as in the paper).
    #[arg(long)]
    batch: Option<usize>,
    /// Hidden widths of every MLP (the actor, and the critics unless --critic-hidden is
    /// given), comma-separated. The default has one layer more than the paper's 256,256: on
    /// the main job it lifted success from 76.75 % to over 80 % (results/main-job), where a
    /// deeper critic alone did not. It costs about 1.5× the time per update, and the
    /// exported actor's inference about twice as long (20 µs median on the project's VM,
    /// against a 100 ms control period).
    #[arg(long, default_value = "256,256,256", value_delimiter = ',')]
    hidden: Vec<usize>,
    /// Hidden widths of the critics' networks (ψ, φ, φ̂; C-learning's classifiers),
    /// comma-separated, where they differ from the actor's: the critic grows while the
    /// exported policy, and so the robot's inference time, stays the same. Default: --hidden.
    #[arg(long, value_delimiter = ',')]
    critic_hidden: Option<Vec<usize>>,
    /// Representation width of ψ, φ, φ̂.
    #[arg(long, default_value_t = 64)]
    repr: usize,
    /// Learning rate of every network (overridden per network below).
    #[arg(long, default_value_t = 3e-4)]
    lr: f32,
    /// Critic learning rate.
    #[arg(long)]
    lr_critic: Option<f32>,
    /// Actor learning rate.
    #[arg(long)]
    lr_actor: Option<f32>,
    /// Entropy-temperature learning rate.
    #[arg(long)]
    lr_alpha: Option<f32>,
    /// Entropy temperature: `auto` tunes it toward --target-entropy, a number fixes it (CRL's original: 0).
    #[arg(long, default_value = "auto")]
    alpha: String,
    /// Target entropy of the automatic tuning.
    #[arg(long, default_value_t = 0.0)]
    target_entropy: f32,
    /// Fraction of the actor's goals taken from other episodes.
    #[arg(long, default_value_t = 0.5)]
    random_goal_frac: f64,
    /// λ of ViSA's CLUB term.
    #[arg(long, default_value_t = 1.0)]
    lambda: f32,
    /// Weight of CPC's logsumexp² term (crl-cpc, visa).
    #[arg(long, default_value_t = 0.01)]
    lse_coef: f32,
    /// The reading of ViSA's I_SaFE objective (../shared/docs/algorithm.md, "Sign reading"):
    /// `boosted` (the default: maximise I_NCE(L_va) + I_NCE(L_v); I_CLUB is only reported);
    /// `factorcl` (boosted, and λ·I_CLUB of a separate critic fitted by InfoNCE in its own
    /// optimiser and frozen for the encoders); `conditional` (boosted, and λ times a CLUB on
    /// ψᵀφ̂ whose negatives are other augmented states of the same positive, into ψ only);
    /// `ours` (I_BO + I_NCE − λ·I_CLUB with every gradient: degenerate, since I_NCE − I_CLUB
    /// ignores the positives, so L_va goes flat and ViSA becomes CRL); `literal` (eq. 14 as
    /// printed: divergent, unbounded in the logits' scale). `--safe-sign` is its old name.
    #[arg(long, alias = "safe-sign", value_name = "OBJECTIVE")]
    safe: Option<SafeObjective>,
    /// Augmented-state distribution: strong, weak, middle, random-time, random-goal, only-augment.
    #[arg(long, default_value = "strong", value_parser = parse_aug)]
    aug: Augmentation,
    /// Matrix-product precision of the learner updates: auto (bf16 where the CPU has Intel
    /// AMX, else f32), f32, or bf16 (inputs rounded to bfloat16, f32 sums; about twice as fast
    /// with AMX, emulated and slower without). The choice is stored in the run and kept by
    /// --resume. Acting, evaluation and the exported model always run in f32.
    #[arg(long, default_value = "auto", value_parser = parse_precision)]
    precision: Precision,
    /// Harmonics cos 2ᵏθ, sin 2ᵏθ (k = 1…K) of the valve angle added to the contrastive
    /// critic's inputs (the state's valve and every goal), for a critic that resolves goals
    /// finely; the actor's inputs and the exported model do not change. 0: the paper's critic.
    /// Default: 3 for the contrastive learners (visa, crl-cpc, crl-nce), else 0. With the claw's symmetry (on by default) the main
    /// job's success rose from 61–69 % to 70–81.5 % over three seeds (results/main-job).
    #[arg(long, value_name = "K")]
    angle_octaves: Option<usize>,
    /// Train on each sampled transition as it was collected only. By default each minibatch
    /// row is shown in one of the claw's three symmetric poses (fingers moved round by one,
    /// valve and goals turned by −120°, drawn per row): three times the scenes from the same
    /// env steps. The exported model is the same either way.
    #[arg(long)]
    no_symmetry: bool,
}

impl Args {
    fn config(&self) -> Result<TrainConfig> {
        let alpha = match self.alpha.as_str() {
            "auto" => None,
            v => Some(
                v.parse::<f32>()
                    .map_err(|_| anyhow::anyhow!("--alpha must be `auto` or a number, got `{v}`"))?,
            ),
        };
        if let (Some(safe), false) = (self.safe, self.algo == Algo::Visa) {
            bail!("--safe {safe} chooses ViSA's objective; --algo {} has none", self.algo);
        }
        let learner = LearnerConfig {
            gamma: self.gamma,
            batch: self.batch.unwrap_or(if self.algo == Algo::Visa { 128 } else { 256 }),
            hidden: self.hidden.clone(),
            critic_hidden: self.critic_hidden.clone(),
            repr: self.repr,
            lr_critic: self.lr_critic.unwrap_or(self.lr),
            lr_actor: self.lr_actor.unwrap_or(self.lr),
            lr_alpha: self.lr_alpha.unwrap_or(self.lr),
            alpha,
            target_entropy: self.target_entropy,
            random_goal_frac: self.random_goal_frac,
            lambda_club: self.lambda,
            lse_coef: self.lse_coef,
            safe: self.safe.unwrap_or(LearnerConfig::new(Algo::Visa).safe),
            aug: self.aug,
            precision: self.precision,
            angle_octaves: self
                .angle_octaves
                .unwrap_or(if self.algo.is_contrastive() { 3 } else { 0 }),
            symmetry: !self.no_symmetry,
            ..LearnerConfig::new(self.algo)
        };
        let mut c = TrainConfig::new(self.task, learner);
        c.random_dynamics = self.random_dynamics;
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
        c.seed = self.seed;
        c.envs = self.envs;
        c.warmup = self.warmup;
        c.utd = self.utd;
        c.eval_every = self.eval_every;
        c.checkpoint_every = self.checkpoint_every;
        c.eval_episodes = self.eval_episodes;
        c.buffer = self.buffer;
        c.validate()?;
        Ok(c)
    }
}

pub(crate) fn run(args: &Args) -> Result<()> {
    let mut run = match &args.resume {
        Some(dir) => {
            let mut run = run::Run::resume(dir)?;
            if let Some(n) = args.env_steps {
                run.set_env_steps(n)?;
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
            let config = args.config()?;
            let out = args
                .out
                .clone()
                .unwrap_or_else(|| PathBuf::from(format!("runs/{}-{}-s{}", args.task, args.algo, args.seed)));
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
                config.learner.batch,
                config.utd
            );
            run::Run::create(config, &out)?
        }
    };
    let mut bar = Bar::new(run.state.config.env_steps, run.state.env_steps);
    let result = run.train(&mut bar);
    bar.bar.finish_and_clear();
    result?;
    let dir = run.dir().to_path_buf();
    let curve = dir.join("curve.png");
    visa_train::report::plot::curves(std::slice::from_ref(&dir), &curve).context("draw the learning curve")?;
    let task = run.state.config.task()?;
    let model = visa_train::run::export::model_bytes(&run.state.agent, task, DType::F32)?;
    std::fs::write(dir.join("policy.visa"), model).context("write policy.visa")?;
    if let Some(e) = run.state.last_eval {
        println!(
            "final: success {:.1}% (unit circle {:.1}%), final error {:.3} rad over {} episodes; {} env steps, {} updates",
            100.0 * e.success,
            100.0 * e.success_unit_circle,
            e.final_error,
            e.episodes,
            run.state.env_steps,
            run.state.agent.updates()
        );
    }
    println!(
        "wrote {}, {} and {}",
        dir.join("metrics.csv").display(),
        curve.display(),
        dir.join("policy.visa").display()
    );
    Ok(())
}
