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
use dclaw_sim::{EnvConfig, Task, VecEnv};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use visa_runtime::contract::{ActorInput, ClawSymmetry, GOAL_DIM, JOINTS};

use crate::agent::{Agent, Batch, LearnerConfig, UpdateStats};
use crate::gemm::Precision;
use crate::losses;
use crate::nn::Tape;
use crate::replay::{Episode, ReplayBuffer, Row};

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
    /// Of the `envs` collecting environments, how many act with the policy's mean action
    /// instead of sampling (Ape-X's spread of exploration over actors). CRL's critic learns
    /// the future states *of the data*, so without noise-free rollouts it never sees how
    /// precisely the policy itself parks the valve. 0: every environment samples.
    #[serde(default)]
    pub greedy_envs: usize,
    /// Control steps per collected episode; `None`: the task's own (Turn 40, Screw 80).
    /// Longer collection episodes hold larger rotations and longer stays at a reached angle
    /// for hindsight goals to be drawn from. Evaluation always uses the task's length.
    #[serde(default)]
    pub train_horizon: Option<usize>,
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
}

impl Plant {
    /// The plant block of a `calib` file; parameters it leaves out stay ROBEL's.
    pub fn from_calibration(c: &calib::Calibration) -> Option<Plant> {
        c.plant.as_ref().map(|p| {
            let c = dclaw_sim::PlantCentre::from_plant(p);
            Plant {
                kp: c.kp,
                valve_damping: c.valve_damping,
                valve_friction: c.valve_friction,
            }
        })
    }
}

impl TrainConfig {
    /// Defaults for `task` and `learner`.
    pub fn new(task: Task, learner: LearnerConfig) -> TrainConfig {
        TrainConfig {
            task: task.name().to_string(),
            random_dynamics: false,
            // The main job's: with the deeper networks (`train --hidden`) its success plateaus
            // from about 0.9M steps on, and 1.2M fit 20 minutes with room (results/main-job).
            env_steps: 1_200_000,
            seed: 0,
            envs: 16,
            warmup: 10_000,
            greedy_envs: 0,
            train_horizon: None,
            // Simulated steps are cheap and updates dear: at 0.25 the main job (f32, 400k steps)
            // reached 37 % in 11 min against 22 % in 16 min at 0.5 (README).
            utd: 0.25,
            eval_every: 10_000,
            checkpoint_every: 100_000,
            eval_episodes: 20,
            buffer: 1_000_000,
            plant: None,
            learner,
        }
    }

    /// The task, parsed.
    pub fn task(&self) -> Result<Task> {
        self.task.parse::<Task>().map_err(|e| anyhow::anyhow!("{e}"))
    }

    /// The environment the run collects in: [`TrainConfig::env`] with `train_horizon`.
    pub fn collection_env(&self) -> Result<EnvConfig> {
        let env = self.env()?;
        Ok(EnvConfig {
            horizon: self.train_horizon.unwrap_or(env.horizon),
            ..env
        })
    }

    /// The environment the run is evaluated in (the task's own episodes).
    pub fn env(&self) -> Result<EnvConfig> {
        let plant = match self.plant {
            Some(p) => dclaw_sim::PlantCentre {
                kp: p.kp,
                valve_damping: p.valve_damping,
                valve_friction: p.valve_friction,
            },
            None => dclaw_sim::PlantCentre::default(),
        };
        Ok(EnvConfig {
            random_dynamics: self.random_dynamics,
            plant,
            ..EnvConfig::new(self.task()?)
        })
    }

