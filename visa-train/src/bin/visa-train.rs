//! `visa-train`: train and check D'Claw policies offline.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use dclaw_sim::{EnvConfig, Task};
use visa_runtime::contract::ActorInput;
use visa_runtime::model::DType;
use visa_train::agent::{Algo, LearnerConfig, SafeObjective};
use visa_train::energy::Energy;
use visa_train::gemm::Precision;
use visa_train::replay::Augmentation;
use visa_train::train::{self, TrainConfig};
use visa_train::{bench, render, simcheck};

#[derive(Parser, Debug)]
#[command(
    name = "visa-train",
    version,
    about = "Offline ViSA / CRL training for the ROBEL D'Claw, and the simulator's checks",
    long_about = "Offline ViSA / CRL training for the ROBEL D'Claw, and the simulator's checks.\n\n\
                  Tasks: dclaw-turn-fixed, dclaw-turn-random, dclaw-turn-uniform, dclaw-screw-fixed, dclaw-screw-random.\n\
                  Learners: visa, crl-cpc, crl-nce, c-learning, gcbc."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Train a goal-conditioned policy in simulation.
    ///
    /// With no arguments: ViSA on dclaw-turn-uniform for 1.2M env steps into
    /// runs/dclaw-turn-uniform-visa-s0 (about 16 minutes on two cores with AMX bf16 products;
    /// f32 machines take longer), with three hidden layers of 256 in every network, its
    /// critic trained on the claw's three symmetric poses of every transition and fed three
    /// angle octaves (--hidden 256,256, --no-symmetry and --angle-octaves 0 give the
    /// paper's learner).
    /// Writes DIR/config.json, DIR/metrics.csv (one row per evaluation), DIR/curve.png and
    /// DIR/checkpoint.bin (networks, optimisers, RNG and replay buffer; `--resume DIR`
    /// continues it exactly), and DIR/policy.visa, the exported actor.
    Train(Box<TrainArgs>),
    /// Evaluate a run's deterministic policy: success rate and final angle error.
    Eval {
        /// Run directory (holds checkpoint.bin).
        dir: PathBuf,
        /// Episodes.
        #[arg(long, default_value_t = 50)]
        episodes: usize,
        /// Task (default: the run's own).
        #[arg(long)]
        task: Option<Task>,
        /// Draw new dynamics at each reset.
        #[arg(long)]
        random_dynamics: bool,
        /// Seed of the evaluation episodes.
        #[arg(long, default_value_t = 12345)]
        seed: u64,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
        /// Also write one CSV row per episode (start angle, goal, initial and final error,
        /// success), to see where the policy fails.
        #[arg(long, value_name = "FILE")]
        episodes_csv: Option<PathBuf>,
    },
    /// Continue a run offline on the robot's own rollouts (visa-runtime MCAP logs).
    ///
    /// Reads the logs (files cut short by a crash included), checks them against the run's
    /// observation layout and joint order, skips corrupt files and episodes with a warning,
    /// runs offline ViSA or CRL updates mixed with the run's simulated replay, and writes a new
    /// run: checkpoint, policy.visa and finetune.json with a before/after offline metric on
    /// held-out log episodes (critic accuracy and the actor's log-likelihood of logged actions).
    Finetune {
        /// Runtime logs.
        #[arg(required = true)]
        logs: Vec<PathBuf>,
        /// The run to continue.
        #[arg(long)]
        from: PathBuf,
        /// Where to write the fine-tuned run.
        #[arg(long)]
        out: PathBuf,
        /// Learner to continue as: visa or crl-cpc (default: the run's own).
        #[arg(long)]
        algo: Option<Algo>,
        /// Weight of a behaviour-cloning term on the logged actions.
        #[arg(long, default_value_t = 0.0)]
        bc: f32,
        /// Gradient updates.
        #[arg(long, default_value_t = 2000)]
        updates: u64,
        /// Fraction of each batch from the run's simulated replay.
        #[arg(long, default_value_t = 0.5)]
        sim_mix: f64,
        /// Fraction of log episodes held out for the before/after metric.
        #[arg(long, default_value_t = 0.2)]
        holdout: f64,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Reproduce one of the paper's figures: trains the runs it needs (resuming unfinished
    /// ones), then writes CSV data, PNG plots (mean over seeds, ±1 std band) and summary.md.
    ///
    /// Names: robot-tasks (Fig. 4), gamma-sweep (Fig. 5), augmentation (Fig. 6), sign (the
    /// five --safe readings on Screw), embedding (Fig. 7c), mi-estimation (the estimator study of
    /// algorithm.md: every objective on three Gaussians with analytic D, J and U).
    Experiment {
        /// Which experiment.
        name: String,
        /// Seeds per configuration.
        #[arg(long, default_value_t = 3)]
        seeds: u64,
        /// Environment steps per run.
        #[arg(long, default_value_t = 100_000)]
        env_steps: u64,
        /// Output directory (default: results/<name>).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Toy networks and batches, for smoke runs.
        #[arg(long)]
        tiny: bool,
    },
    /// Overlay learning curves of runs: success against env steps, runs that differ only in
    /// seed merged into a mean with a ±1 std band.
    Curves {
        /// Run directories (each holds config.json and metrics.csv).
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
    },
    /// Plot a column of a CSV file against another, one line per value of a label column
    /// (with --band: mean and ±1 std band over rows sharing x), e.g. the sim-to-real rounds.
    PlotCsv {
        /// The CSV file (with a header).
        csv: PathBuf,
        /// x column.
        #[arg(long)]
        x: String,
        /// y column.
        #[arg(long)]
        y: String,
        /// Column whose values make separate lines.
        #[arg(long)]
        label: Option<String>,
        /// Average rows that share x (per line), with a ±1 std band.
        #[arg(long)]
        band: bool,
        /// Title.
        #[arg(long, default_value = "")]
        title: String,
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
    },
    /// Write a run's actor as the runtime's compact postcard model.
    ///
    /// Reports the action error of f16 and int8 weights against f32 on the run's replayed states.
    Export {
        /// Run directory (holds checkpoint.bin).
        dir: PathBuf,
        /// Output model file.
        #[arg(long)]
        out: PathBuf,
        /// Weight storage: f32, f16 or int8.
        #[arg(long, default_value = "f32")]
        dtype: String,
    },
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
        /// Matrix-product precision: auto (bf16 where the CPU has Intel AMX, else f32), f32, or
        /// bf16 (inputs rounded to bfloat16, f32 sums; emulated, and slower, without AMX).
        #[arg(long, default_value = "auto", value_parser = parse_precision)]
        precision: Precision,
        /// The contrastive critic's energy: dot (the paper's) or l2.
        #[arg(long, default_value = "dot")]
        energy: Energy,
        /// Layer-normalise the critics' hidden layers, as `train --critic-layer-norm`.
        #[arg(long)]
        critic_layer_norm: bool,
        /// ViSA's objective, as `train --safe` (default: train's). `factorcl` and `conditional`
        /// add work (`visa-train/PERF.md`).
        #[arg(long, value_name = "OBJECTIVE")]
        safe: Option<SafeObjective>,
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

/// `visa-train train` settings; every learner setting of `algorithm.md` has a flag.
#[derive(clap::Args, Debug)]
struct TrainArgs {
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
    /// Of those, how many act with the policy's mean action instead of sampling, so the
    /// critic also learns from noise-free rollouts. 0: all sample.
    #[arg(long, default_value_t = 0)]
    greedy_envs: usize,
    /// Control steps per collected episode (default: the task's, Turn 40 and Screw 80).
    /// Longer collection episodes give hindsight goals farther away and longer stays at a
    /// reached angle; evaluation always runs the task's own episodes.
    #[arg(long, value_name = "STEPS")]
    train_horizon: Option<usize>,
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
    /// Default: 3 for the contrastive learners (visa, crl-cpc, crl-nce) unless
    /// --angle-harmonics is given, else 0. With the claw's symmetry (on by default) the main
    /// job's success rose from 61–69 % to 70–81.5 % over three seeds (results/main-job).
    #[arg(long, value_name = "K")]
    angle_octaves: Option<usize>,
    /// Every integer harmonic cos mθ, sin mθ (m = 2…N) of the valve angle instead of the
    /// octaves: the odd ones keep goals half a turn away distinct from the start, which the
    /// octaves (all even) do not. 0: none. Like --angle-octaves, the critic's inputs only.
    #[arg(long, default_value_t = 0)]
    angle_harmonics: usize,
    /// The actor's input: absolute ([state, goal], the paper's) or relative (also
    /// cos(θ_g − θ), sin(θ_g − θ): the goal seen from the valve). The exported model records
    /// the choice and visa-runtime builds the same row.
    #[arg(long, default_value = "absolute", value_parser = parse_actor_input)]
    actor_input: ActorInput,
    /// Fraction of each minibatch (0 to 0.5) drawn as near twins of other rows: from other
    /// episodes, with positive goals close to theirs (the nearest of 32 draws, about 0.1 rad
    /// away), so the contrastive critic must tell near goals apart. 0: the paper's sampling.
    #[arg(long, default_value_t = 0.0)]
    near_negatives: f32,
    /// The contrastive critic's energy: dot (ψ(s,a)ᵀφ(g), the paper's) or l2 (−‖ψ(s,a) −
    /// φ(g)‖, JaxGCRL's), for visa, crl-cpc and crl-nce.
    #[arg(long, default_value = "dot")]
    energy: Energy,
    /// Layer-normalise the critics' hidden layers (before each ReLU), as OGBench's and
    /// JaxGCRL's contrastive critics do. The actor and the exported model are unchanged.
    #[arg(long)]
    critic_layer_norm: bool,
    /// Train on each sampled transition as it was collected only. By default each minibatch
    /// row is shown in one of the claw's three symmetric poses (fingers moved round by one,
    /// valve and goals turned by −120°, drawn per row): three times the scenes from the same
    /// env steps. The exported model is the same either way.
    #[arg(long)]
    no_symmetry: bool,
    /// Also show each minibatch row mirrored, with probability ½: the claw's mirror across
    /// the plane through finger 2 (fingers 0 and 1 swapped, base joints negated, valve and
    /// goals from θ to −θ), so that each clockwise turn collected also teaches the
    /// anticlockwise one. With the symmetry, the rows are spread over all six poses.
    #[arg(long)]
    mirror: bool,
    /// Also shift each minibatch row's valve and goals by a whole spoke (+2π/3 times 0, 1
    /// or 2, drawn per row), the fingers left in place: the valve's three spokes are
    /// identical, so the scene and the task are the same, and each collected transition
    /// also teaches the valve two spokes on. Combines with the symmetry and the mirror.
    #[arg(long)]
    spokes: bool,
}

fn parse_precision(s: &str) -> Result<Precision, String> {
    match s {
        "auto" => Ok(visa_train::gemm::fastest()),
        other => other
            .parse()
            .map_err(|_: String| format!("unknown precision `{other}` (expected auto, f32 or bf16)")),
    }
}

fn parse_actor_input(s: &str) -> Result<ActorInput, String> {
    match s {
        "absolute" => Ok(ActorInput::Absolute),
        "relative" => Ok(ActorInput::Relative),
        other => Err(format!(
            "unknown --actor-input `{other}` (expected absolute or relative)"
        )),
    }
}

fn parse_aug(s: &str) -> Result<Augmentation, String> {
    Augmentation::from_name(s).ok_or_else(|| {
        format!(
            "unknown --aug `{s}`: expected one of {}",
            Augmentation::NAMES.join(", ")
        )
    })
}

impl TrainArgs {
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
                .unwrap_or(if self.algo.is_contrastive() && self.angle_harmonics == 0 {
                    3
                } else {
                    0
                }),
            angle_harmonics: self.angle_harmonics,
            actor_input: self.actor_input,
            near_negatives: self.near_negatives,
            energy: self.energy,
            critic_layer_norm: self.critic_layer_norm,
            symmetry: !self.no_symmetry,
            mirror: self.mirror,
            spokes: self.spokes,
            ..LearnerConfig::new(self.algo)
        };
        let mut c = TrainConfig::new(self.task, learner);
        c.random_dynamics = self.random_dynamics;
        if let Some(path) = &self.plant {
            let calib = calib::Calibration::load(path).with_context(|| format!("--plant {}", path.display()))?;
            c.plant = Some(train::Plant::from_calibration(&calib).with_context(|| {
                format!(
                    "--plant {}: the file has no [plant] block (run visa-calib sysid)",
                    path.display()
                )
            })?);
        }
        c.env_steps = self.env_steps.unwrap_or(c.env_steps);
        c.seed = self.seed;
        c.envs = self.envs;
        c.greedy_envs = self.greedy_envs;
        c.train_horizon = self.train_horizon;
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

/// The progress bar: env steps, updates/s, last evaluation and losses; one line per evaluation.
struct Bar {
    bar: indicatif::ProgressBar,
    last_eval: String,
}

/// A progress bar counting `unit`s, with elapsed time and an estimate of the time left.
fn progress_bar(total: u64, unit: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template(&format!(
            "{{elapsed_precise}} [{{wide_bar}}] {{pos}}/{{len}} {unit} ({{eta}} left) {{msg}}"
        ))
        .expect("template")
        .progress_chars("=> "),
    );
    bar
}

