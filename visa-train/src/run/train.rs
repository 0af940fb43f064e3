//! The training loop: parallel collection beside learning, periodic evaluation, metrics,
//! checkpoints that resume exactly.
//!
//! Each iteration collects whole episodes on every core with the actor as it stood at the start
//! of the iteration while the learner runs its updates on the buffer of the previous
//! iterations; the two join, and the new episodes enter the buffer. A fixed lag of one
//! iteration makes the concurrency deterministic, and iterations end on episode boundaries,
//! so a checkpoint (networks, optimisers, RNG, buffer, counters) continues bit for bit.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use dclaw_sim::{EnvConfig, Task};

use crate::env::{AnyTask, Sim};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::checkpoint::{Checkpoint, CHECKPOINT_FORMAT};
use super::collect::{run_episodes, Acting};
use super::eval::{evaluate, Evaluation};
use super::metrics::{metrics_column, parse_metrics, MetricsRow, Progress, METRICS_HEADER};
use crate::learners::{Agent, Batch, LearnerConfig, UpdateStats};
use crate::nn::gemm::Precision;
use crate::replay::{ClawTurn, ReplayBuffer, Row};

/// Everything that defines a run; stored in its checkpoint and `config.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Task name (`dclaw-turn-uniform`, …).
    pub task: String,
    /// Draw new dynamics at each reset.
    pub random_dynamics: bool,
    /// Environment steps to train for.
    pub env_steps: u64,
    /// Seed of networks, collection and evaluation.
    pub seed: u64,
    /// Environments collected in parallel per iteration.
    pub envs: usize,
    /// Random-action transitions before learning starts.
    pub warmup: u64,
    /// Gradient updates per environment step.
    pub utd: f64,
    /// Environment steps between evaluations.
    pub eval_every: u64,
    /// Environment steps between checkpoints (the run also checkpoints at its end). Each
    /// holds the replay buffer (130 MB at 1M transitions), so writing one at every
    /// evaluation cost the main job 6 % of its time.
    pub checkpoint_every: u64,
    /// Episodes per evaluation.
    pub eval_episodes: usize,
    /// Replay capacity, transitions.
    pub buffer: usize,
    /// The plant the simulator is centred on (`--plant`, from `visa-calib sysid`); `None`:
    /// ROBEL's nominal plant.
    pub plant: Option<Plant>,
    /// The sim-to-real gaps drawn at each reset (`--robust`, `--gaps`); none by default.
    #[serde(default)]
    pub gaps: dclaw_sim::Gaps,
    /// Every episode's fingers start at the reset pose (`--reset-pose`), where `visa-runtime`
    /// starts them on the robot, rather than where the task draws them (Turn draws them
    /// uniformly). The valve and goal are the task's draw either way. False by default.
    #[serde(default)]
    pub reset_pose: bool,
    /// The learner.
    pub learner: LearnerConfig,
}

/// Identified plant parameters, resolved (see `dclaw_sim::PlantCentre`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Plant {
    /// Servo position gain, N·m/rad.
    pub kp: f64,
    /// Valve hinge damping, N·m·s/rad.
    pub valve_damping: f64,
    /// Valve hinge friction, N·m.
    pub valve_friction: f64,
    /// Servo dead time, s. (Defaulted in JSON, so the `config.json` of a run from before it
    /// still reads as a run's settings; postcard encodes it always.)
    #[serde(default)]
    pub delay: f64,
}

impl Plant {
    /// The plant block of a `calib` file; parameters it leaves out stay ROBEL's.
    pub fn from_calibration(c: &calib::Calibration) -> Option<Plant> {
        c.plant.as_ref().map(|p| dclaw_sim::PlantCentre::from_plant(p).into())
    }

    /// The simulator's centre.
    pub fn centre(&self) -> dclaw_sim::PlantCentre {
        dclaw_sim::PlantCentre {
            kp: self.kp,
            valve_damping: self.valve_damping,
            valve_friction: self.valve_friction,
            delay: self.delay,
        }
    }
}

impl From<dclaw_sim::PlantCentre> for Plant {
    fn from(c: dclaw_sim::PlantCentre) -> Plant {
        Plant {
            kp: c.kp,
            valve_damping: c.valve_damping,
            valve_friction: c.valve_friction,
            delay: c.delay,
        }
    }
}