    /// Checks settings that would otherwise fail deep inside the loop.
    pub fn validate(&self) -> Result<()> {
        self.task()?;
        self.learner.validate()?;
        if !(self.utd > 0.0 && self.utd.is_finite()) {
            bail!("--utd must be positive, got {}", self.utd);
        }
        if self.envs == 0 || self.eval_episodes == 0 {
            bail!("--envs and --eval-episodes must be at least 1");
        }
        if self.greedy_envs >= self.envs {
            bail!(
                "--greedy-envs ({}) must leave at least one of the --envs ({}) exploring",
                self.greedy_envs,
                self.envs
            );
        }
        if let Some(h) = self.train_horizon {
            let task = self.task()?.episode_len();
            if !(task..=50 * task).contains(&h) {
                bail!("--train-horizon must be from the task's episode length ({task}) to 50× it, got {h}");
            }
        }
        if self.eval_every == 0 || self.checkpoint_every == 0 {
            bail!("--eval-every and --checkpoint-every must be at least 1");
        }
        if let Some(p) = self.plant {
            if !(p.kp > 0.0 && p.valve_damping >= 0.0 && p.valve_friction >= 0.0 && p.kp.is_finite()) {
                bail!("the plant's kp must be positive and its valve damping and friction non-negative: {p:?}");
            }
        }
        if (self.buffer as u64) < self.warmup {
            bail!("--buffer ({}) must hold the warm-up ({})", self.buffer, self.warmup);
        }
        Ok(())
    }
}

/// One evaluation: the deterministic policy on fresh episodes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    /// ROBEL's final-step success rate.
    pub success: f64,
    /// The paper's unit-circle (< 0.35) success rate.
    pub success_unit_circle: f64,
    /// Mean final |angle error|, rad.
    pub final_error: f64,
    /// Episodes evaluated.
    pub episodes: usize,
}

/// How one evaluated episode ended, for looking at where a policy fails (`eval --episodes-csv`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outcome {
    /// Seed of the episode's reset.
    pub seed: u64,
    /// Valve angle at reset, rad.
    pub start: f64,
    /// Target at reset, rad.
    pub goal_start: f64,
    /// Target at the final step (Screw's target moves), rad.
    pub goal_final: f64,
    /// Final |angle error|, rad; π for an episode the simulator gave up on.
    pub final_error: f64,
    /// Valve angle at the final step, rad in (−π, π]: with the target, whether a miss
    /// stopped short or overshot.
    pub final_angle: f64,
    /// ROBEL's final-step success.
    pub success: bool,
    /// The paper's unit-circle success.
    pub success_unit_circle: bool,
    /// The simulator diverged and ended the episode early.
    pub diverged: bool,
}

/// How far an episode's goal starts from the valve, |goal − initial angle| wrapped to
/// [0, π], in thirds of π: the paper's claim is about the hard-to-visit goals, and on Turn the
/// far ones are the rarely visited.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DistanceBin {
    /// [0, π/3).
    Near,
    /// [π/3, 2π/3).
    Middle,
    /// [2π/3, π].
    Far,
}

impl DistanceBin {
    /// The bins, nearest first.
    pub const ALL: [DistanceBin; 3] = [DistanceBin::Near, DistanceBin::Middle, DistanceBin::Far];

    /// The bin of a goal distance in [0, π] (rad).
    pub fn of(distance: f64) -> DistanceBin {
        let third = std::f64::consts::PI / 3.0;
        if distance < third {
            DistanceBin::Near
        } else if distance < 2.0 * third {
            DistanceBin::Middle
        } else {
            DistanceBin::Far
        }
    }

    /// Its name in printouts, JSON and CSV.
    pub fn name(self) -> &'static str {
        match self {
            DistanceBin::Near => "near",
            DistanceBin::Middle => "middle",
            DistanceBin::Far => "far",
        }
    }
}

impl Outcome {
    /// |goal at reset − valve at reset|, wrapped to [0, π], rad.
    pub fn goal_distance(&self) -> f64 {
        visa_runtime::contract::wrap_angle(self.goal_start - self.start).abs()
    }

    /// The goal-distance bin of the episode.
    pub fn distance_bin(&self) -> DistanceBin {
        DistanceBin::of(self.goal_distance())
    }
}