impl Bar {
    fn new(total: u64, done: u64) -> Bar {
        let bar = progress_bar(total, "env steps");
        bar.set_position(done);
        Bar {
            bar,
            last_eval: "eval –".into(),
        }
    }
}

impl train::Progress for Bar {
    fn iteration(&mut self, env_steps: u64, _: u64, ups: f64, s: &visa_train::agent::UpdateStats) {
        self.bar.set_position(env_steps);
        self.bar.set_message(format!(
            "| {ups:.0} upd/s | {} | critic {:.3} actor {:.3} α {:.3}",
            self.last_eval, s.critic_loss, s.actor_loss, s.alpha
        ));
    }

    fn evaluation(&mut self, row: &train::MetricsRow) {
        self.last_eval = format!("eval {:.0}%", 100.0 * row.eval.success);
        self.bar.println(format!(
            "env steps {:>8}  updates {:>8}  {:>6.0} s  success {:>5.1}% (unit circle {:>5.1}%)  final error {:.3} rad  critic acc {:.2}",
            row.env_steps,
            row.updates,
            row.wall_s,
            100.0 * row.eval.success,
            100.0 * row.eval.success_unit_circle,
            row.eval.final_error,
            row.stats.accuracy
        ));
    }
}

/// The experiment's bar: one run's env steps placed after the runs before it, so the ETA
/// covers the whole experiment.
struct ExperimentBar {
    inner: Bar,
    offset: std::rc::Rc<std::cell::Cell<u64>>,
}