impl TrainConfig {
    /// Defaults for `task` and `learner`.
    pub fn new(task: impl Into<AnyTask>, learner: LearnerConfig) -> TrainConfig {
        TrainConfig {
            task: task.into().name().to_string(),
            random_dynamics: false,
            // The main job's: with the deeper networks (`train --hidden`) its success plateaus
            // from about 0.9M steps on, and 1.2M fit 20 minutes with room (results/main-job).
            env_steps: 1_200_000,
            seed: 0,
            envs: 16,
            warmup: 10_000,
            // Simulated steps are cheap and updates dear: at 0.25 the main job (f32, 400k steps)
            // reached 37 % in 11 min against 22 % in 16 min at 0.5 (README).
            utd: 0.25,
            eval_every: 10_000,
            checkpoint_every: 100_000,
            eval_episodes: 20,
            buffer: 1_000_000,
            plant: None,
            gaps: dclaw_sim::Gaps::NONE,
            reset_pose: false,
            learner,
        }
    }

    /// The main job: ViSA on `dclaw-turn-uniform` with [`LearnerConfig::main_job`], what
    /// `visa-train train` runs with no arguments.
    pub fn main_job() -> TrainConfig {
        TrainConfig::new(Task::TurnUniform, LearnerConfig::main_job(crate::learners::Algo::Visa))
    }

    /// The claw task, parsed; an error for a Fetch run.
    pub fn task(&self) -> Result<Task> {
        match self.any_task()? {
            AnyTask::Claw(t) => Ok(t),
            AnyTask::Fetch(t) => bail!("{t} is a Fetch task: this needs a claw run"),
        }
    }

    /// The task, parsed: the claw's or Fetch's.
    pub fn any_task(&self) -> Result<AnyTask> {
        self.task.parse::<AnyTask>().map_err(|e| anyhow::anyhow!("{e}"))
    }

    /// The environment the run collects and is evaluated in. The claw's plant, gaps and
    /// random dynamics have no Fetch counterpart, and are refused there.
    pub fn sim(&self) -> Result<Sim> {
        match self.any_task()? {
            AnyTask::Claw(_) => Ok(Sim::Claw(self.env()?)),
            AnyTask::Fetch(t) => {
                if self.random_dynamics || self.plant.is_some() || self.gaps != dclaw_sim::Gaps::NONE || self.reset_pose
                {
                    bail!(
                        "--random-dynamics, --plant, --robust, --gaps and --reset-pose are the claw's; {t} takes none of them"
                    );
                }
                Ok(Sim::Fetch(t))
            }
        }
    }

    /// The claw's simulator as the run sets it up; an error for a Fetch run.
    pub fn env(&self) -> Result<EnvConfig> {
        let plant = self.plant.map_or_else(dclaw_sim::PlantCentre::default, |p| p.centre());
        Ok(EnvConfig {
            random_dynamics: self.random_dynamics,
            plant,
            gaps: self.gaps,
            finger_start: self.reset_pose.then_some(visa_runtime::contract::RESET_POSE),
            ..EnvConfig::new(self.task()?)
        })
    }

    /// Checks settings that would otherwise fail deep inside the loop.
    pub fn validate(&self) -> Result<()> {
        let sim = self.sim()?;
        self.learner.validate()?;
        if self.learner.dims != sim.dims() {
            bail!(
                "the learner is sized for {:?}, and {} has {:?}",
                self.learner.dims,
                self.task,
                sim.dims()
            );
        }
        if !(self.utd > 0.0 && self.utd.is_finite()) {
            bail!("--utd must be positive, got {}", self.utd);
        }
        if self.envs == 0 || self.eval_episodes == 0 {
            bail!("--envs and --eval-episodes must be at least 1");
        }
        if self.eval_every == 0 || self.checkpoint_every == 0 {
            bail!("--eval-every and --checkpoint-every must be at least 1");
        }
        if let Some(p) = self.plant {
            if !(p.kp > 0.0 && p.valve_damping >= 0.0 && p.valve_friction >= 0.0 && p.kp.is_finite()) {
                bail!("the plant's kp must be positive and its valve damping and friction non-negative: {p:?}");
            }
            if p.delay.is_nan() || p.delay < 0.0 {
                bail!("the plant's dead time must be non-negative: {p:?}");
            }
            self.env()?.plant.check().map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        self.gaps.check().map_err(|e| anyhow::anyhow!("{e}"))?;
        if (self.buffer as u64) < self.warmup {
            bail!("--buffer ({}) must hold the warm-up ({})", self.buffer, self.warmup);
        }
        Ok(())
    }
}

/// Writes `DIR/config.json`, the run's settings as people and `curves` read them.
fn write_config(dir: &Path, config: &TrainConfig) -> Result<()> {
    let path = dir.join("config.json");
    fs::write(&path, serde_json::to_string_pretty(config)?).with_context(|| format!("write {}", path.display()))
}

/// The file a warm-started run (`Run::init_from`) keeps its origin in.
pub const INIT_FROM_FILE: &str = "init-from.json";

/// Where a warm-started run began (`DIR/init-from.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InitFrom {
    /// The source run's directory, as given.
    pub from: String,
    /// The source's env steps when it was taken.
    pub from_env_steps: u64,
    /// The source's gradient updates when it was taken.
    pub from_updates: u64,
    /// The content hashes of the source's models and their ancestors (`finetune::lineage`).
    pub lineage: Vec<String>,
}