impl Evaluation {
    /// [`Evaluation::of`] for the episodes of each goal-distance bin, nearest first (a bin
    /// with no episodes has `episodes` 0 and zero rates).
    pub fn by_distance(outcomes: &[Outcome]) -> [(DistanceBin, Evaluation); 3] {
        DistanceBin::ALL.map(|bin| {
            let of_bin: Vec<Outcome> = outcomes.iter().filter(|o| o.distance_bin() == bin).copied().collect();
            (bin, Evaluation::of(&of_bin))
        })
    }

    /// Success rates and mean final error over `outcomes`.
    pub fn of(outcomes: &[Outcome]) -> Evaluation {
        let n = outcomes.len().max(1) as f64;
        Evaluation {
            success: outcomes.iter().filter(|o| o.success).count() as f64 / n,
            success_unit_circle: outcomes.iter().filter(|o| o.success_unit_circle).count() as f64 / n,
            final_error: outcomes.iter().map(|o| o.final_error).sum::<f64>() / n,
            episodes: outcomes.len(),
        }
    }
}

fn angle(g: &[f32; GOAL_DIM]) -> f64 {
    f64::from(g[1]).atan2(f64::from(g[0]))
}

/// How actions are chosen while collecting.
#[derive(Debug, Clone, Copy)]
enum Acting<'a> {
    Random,
    /// Sampled actions, except in the first `greedy` environments, which take the mean.
    Stochastic {
        actor: &'a crate::nn::Mlp,
        input: ActorInput,
        greedy: usize,
    },
    /// The mean action everywhere.
    Deterministic {
        actor: &'a crate::nn::Mlp,
        input: ActorInput,
    },
}

/// Runs one episode in each environment with `seeds`, in parallel; returns the episodes and
/// how each ended.
fn run_episodes(
    env: EnvConfig,
    seeds: &[u64],
    acting: Acting<'_>,
    rng: &mut ChaCha8Rng,
) -> Result<(Vec<Episode>, Vec<Outcome>)> {
    let n = seeds.len();
    let mut envs = VecEnv::new(env, n);
    let obs = envs.reset_all(seeds);
    let mut episodes: Vec<Episode> = obs
        .iter()
        .map(|o| Episode {
            states: vec![o.state],
            achieved: vec![o.achieved_goal],
            actions: Vec::new(),
        })
        .collect();
    // The policy sees the environment's current target, as the controller feeds it on the
    // robot: constant on Turn, advancing every step on Screw.
    let mut goals: Vec<[f32; GOAL_DIM]> = obs.iter().map(|o| o.desired_goal).collect();
    let mut done = vec![false; n];
    let mut outcomes: Vec<Outcome> = seeds
        .iter()
        .zip(&obs)
        .map(|(&seed, o)| Outcome {
            seed,
            start: angle(&o.achieved_goal),
            goal_start: angle(&o.desired_goal),
            goal_final: angle(&o.desired_goal),
            final_error: 0.0,
            final_angle: angle(&o.achieved_goal),
            success: false,
            success_unit_circle: false,
            diverged: false,
        })
        .collect();
    let mut tape = Tape::default();
    let mut x = Vec::new();
    while !done.iter().all(|d| *d) {
        let actions: Vec<[f32; JOINTS]> = match acting {
            Acting::Random => (0..n)
                .map(|_| core::array::from_fn(|_| rng.random_range(-1.0..=1.0)))
                .collect(),
            Acting::Stochastic { actor, input, .. } | Acting::Deterministic { actor, input } => {
                let w = input.width();
                x.resize(n * w, 0.0);
                for (i, e) in episodes.iter().enumerate() {
                    let state = e.states.last().expect("reset state");
                    input.write(state, &goals[i], &mut x[i * w..(i + 1) * w]);
                }
                let out = actor.forward(&x, n, &mut tape);
                let greedy = match acting {
                    Acting::Stochastic { greedy, .. } => greedy,
                    _ => n,
                };
                (0..n)
                    .map(|i| {
                        let o = &out[i * 2 * JOINTS..(i + 1) * 2 * JOINTS];
                        core::array::from_fn(|k| {
                            if i < greedy {
                                o[k].tanh()
                            } else {
                                let eps = normal(rng);
                                losses::tanh_gaussian(o[k], o[JOINTS + k], eps).action
                            }
                        })
                    })
                    .collect()
            }
        };
        let results = envs.step(&actions);
        for (i, r) in results.into_iter().enumerate() {
            if done[i] {
                continue;
            }
            let r = r.context("environment step")?;
            let e = &mut episodes[i];
            e.actions.push(actions[i]);
            e.states.push(r.observation.state);
            e.achieved.push(r.observation.achieved_goal);
            goals[i] = r.observation.desired_goal;
            if r.done {
                done[i] = true;
                let o = &mut outcomes[i];
                o.goal_final = angle(&r.observation.desired_goal);
                o.final_angle = angle(&r.observation.achieved_goal);
                o.diverged = r.diverged;
                o.success = r.success && !r.diverged;
                o.success_unit_circle = r.success_unit_circle && !r.diverged;
                o.final_error = if r.diverged {
                    std::f64::consts::PI
                } else {
                    r.angle_error
                };
            }
        }
        // A finished environment (a diverged one ends early) refuses further steps; its
        // results are skipped above.
    }
    Ok((episodes, outcomes))
}