impl train::Progress for ExperimentBar {
    fn iteration(&mut self, env_steps: u64, total: u64, ups: f64, s: &visa_train::agent::UpdateStats) {
        self.inner.iteration(self.offset.get() + env_steps, total, ups, s);
    }

    fn evaluation(&mut self, row: &train::MetricsRow) {
        self.inner.evaluation(row);
    }
}

fn train_command(args: &TrainArgs) -> Result<()> {
    let mut run = match &args.resume {
        Some(dir) => {
            let mut run = train::Run::resume(dir)?;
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
                Precision::F32 => format!("f32 on {}", visa_train::gemm::f32_backend()),
                Precision::Bf16 => format!("bf16 on {}", visa_train::gemm::bf16_backend()),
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
            train::Run::create(config, &out)?
        }
    };
    let mut bar = Bar::new(run.state.config.env_steps, run.state.env_steps);
    let result = run.train(&mut bar);
    bar.bar.finish_and_clear();
    result?;
    let dir = run.dir().to_path_buf();
    let curve = dir.join("curve.png");
    visa_train::plot::curves(std::slice::from_ref(&dir), &curve).context("draw the learning curve")?;
    let task = run.state.config.task()?;
    let model = visa_train::export::model_bytes(&run.state.agent, task, DType::F32)?;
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

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Train(args) => train_command(&args),
        Command::Eval {
            dir,
            episodes,
            task,
            random_dynamics,
            seed,
            json,
            episodes_csv,
        } => {
            if episodes == 0 {
                bail!("--episodes must be at least 1");
            }
            let ck = train::Checkpoint::load(&dir)?;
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
            let outcomes = train::evaluate_episodes(&ck.agent, env, episodes, seed)?;
            if let Some(path) = episodes_csv {
                write_episodes_csv(&path, &outcomes)?;
            }
            let e = train::Evaluation::of(&outcomes);
            let bins = train::Evaluation::by_distance(&outcomes);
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
        Command::Finetune {
            logs,
            from,
            out,
            algo,
            bc,
            updates,
            sim_mix,
            holdout,
            seed,
        } => {
            let config = visa_train::finetune::FinetuneConfig {
                algo,
                bc,
                updates,
                sim_mix,
                holdout,
                seed,
            };
            let bar = progress_bar(updates, "updates");
            struct P(indicatif::ProgressBar);
            impl visa_train::finetune::FinetuneProgress for P {
                fn update(&mut self, done: u64, _: u64, critic_loss: f32) {
                    self.0.set_position(done);
                    if done.is_multiple_of(50) {
                        self.0.set_message(format!("critic {critic_loss:.3}"));
                    }
                }
            }
            let mut p = P(bar);
            let result = visa_train::finetune::finetune(&logs, &from, &out, config, &mut p);
            p.0.finish_and_clear();
            let (ck, report) = result?;
            for w in &report.warnings {
                eprintln!("warning: {w}");
            }
            let task = ck.config.task()?;
            let model = visa_train::export::model_bytes(&ck.agent, task, DType::F32)?;
            std::fs::write(out.join("policy.visa"), model).context("write policy.visa")?;
            println!(
                "fine-tuned on {} episodes from {} of {} files ({} held out); batches of {} logged + {} simulated rows",
                report.episodes_train,
                report.files_used,
                report.files.len(),
                report.episodes_holdout,
                report.rows_log,
                report.rows_sim
            );
            if report.episodes_holdout > 0 {
                let (b, a) = (report.before, report.after);
                let accuracy = if a.accuracy_rows >= 2 {
                    format!(
                        "critic accuracy {:.3} -> {:.3} (batch {}, chance {:.3}); ",
                        b.critic_accuracy,
                        a.critic_accuracy,
                        a.accuracy_rows,
                        1.0 / a.accuracy_rows as f64
                    )
                } else {
                    "critic accuracy n/a (fewer than 2 held-out episodes); ".to_string()
                };
                println!(
                    "held-out logs: {accuracy}log-likelihood of logged actions {:.3} -> {:.3}",
                    b.log_likelihood, a.log_likelihood
                );
            }
            println!(
                "wrote {}, {} and {}",
                out.join("checkpoint.bin").display(),
                out.join("policy.visa").display(),
                out.join("finetune.json").display()
            );
            Ok(())
        }
        Command::Experiment {
            name,
            seeds,
            env_steps,
            out,
            tiny,
        } => {
            if seeds == 0 || env_steps == 0 {
                bail!("--seeds and --env-steps must be at least 1");
            }
            let out = out.unwrap_or_else(|| PathBuf::from("results").join(&name));
            let scale = visa_train::experiment::Scale { env_steps, seeds, tiny };
            let planned = visa_train::experiment::plan(&name, &out, scale)?;
            let total: u64 = planned.iter().map(|p| p.config.env_steps).sum();
            let offset = std::rc::Rc::new(std::cell::Cell::new(0u64));
            let mut bar = ExperimentBar {
                inner: Bar::new(total.max(1), 0),
                offset: offset.clone(),
            };
            let mut starts = Vec::new();
            let mut sum = 0;
            for p in &planned {
                starts.push((p.dir.clone(), sum));
                sum += p.config.env_steps;
            }
            let result = visa_train::experiment::run_experiment(&name, &out, scale, &mut bar, |p| {
                offset.set(starts.iter().find(|(d, _)| *d == p.dir).map_or(0, |(_, o)| *o));
                eprintln!(
                    "run {}: {} seed {} on {}",
                    p.dir.display(),
                    p.label,
                    p.config.seed,
                    p.config.task
                );
            });
            bar.inner.bar.finish_and_clear();
            for f in result? {
                println!("wrote {}", f.display());
            }
            Ok(())
        }
        Command::PlotCsv {
            csv,
            x,
            y,
            label,
            band,
            title,
            out,
        } => {
            visa_train::plot::csv_plot(&csv, &x, &y, label.as_deref(), band, &title, &out)?;
            println!("wrote {}", out.display());
            Ok(())
        }
        Command::Curves { dirs, out } => {
            visa_train::plot::curves(&dirs, &out)?;
            println!("wrote {}", out.display());
            Ok(())
        }
        Command::Export { dir, out, dtype } => {
            let dtype = match dtype.as_str() {
                "f32" => DType::F32,
                "f16" => DType::F16,
                "int8" | "i8" => DType::I8,
                other => bail!("unknown --dtype `{other}`: expected f32, f16 or int8"),
            };
            let ck = train::Checkpoint::load(&dir)?;
            let task = ck.config.task()?;
            let reference = visa_train::export::model_bytes(&ck.agent, task, DType::F32)?;
            let bytes = visa_train::export::model_bytes(&ck.agent, task, dtype)?;
            std::fs::write(&out, &bytes).with_context(|| format!("write {}", out.display()))?;
            println!(
                "wrote {} ({} bytes, {dtype:?} weights, task {task})",
                out.display(),
                bytes.len()
            );
            let inputs = ck.buffer.sample_inputs(2000, ck.config.seed);
            if inputs.is_empty() {
                println!("the run's buffer is empty: no states to measure the reduced-precision error on");
            } else {
                for (name, d) in [("f16", DType::F16), ("int8", DType::I8)] {
                    let reduced = visa_train::export::model_bytes(&ck.agent, task, d)?;
                    let (max, mean) = visa_train::export::action_error(&reference, &reduced, &inputs)?;
                    println!(
                        "{name} weights: {} bytes, action error vs f32 on {} replayed states: max {max:.2e}, mean {mean:.2e}",
                        reduced.len(),
                        inputs.len()
                    );
                }
            }
            Ok(())
        }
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
            precision,
            energy,
            critic_layer_norm,
            safe,
            json,
        } => {
            if !(seconds > 0.0 && seconds <= 600.0) {
                bail!("--seconds must be in (0, 600]");
            }
            let threads = threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads.max(1)).build()?;
            if let (Some(safe), false) = (safe, algo == Algo::Visa) {
                bail!("--safe {safe} chooses ViSA's objective; --algo {algo} has none");
            }
            let defaults = visa_train::agent::LearnerConfig::new(algo);
            let config = visa_train::agent::LearnerConfig {
                batch,
                precision,
                energy,
                critic_layer_norm,
                safe: safe.unwrap_or(defaults.safe),
                ..defaults
            };
            config.validate()?;
            match precision {
                Precision::F32 => println!("f32 products: {}", visa_train::gemm::f32_backend()),
                Precision::Bf16 => println!("bf16 products: {}", visa_train::gemm::bf16_backend()),
            }
            let macs = bench::macs_per_row(&config) * batch as f64;
            let config_safe = (algo == Algo::Visa).then(|| config.safe.name());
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
                    serde_json::json!({"algo": algo.name(), "batch": batch, "threads": threads, "precision": precision.name(), "energy": energy.name(), "critic_layer_norm": critic_layer_norm, "safe": config_safe, "updates_per_s": ups})
                );
            } else {
                println!("{algo} batch {batch} {precision}: {ups:.1} updates/s");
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

/// One row per evaluated episode; angles in radians, errors wrapped to [0, π].
fn write_episodes_csv(path: &Path, outcomes: &[train::Outcome]) -> Result<()> {
    let mut out = String::from(
        "seed,start_rad,goal_start_rad,goal_final_rad,start_error_rad,final_error_rad,success,success_unit_circle,diverged,final_rad,distance_bin\n",
    );
    for o in outcomes {
        out.push_str(&format!(
            "{},{:.5},{:.5},{:.5},{:.5},{:.5},{},{},{},{:.5},{}\n",
            o.seed,
            o.start,
            o.goal_start,
            o.goal_final,
            o.goal_distance(),
            o.final_error,
            o.success as u8,
            o.success_unit_circle as u8,
            o.diverged as u8,
            o.final_angle,
            o.distance_bin().name()
        ));
    }
    std::fs::write(path, out).with_context(|| format!("write {}", path.display()))
}