/// A run in progress: its state and directory.
pub struct Run {
    /// The state a checkpoint holds.
    pub state: Checkpoint,
    dir: PathBuf,
    started: Instant,
    wall_before: f64,
}

impl Run {
    /// A fresh run writing into `dir` (created; refused if it already holds a run).
    pub fn create(config: TrainConfig, dir: &Path) -> Result<Run> {
        config.validate()?;
        if dir.join("checkpoint.bin").exists() {
            bail!(
                "{} already holds a run: use --resume {} to continue it, or choose another --out",
                dir.display(),
                dir.display()
            );
        }
        fs::create_dir_all(dir).with_context(|| format!("create {}", dir.display()))?;
        write_config(dir, &config)?;
        fs::write(dir.join("metrics.csv"), format!("{METRICS_HEADER}\n"))
            .with_context(|| format!("write {}", dir.join("metrics.csv").display()))?;
        let agent = Agent::new(config.learner.clone(), config.seed);
        let buffer = ReplayBuffer::new(config.buffer);
        Ok(Run {
            state: Checkpoint {
                format: CHECKPOINT_FORMAT.to_string(),
                config,
                agent,
                buffer,
                env_steps: 0,
                episodes: 0,
                iteration: 0,
                last_eval: None,
            },
            dir: dir.to_path_buf(),
            started: Instant::now(),
            wall_before: 0.0,
        })
    }

    /// A fresh run in `dir` that starts from the learner of the finished run in `source`
    /// (`train --init-from`): its networks, optimisers and learner RNG, and so its learner
    /// settings (`config.learner` must be them, bar the precision), with an empty replay
    /// buffer collected in `config`'s simulator, by that learner's actor from the first
    /// step. This adapts a pre-trained policy to another plant (`--plant` from
    /// `visa-calib sysid`) in a fraction of a run from scratch; the source's buffer stays
    /// behind, since its futures follow the other plant's dynamics. Writes
    /// `DIR/init-from.json`, which names the source and carries its model lineage, so that
    /// `finetune` accepts robot logs recorded by the source's exports too.
    pub fn init_from(source_dir: &Path, source: Checkpoint, config: TrainConfig, dir: &Path) -> Result<Run> {
        let mut wanted = config.learner.clone();
        wanted.precision = source.config.learner.precision;
        if wanted != source.config.learner {
            bail!(
                "--init-from {}: the learner settings differ from the run's own; a warm start keeps them",
                source_dir.display()
            );
        }
        let family = |c: &TrainConfig| -> Result<Option<visa_runtime::contract::TaskKind>> {
            Ok(match c.any_task()? {
                AnyTask::Claw(t) => Some(t.kind()),
                AnyTask::Fetch(_) => None,
            })
        };
        if family(&config)? != family(&source.config)? || config.learner.dims != source.config.learner.dims {
            bail!(
                "--init-from {}: a {} run cannot start a {} run (another task family)",
                source_dir.display(),
                source.config.task,
                config.task
            );
        }
        let lineage = super::finetune::lineage(&source, source_dir)?;
        let mut run = Run::create(config, dir)?;
        let mut agent = source.agent;
        agent.config.precision = run.state.config.learner.precision;
        run.state.agent = agent;
        let record = InitFrom {
            from: source_dir.display().to_string(),
            from_env_steps: source.env_steps,
            from_updates: run.state.agent.updates(),
            lineage,
        };
        let path = dir.join(INIT_FROM_FILE);
        fs::write(&path, serde_json::to_string_pretty(&record)?)
            .with_context(|| format!("write {}", path.display()))?;
        Ok(run)
    }