fn normal(rng: &mut ChaCha8Rng) -> f32 {
    rng.sample(StandardNormal)
}

/// Seeds of evaluation episodes: disjoint from the training seeds.
fn eval_seeds(seed: u64, n: usize) -> Vec<u64> {
    (0..n as u64)
        .map(|i| (seed << 32) ^ (0xE0A1_0000_0000_0000 | i))
        .collect()
}

/// Evaluates `agent`'s deterministic policy for `episodes` episodes of `env`.
pub fn evaluate(agent: &Agent, env: EnvConfig, episodes: usize, seed: u64) -> Result<Evaluation> {
    Ok(Evaluation::of(&evaluate_episodes(agent, env, episodes, seed)?))
}

/// [`evaluate`], episode by episode.
pub fn evaluate_episodes(agent: &Agent, env: EnvConfig, episodes: usize, seed: u64) -> Result<Vec<Outcome>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (_, outcomes) = run_episodes(
        env,
        &eval_seeds(seed, episodes),
        Acting::Deterministic {
            actor: &agent.actor,
            input: agent.config.actor_input,
        },
        &mut rng,
    )?;
    Ok(outcomes)
}

/// The on-disk checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    /// Format tag, checked on load.
    pub format: String,
    /// The run's settings.
    pub config: TrainConfig,
    /// Networks, optimisers, learner RNG.
    pub agent: Agent,
    /// The replay buffer.
    pub buffer: ReplayBuffer,
    /// Environment steps collected.
    pub env_steps: u64,
    /// Episodes started (their seeds are derived from it).
    pub episodes: u64,
    /// Iterations completed.
    pub iteration: u64,
    /// Last evaluation.
    pub last_eval: Option<Evaluation>,
}

/// The checkpoint format this build reads and writes.
/// v2: the learner settings gained the matrix-product precision; v3: the checkpoint interval;
/// v4: the critic's angle harmonics; v5: the critic's energy and greedy collecting environments;
/// v6: integer angle harmonics, the actor's input and near-twin negatives; v7: the critics'
/// layer normalisation; v8: the claw-symmetry augmentation and the collection horizon; v9: the
/// mirror augmentation; v10: the valve's spoke shifts; v11: the critics' own hidden widths.
pub const CHECKPOINT_FORMAT: &str = "visa-train-checkpoint-v11";