    /// Continues the run in `dir`; metrics rows written after its checkpoint are dropped, so
    /// the CSV matches the resumed state.
    pub fn resume(dir: &Path) -> Result<Run> {
        let state = Checkpoint::load(dir)?;
        // One read; a damaged metrics.csv is an error, never silently replaced.
        let path = dir.join("metrics.csv");
        let text = fs::read_to_string(&path).with_context(|| format!("read {}", path.display()))?;
        let rows = parse_metrics(&text, &path)?;
        let wall_col = metrics_column("wall_s").expect("wall_s column");
        // Rows are in env-step order: keep those the checkpoint already covers.
        let kept = rows.iter().take_while(|r| r[0] as u64 <= state.env_steps).count();
        let mut csv = format!("{METRICS_HEADER}\n");
        for line in text.lines().skip(1).take(kept) {
            csv.push_str(line);
            csv.push('\n');
        }
        fs::write(&path, csv).with_context(|| format!("rewrite {}", path.display()))?;
        Ok(Run {
            wall_before: rows[..kept].last().map_or(0.0, |r| r[wall_col]),
            state,
            dir: dir.to_path_buf(),
            started: Instant::now(),
        })
    }

    /// Moves the run's end to `n` env steps (a longer or shorter `--resume`), and rewrites
    /// `config.json` so that the file keeps describing the run its metrics come from.
    pub fn set_env_steps(&mut self, n: u64) -> Result<()> {
        self.state.config.env_steps = n;
        write_config(&self.dir, &self.state.config)
    }

    /// Moves the rest of the run to products at `precision` (`train --resume --precision`,
    /// e.g. onto a machine without AMX): the weights, optimisers and buffer carry on, the
    /// numbers from here differ by the rounding. Rewrites `config.json` to say so.
    pub fn set_precision(&mut self, precision: Precision) -> Result<()> {
        self.state.config.learner.precision = precision;
        self.state.agent.config.precision = precision;
        write_config(&self.dir, &self.state.config)
    }

    /// The run directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn seeds(&self, n: usize) -> Vec<u64> {
        let base = self.state.config.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        (0..n as u64).map(|i| base ^ (self.state.episodes + i)).collect()
    }

    /// Trains until `config.env_steps`, evaluating every `eval_every` steps and checkpointing
    /// every `checkpoint_every` steps and at the end.
    pub fn train(&mut self, progress: &mut dyn Progress) -> Result<()> {
        let cfg = self.state.config.clone();
        let env = cfg.sim()?;
        let ep_len = env.horizon() as u64;
        let mut stats_sum = UpdateStats::default();
        let mut stats_n = 0u64;
        let mut since_row = (Instant::now(), self.state.agent.updates());
        let mut last_train_success = 0.0;
        // The learner's own threads. bf16 products run on the tile unit that both vCPUs of a
        // core share, so a second learner thread gains nothing and takes the collector's core:
        // one thread trains 1.3× faster than two (60k-step runs, PERF.md); f32 updates gain
        // 1.1× from every core. Either way the results are identical.
        let learner_threads = match cfg.learner.precision {
            Precision::Bf16 => 1,
            Precision::F32 => rayon::current_num_threads(),
        };
        let learner_pool = rayon::ThreadPoolBuilder::new()
            .num_threads(learner_threads)
            .build()
            .context("start the learner's threads")?;
        while self.state.env_steps < cfg.env_steps {
            let remaining = cfg.env_steps - self.state.env_steps;
            let n_envs = (cfg.envs as u64).min(remaining.div_ceil(ep_len)).max(1) as usize;
            let seeds = self.seeds(n_envs);
            let learning =
                self.state.env_steps >= cfg.warmup && self.state.buffer.episodes() >= cfg.learner.sampling.batch;
            // Random actions only for a learner that has not learned yet: a warm-started run
            // (`init_from`) fills its warm-up with its own actor.
            let random = self.state.env_steps < cfg.warmup && self.state.agent.updates() == 0;
            let n_updates = if learning {
                (cfg.utd * (n_envs as u64 * ep_len) as f64).round() as u64
            } else {
                0
            };
            let actor_snapshot = self.state.agent.actor.clone();
            let mut collect_rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xC011_EC70);
            collect_rng.set_stream(self.state.iteration);
            let mut learn_rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x1EA2_0000);
            learn_rng.set_stream(self.state.iteration);
            let t0 = Instant::now();
            let (collected, learned) = std::thread::scope(|scope| {
                let collector = scope.spawn(|| {
                    let acting = if random {
                        Acting::Random
                    } else {
                        Acting::Stochastic { actor: &actor_snapshot }
                    };
                    run_episodes(env, &seeds, acting, &mut collect_rng)
                });
                let learned = learner_pool.install(|| -> Result<Vec<UpdateStats>> {
                    let mut out = Vec::with_capacity(n_updates as usize);
                    let mut batch;
                    for _ in 0..n_updates {
                        let rows = draw_rows(&self.state.buffer, &cfg.learner, &mut learn_rng)?;
                        batch = Batch::from_rows(&rows, cfg.learner.dims);
                        out.push(self.state.agent.update(&batch)?);
                    }
                    Ok(out)
                });
                (collector.join().expect("collector thread"), learned)
            });
            let (episodes, train_outcomes) = collected?;
            let train_eval = Evaluation::of(&train_outcomes);
            let learned = learned?;
            let dt = t0.elapsed().as_secs_f64();
            for s in &learned {
                accumulate(&mut stats_sum, s);
            }
            stats_n += learned.len() as u64;
            for e in episodes {
                self.state.env_steps += e.len() as u64;
                self.state.buffer.push(e);
            }
            self.state.episodes += n_envs as u64;
            self.state.iteration += 1;
            last_train_success = if random { last_train_success } else { train_eval.success };
            let ups = learned.len() as f64 / dt.max(1e-9);
            progress.iteration(
                self.state.env_steps,
                cfg.env_steps,
                ups,
                &learned.last().copied().unwrap_or_default(),
            );
            let crossed =
                |every: u64| self.state.env_steps / every != (self.state.env_steps - n_envs as u64 * ep_len) / every;
            let last = self.state.env_steps >= cfg.env_steps;
            let checkpoint = crossed(cfg.checkpoint_every) || last;
            if crossed(cfg.eval_every) || last {
                let eval = evaluate(&self.state.agent, env, cfg.eval_episodes, cfg.seed)?;
                let (t_row, u_row) = since_row;
                let row = MetricsRow {
                    env_steps: self.state.env_steps,
                    updates: self.state.agent.updates(),
                    wall_s: self.wall_before + self.started.elapsed().as_secs_f64(),
                    eval,
                    train_success: last_train_success,
                    stats: mean(&stats_sum, stats_n),
                    updates_per_s: (self.state.agent.updates() - u_row) as f64 / t_row.elapsed().as_secs_f64(),
                };
                since_row = (Instant::now(), self.state.agent.updates());
                stats_sum = UpdateStats::default();
                stats_n = 0;
                self.state.last_eval = Some(eval);
                let mut f = fs::OpenOptions::new()
                    .append(true)
                    .open(self.dir.join("metrics.csv"))
                    .context("open metrics.csv")?;
                writeln!(f, "{}", row.csv()).context("append to metrics.csv")?;
                progress.evaluation(&row);
            }
            if checkpoint {
                self.state.save(&self.dir)?;
            }
        }
        Ok(())
    }
}

fn accumulate(sum: &mut UpdateStats, s: &UpdateStats) {
    sum.critic_loss += s.critic_loss;
    sum.actor_loss += s.actor_loss;
    sum.alpha += s.alpha;
    sum.log_prob += s.log_prob;
    sum.accuracy += s.accuracy;
    sum.i_nce += s.i_nce;
    sum.i_bo += s.i_bo;
    sum.i_club += s.i_club;
    sum.club_fit += s.club_fit;
}

fn mean(sum: &UpdateStats, n: u64) -> UpdateStats {
    if n == 0 {
        return UpdateStats::default();
    }
    let k = 1.0 / n as f32;
    UpdateStats {
        critic_loss: sum.critic_loss * k,
        actor_loss: sum.actor_loss * k,
        alpha: sum.alpha * k,
        log_prob: sum.log_prob * k,
        accuracy: sum.accuracy * k,
        i_nce: sum.i_nce * k,
        i_bo: sum.i_bo * k,
        i_club: sum.i_club * k,
        club_fit: sum.club_fit * k,
    }
}