impl Checkpoint {
    /// Reads `DIR/checkpoint.bin`.
    pub fn load(dir: &Path) -> Result<Checkpoint> {
        let path = dir.join("checkpoint.bin");
        let bytes = fs::read(&path).with_context(|| format!("read checkpoint {}", path.display()))?;
        // The tag comes first, so another version is named before its body is decoded.
        if let Ok((format, _)) = postcard::take_from_bytes::<String>(&bytes) {
            if format != CHECKPOINT_FORMAT && format.starts_with("visa-train-checkpoint") {
                bail!(
                    "{} is a `{format}` checkpoint; this build reads {CHECKPOINT_FORMAT} (train again, or use the visa-train that wrote it)",
                    path.display()
                );
            }
        }
        let ck: Checkpoint = postcard::from_bytes(&bytes).with_context(|| {
            format!(
                "{} is not a {CHECKPOINT_FORMAT} checkpoint (truncated, corrupted, or from another version)",
                path.display()
            )
        })?;
        if ck.format != CHECKPOINT_FORMAT {
            bail!(
                "{} is a `{}` checkpoint; this build reads {CHECKPOINT_FORMAT}",
                path.display(),
                ck.format
            );
        }
        ck.config
            .validate()
            .with_context(|| format!("checkpoint {}", path.display()))?;
        Ok(ck)
    }

    /// Writes `DIR/checkpoint.bin` atomically (a crash leaves the previous one).
    pub fn save(&self, dir: &Path) -> Result<()> {
        let bytes = postcard::to_allocvec(self).context("encode checkpoint")?;
        let tmp = dir.join("checkpoint.bin.tmp");
        let mut f = fs::File::create(&tmp).with_context(|| format!("create {}", tmp.display()))?;
        f.write_all(&bytes)
            .and_then(|_| f.sync_all())
            .with_context(|| format!("write {}", tmp.display()))?;
        fs::rename(&tmp, dir.join("checkpoint.bin")).context("move the checkpoint into place")?;
        Ok(())
    }
}

/// One `metrics.csv` row.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MetricsRow {
    /// Environment steps.
    pub env_steps: u64,
    /// Updates.
    pub updates: u64,
    /// Wall time of the run so far, s.
    pub wall_s: f64,
    /// The evaluation.
    pub eval: Evaluation,
    /// Success rate of the iteration's collected (stochastic) episodes.
    pub train_success: f64,
    /// Mean of the update statistics since the previous row.
    pub stats: UpdateStats,
    /// Updates per second since the previous row.
    pub updates_per_s: f64,
}

/// The CSV header of `metrics.csv`.
pub const METRICS_HEADER: &str = "env_steps,updates,wall_s,success,success_unit_circle,final_error,train_success,\
critic_loss,actor_loss,alpha,log_prob,accuracy,i_nce,i_bo,i_club,updates_per_s";

impl MetricsRow {
    fn csv(&self) -> String {
        let s = &self.stats;
        format!(
            "{},{},{:.2},{:.4},{:.4},{:.4},{:.4},{:.5},{:.5},{:.5},{:.4},{:.4},{:.5},{:.5},{:.5},{:.1}",
            self.env_steps,
            self.updates,
            self.wall_s,
            self.eval.success,
            self.eval.success_unit_circle,
            self.eval.final_error,
            self.train_success,
            s.critic_loss,
            s.actor_loss,
            s.alpha,
            s.log_prob,
            s.accuracy,
            s.i_nce,
            s.i_bo,
            s.i_club,
            self.updates_per_s
        )
    }
}

/// Reads a run's `metrics.csv` into (header, rows of numbers).
pub fn read_metrics(dir: &Path) -> Result<Vec<Vec<f64>>> {
    let path = dir.join("metrics.csv");
    let text = fs::read_to_string(&path).with_context(|| format!("read {}", path.display()))?;
    parse_metrics(&text, &path)
}

fn parse_metrics(text: &str, path: &Path) -> Result<Vec<Vec<f64>>> {
    let mut lines = text.lines();
    match lines.next() {
        Some(h) if h == METRICS_HEADER => {}
        _ => bail!("{} does not start with the metrics header", path.display()),
    }
    lines
        .enumerate()
        .map(|(i, l)| {
            l.split(',')
                .map(|v| v.parse::<f64>())
                .collect::<Result<Vec<f64>, _>>()
                .with_context(|| format!("{} line {}", path.display(), i + 2))
        })
        .collect()
}

/// Column index of `name` in `metrics.csv`.
pub fn metrics_column(name: &str) -> Option<usize> {
    METRICS_HEADER.split(',').position(|c| c == name)
}

/// What the caller sees of progress.
pub trait Progress {
    /// After each iteration.
    fn iteration(&mut self, env_steps: u64, total: u64, updates_per_s: f64, stats: &UpdateStats);
    /// After each evaluation.
    fn evaluation(&mut self, row: &MetricsRow);
}

/// No output (tests).
pub struct Quiet;

impl Progress for Quiet {
    fn iteration(&mut self, _: u64, _: u64, _: f64, _: &UpdateStats) {}
    fn evaluation(&mut self, _: &MetricsRow) {}
}