/// One minibatch of `learner`'s rows from the simulated replay, with `symmetry` each row
/// turned into one of the claw's three poses.
fn draw_rows(buffer: &ReplayBuffer, learner: &LearnerConfig, rng: &mut impl Rng) -> Result<Vec<Row>> {
    let mut rows = buffer.sample(
        rng,
        learner.sampling.batch,
        learner.sampling.gamma,
        learner.sampling.aug,
    )?;
    if learner.needs_alt_augmented() {
        buffer.redraw_augmented(&mut rows, rng, learner.sampling.gamma, learner.sampling.aug);
    }
    if learner.sampling.symmetry {
        for r in &mut rows {
            r.turn(ClawTurn::new(rng.random_range(0..3)));
        }
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learners::Algo;

    /// `reset_pose`: a run's episodes start with the fingers at the runtime's reset pose, and
    /// with the valve and goal the task draws without it (the same seed, the same draw); a
    /// Fetch run is refused it, since only the claw has the pose.
    #[test]
    fn a_reset_pose_run_starts_its_fingers_where_the_robot_does() {
        use visa_runtime::contract::{JOINTS, RESET_POSE, STATE_DIM};
        let mut config = TrainConfig::new(Task::TurnUniform, LearnerConfig::new(Algo::Visa));
        let seeds: Vec<u64> = (0..4).collect();
        let starts = |config: &TrainConfig| {
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            let (episodes, _) = run_episodes(config.sim().unwrap(), &seeds, Acting::Random, &mut rng).unwrap();
            episodes
                .iter()
                .map(|e| <[f32; STATE_DIM]>::try_from(e.state(0)).unwrap())
                .collect::<Vec<_>>()
        };
        let drawn = starts(&config);
        config.reset_pose = true;
        let reset = starts(&config);
        for (d, r) in drawn.iter().zip(&reset) {
            // The first observation is taken after the reset's settling, within a milliradian.
            for j in 0..JOINTS {
                assert!((f64::from(r[j]) - RESET_POSE[j]).abs() < 2e-3, "{r:?}");
            }
            assert_eq!(d[JOINTS..JOINTS + 2], r[JOINTS..JOINTS + 2], "the valve's start");
        }
        assert!(
            drawn
                .iter()
                .any(|d| (0..JOINTS).any(|j| (f64::from(d[j]) - RESET_POSE[j]).abs() > 0.05)),
            "Turn Uniform draws the fingers: {drawn:?}"
        );
        let mut fetch = TrainConfig::new(
            AnyTask::Fetch(fetch_sim::FetchTask::Push),
            LearnerConfig::new(Algo::Visa),
        );
        fetch.reset_pose = true;
        let err = fetch.sim().unwrap_err().to_string();
        assert!(err.contains("--reset-pose are the claw's"), "{err}");
    }

    /// `symmetry`: every drawn row is a stored transition in one of the claw's three poses,
    /// each pose occurs, and without it the rows are the buffer's own.
    #[test]
    fn symmetry_shows_each_row_in_one_of_the_three_poses() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let config = EnvConfig::new(Task::TurnUniform);
        let seeds: Vec<u64> = (0..8).collect();
        let (episodes, _) = run_episodes(Sim::Claw(config), &seeds, Acting::Random, &mut rng).unwrap();
        let mut buffer = ReplayBuffer::new(10_000);
        for e in &episodes {
            buffer.push(e.clone());
        }
        let mut learner = LearnerConfig::new(Algo::Visa);
        learner.sampling.batch = 8;
        for symmetry in [false, true] {
            learner.sampling.symmetry = symmetry;
            let mut seen = [0usize; 3];
            for _ in 0..60 {
                for row in draw_rows(&buffer, &learner, &mut rng).unwrap() {
                    let (ei, t, v, _) = row.indices;
                    let e = &episodes[ei];
                    let k = ClawTurn::ALL
                        .iter()
                        .position(|sym| {
                            use visa_runtime::contract::{GOAL_DIM, JOINTS, STATE_DIM};
                            let state = |t: usize| -> [f32; STATE_DIM] { e.state(t).try_into().unwrap() };
                            let action: [f32; JOINTS] = e.action(t).try_into().unwrap();
                            let goal: [f32; GOAL_DIM] = e.achieved(v).try_into().unwrap();
                            row.action == sym.joints(&action)
                                && row.state == sym.state(&state(t))
                                && row.next_state == sym.state(&state(t + 1))
                                && row.future_goal == sym.goal(&goal)
                        })
                        .expect("a stored transition in one of the poses");
                    seen[k] += 1;
                }
            }
            if symmetry {
                // 480 rows over three poses: each well above zero.
                assert!(seen.iter().all(|&n| n > 80), "{seen:?}");
            } else {
                assert_eq!(seen, [480, 0, 0]);
            }
        }
    }
}