/// Writes `DIR/config.json`, the run's settings as people and `curves` read them.
fn write_config(dir: &Path, config: &TrainConfig) -> Result<()> {
    let path = dir.join("config.json");
    fs::write(&path, serde_json::to_string_pretty(config)?).with_context(|| format!("write {}", path.display()))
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
        let env = cfg.env()?;
        let collect_env = cfg.collection_env()?;
        let ep_len = collect_env.horizon as u64;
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
            let learning = self.state.env_steps >= cfg.warmup && self.state.buffer.episodes() >= cfg.learner.batch;
            let random = self.state.env_steps < cfg.warmup;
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
                        Acting::Stochastic {
                            actor: &actor_snapshot,
                            input: cfg.learner.actor_input,
                            // The last, shorter iteration keeps one exploring env.
                            greedy: cfg.greedy_envs.min(n_envs - 1),
                        }
                    };
                    run_episodes(collect_env, &seeds, acting, &mut collect_rng)
                });
                let learned = learner_pool.install(|| -> Result<Vec<UpdateStats>> {
                    let mut out = Vec::with_capacity(n_updates as usize);
                    let mut batch;
                    for _ in 0..n_updates {
                        let rows = draw_rows(&self.state.buffer, &cfg.learner, &mut learn_rng)?;
                        batch = Batch::from_rows(&rows);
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

/// One minibatch of `learner`'s rows from the simulated replay: near twins as configured,
/// with `symmetry` each row turned into one of the claw's three poses, with `mirror`
/// each row mirrored first with probability ½, and with `spokes` its valve and goals shifted
/// by a whole spoke before that.
fn draw_rows(buffer: &ReplayBuffer, learner: &LearnerConfig, rng: &mut impl Rng) -> Result<Vec<Row>> {
    let mut rows = buffer.sample_with_twins(rng, learner.batch, learner.twins(), learner.gamma, learner.aug)?;
    if learner.needs_alt_augmented() {
        buffer.redraw_augmented(&mut rows, rng, learner.gamma, learner.aug);
    }
    if learner.symmetry || learner.mirror || learner.spokes {
        for r in &mut rows {
            let turns = if learner.symmetry { rng.random_range(0..3) } else { 0 };
            let mirror = learner.mirror && rng.random_bool(0.5);
            let spokes = if learner.spokes { rng.random_range(0..3) } else { 0 };
            *r = r.mapped(ClawSymmetry::new(turns, mirror).with_spokes(spokes));
        }
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn goal_distances_fall_in_thirds_of_a_half_turn() {
        use std::f64::consts::PI;
        let at = |start: f64, goal: f64| Outcome {
            seed: 0,
            start,
            goal_start: goal,
            goal_final: goal,
            final_error: 0.0,
            final_angle: goal,
            success: true,
            success_unit_circle: true,
            diverged: false,
        };
        assert_eq!(at(0.0, 0.5).distance_bin(), DistanceBin::Near);
        assert_eq!(at(0.0, PI / 3.0 + 1e-9).distance_bin(), DistanceBin::Middle);
        assert_eq!(at(0.0, 2.0 * PI / 3.0 + 1e-9).distance_bin(), DistanceBin::Far);
        // Wrapped: 3 rad on from −3 rad is 0.28 rad away, not 6.
        assert_eq!(at(-3.0, 3.0).distance_bin(), DistanceBin::Near);
        assert!((at(-3.0, 3.0).goal_distance() - (2.0 * PI - 6.0)).abs() < 1e-12);
        let outcomes = [
            at(0.0, 0.1),
            at(0.0, 3.0),
            at(0.0, -3.0),
            Outcome {
                success: false,
                ..at(0.0, 2.5)
            },
        ];
        let bins = Evaluation::by_distance(&outcomes);
        assert_eq!(
            bins.map(|(b, e)| (b, e.episodes)),
            [(DistanceBin::Near, 1), (DistanceBin::Middle, 0), (DistanceBin::Far, 3)]
        );
        assert!((bins[2].1.success - 2.0 / 3.0).abs() < 1e-12);
    }
    use dclaw_sim::Env;

    /// On Screw the target moves every step; the collected actions must be the policy's
    /// response to the target the environment shows at that step (what the controller feeds on
    /// the robot), not to the one it showed at reset.
    #[test]
    fn the_policy_sees_the_moving_screw_target() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let actor = crate::nn::Mlp::new(&[ActorInput::Absolute.width(), 16, 2 * JOINTS], &mut rng);
        let config = EnvConfig::new(Task::ScrewRandom);
        let seeds = [11, 12];
        let (episodes, _) = run_episodes(
            config,
            &seeds,
            Acting::Deterministic {
                actor: &actor,
                input: ActorInput::Absolute,
            },
            &mut rng,
        )
        .unwrap();

        let mut tape = Tape::default();
        let mut moved = false;
        for (episode, &seed) in episodes.iter().zip(&seeds) {
            let mut env = Env::new(config);
            let first = env.reset(seed);
            let mut obs = first;
            for (t, recorded) in episode.actions.iter().enumerate() {
                moved |= obs.desired_goal != first.desired_goal;
                let x: Vec<f32> = obs.state.iter().chain(&obs.desired_goal).copied().collect();
                let out = actor.forward(&x, 1, &mut tape);
                let expected: Vec<f32> = out[..JOINTS].iter().map(|v| v.tanh()).collect();
                assert_eq!(recorded.as_slice(), expected.as_slice(), "episode {seed}, step {t}");
                obs = env.step(recorded).unwrap().observation;
            }
        }
        assert!(moved, "the Screw target should advance during the episode");
    }

    /// `--greedy-envs`: the first environments of a collecting batch act with the policy's
    /// mean, the others sample around it.
    #[test]
    fn greedy_environments_take_the_mean_action_and_the_rest_explore() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let actor = crate::nn::Mlp::new(&[ActorInput::Absolute.width(), 16, 2 * JOINTS], &mut rng);
        let config = EnvConfig::new(Task::TurnUniform);
        let seeds = [21, 22, 23];
        let acting = Acting::Stochastic {
            actor: &actor,
            input: ActorInput::Absolute,
            greedy: 2,
        };
        let (episodes, _) = run_episodes(config, &seeds, acting, &mut rng).unwrap();
        let mut tape = Tape::default();
        for (i, (episode, &seed)) in episodes.iter().zip(&seeds).enumerate() {
            let goal = Env::new(config).reset(seed).desired_goal;
            let mut matching = 0;
            for (state, action) in episode.states.iter().zip(&episode.actions) {
                let x: Vec<f32> = state.iter().chain(&goal).copied().collect();
                let out = actor.forward(&x, 1, &mut tape);
                let mean: Vec<f32> = out[..JOINTS].iter().map(|v| v.tanh()).collect();
                matching += usize::from(action.as_slice() == mean.as_slice());
            }
            let expected = if i < 2 { episode.actions.len() } else { 0 };
            assert_eq!(matching, expected, "env {i} (greedy: {})", i < 2);
        }
    }

    /// `--symmetry`, `--mirror` and `--spokes`: every drawn row is a stored transition in one
    /// of the scene's poses, exactly the poses the flags allow occur (each of them), and
    /// without any flag the rows are the buffer's own.
    #[test]
    fn symmetry_mirror_and_spokes_show_each_row_in_one_of_the_allowed_poses() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let config = EnvConfig::new(Task::TurnUniform);
        let seeds: Vec<u64> = (0..8).collect();
        let (episodes, _) = run_episodes(config, &seeds, Acting::Random, &mut rng).unwrap();
        let mut buffer = ReplayBuffer::new(10_000);
        for e in &episodes {
            buffer.push(e.clone());
        }
        let mut learner = LearnerConfig::new(crate::agent::Algo::Visa);
        learner.batch = 8;
        let poses: Vec<ClawSymmetry> = (0..3)
            .flat_map(|j| ClawSymmetry::ALL.map(|s| s.with_spokes(j)))
            .collect();
        for flags in 0..8 {
            let (symmetry, mirror, spokes) = (flags & 1 != 0, flags & 2 != 0, flags & 4 != 0);
            learner.symmetry = symmetry;
            learner.mirror = mirror;
            learner.spokes = spokes;
            let mut seen = [0usize; 18];
            for _ in 0..60 {
                for row in draw_rows(&buffer, &learner, &mut rng).unwrap() {
                    let (ei, t, v, _) = row.indices;
                    let e = &episodes[ei];
                    let k = poses
                        .iter()
                        .position(|sym| {
                            row.action == sym.joints(&e.actions[t])
                                && row.state == sym.state(&e.states[t])
                                && row.next_state == sym.state(&e.states[t + 1])
                                && row.future_goal == sym.goal(&e.achieved[v])
                        })
                        .expect("a stored transition in one of the poses");
                    seen[k] += 1;
                }
            }
            for (k, &n) in seen.iter().enumerate() {
                let (pose, shift) = (k % 6, k / 6);
                let allowed = (symmetry || pose % 3 == 0) && (mirror || pose < 3) && (spokes || shift == 0);
                let n_allowed = (1 + 2 * symmetry as usize) * (1 + mirror as usize) * (1 + 2 * spokes as usize);
                if allowed {
                    // 480 rows over the allowed poses: each well above zero.
                    assert!(n > 480 / n_allowed / 2, "{flags:03b}: {seen:?}");
                } else {
                    assert_eq!(n, 0, "{flags:03b}: {seen:?}");
                }
            }
        }
    }

    /// `--train-horizon` lengthens the collected episodes only: evaluation keeps the task's,
    /// and a horizon shorter than the task's is refused.
    #[test]
    fn the_train_horizon_lengthens_collection_only() {
        let learner = LearnerConfig::new(crate::agent::Algo::Visa);
        let mut c = TrainConfig::new(Task::TurnUniform, learner);
        assert_eq!(c.collection_env().unwrap().horizon, 40);
        c.train_horizon = Some(80);
        c.validate().unwrap();
        assert_eq!(c.collection_env().unwrap().horizon, 80);
        assert_eq!(c.env().unwrap().horizon, 40);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let (episodes, _) = run_episodes(c.collection_env().unwrap(), &[4, 5], Acting::Random, &mut rng).unwrap();
        assert!(episodes.iter().all(|e| e.len() == 80));
        c.train_horizon = Some(39);
        let err = c.validate().unwrap_err().to_string();
        assert!(err.contains("--train-horizon"), "{err}");
    }
}
