//! The on-disk checkpoint: everything a run needs to continue bit for bit, and beside it the
//! same run without its replay buffer ([`LEARNER_FILE`]), a few MB instead of about 100: what
//! evaluation, export and a warm start (`train --init-from`, `finetune --plant-from-logs`) read,
//! small enough to keep where the full checkpoint is deleted.

use std::fs;
use std::io::Write;
use std::path::Path;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use super::eval::Evaluation;
use super::train::TrainConfig;
use crate::learners::Agent;
use crate::replay::ReplayBuffer;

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
/// mirror augmentation; v10: the valve's spoke shifts; v11: the critics' own hidden widths;
/// v12: the options measured as not helping removed (their fields and branches); v13: the
/// learner settings grouped by concern; v14: the sim-to-real gaps (`train --robust`); v15: the
/// plant's servo dead time; v16: the learner's widths (the trainer takes Fetch tasks) and the
/// replay's episodes stored flat in them; v17: the fingers' start at the reset pose
/// (`train --reset-pose`).
pub const CHECKPOINT_FORMAT: &str = "visa-train-checkpoint-v17";

/// v13, which this build also reads: v14 less the gaps, which a v13 run did not have.
const V13: &str = "visa-train-checkpoint-v13";

/// v14, which this build also reads: v15 less the plant's dead time (v14 plants had none).
const V14: &str = "visa-train-checkpoint-v14";

/// v15, which this build also reads: v16 with the claw's widths implied and its episodes in
/// fixed-width rows.
const V15: &str = "visa-train-checkpoint-v15";

/// v16, which this build also reads: v17 less the reset-pose start (v16 runs drew the fingers
/// as the task does).
const V16: &str = "visa-train-checkpoint-v16";

/// The last commit of this repository whose `visa-train` reads each older format, to name in
/// the refusal: a run in one of them resumes with that build.
const LAST_READER: [(&str, &str); 12] = [
    ("visa-train-checkpoint-v1", "fd65eef"),
    ("visa-train-checkpoint-v2", "8d659bb"),
    ("visa-train-checkpoint-v3", "d31299d"),
    ("visa-train-checkpoint-v4", "cd60646"),
    ("visa-train-checkpoint-v5", "766c5fd"),
    ("visa-train-checkpoint-v6", "05304e0"),
    ("visa-train-checkpoint-v7", "c879ffc"),
    ("visa-train-checkpoint-v8", "e3773ff"),
    ("visa-train-checkpoint-v9", "05f85e8"),
    ("visa-train-checkpoint-v10", "8b0ea68"),
    ("visa-train-checkpoint-v11", "88b1caf"),
    ("visa-train-checkpoint-v12", "b125012"),
];

/// The full checkpoint's file name in a run directory.
pub const CHECKPOINT_FILE: &str = "checkpoint.bin";

/// The learner-only checkpoint's file name: a [`Checkpoint`] whose replay buffer is empty (its
/// capacity kept), written beside every full one.
pub const LEARNER_FILE: &str = "learner.bin";

/// The fields of a [`Checkpoint`] in its order, borrowed, so the learner-only file is encoded
/// without copying the run: postcard writes a reference as the value, so these bytes decode
/// as a `Checkpoint`.
#[derive(Serialize)]
struct Borrowed<'a> {
    format: &'a str,
    config: &'a TrainConfig,
    agent: &'a Agent,
    buffer: &'a ReplayBuffer,
    env_steps: u64,
    episodes: u64,
    iteration: u64,
    last_eval: &'a Option<Evaluation>,
}

impl Checkpoint {
    /// Reads `DIR/checkpoint.bin`, the whole run; a directory that keeps only its learner is
    /// named as such, since it cannot continue bit for bit.
    pub fn load(dir: &Path) -> Result<Checkpoint> {
        let path = dir.join(CHECKPOINT_FILE);
        if !path.exists() && dir.join(LEARNER_FILE).exists() {
            bail!(
                "{} keeps only its learner ({LEARNER_FILE}: networks and optimisers, no replay buffer), so it cannot \
                 continue bit for bit; start a new run from it with `train --init-from {}`",
                dir.display(),
                dir.display()
            );
        }
        Self::read(&path)
    }

    /// Reads the run's learner: `DIR/checkpoint.bin` where it is kept, otherwise
    /// `DIR/learner.bin`, whose replay buffer is empty. For what needs the networks only.
    pub fn load_learner(dir: &Path) -> Result<Checkpoint> {
        if Self::keeps_replay(dir) || !dir.join(LEARNER_FILE).exists() {
            return Self::read(&dir.join(CHECKPOINT_FILE));
        }
        Self::read(&dir.join(LEARNER_FILE))
    }

    /// Reads `DIR/learner.bin` itself, whether or not the full checkpoint is there.
    pub fn read_learner_file(dir: &Path) -> Result<Checkpoint> {
        Self::read(&dir.join(LEARNER_FILE))
    }

    /// Whether `dir` holds the full checkpoint, replay buffer included.
    pub fn keeps_replay(dir: &Path) -> bool {
        dir.join(CHECKPOINT_FILE).exists()
    }

    fn read(path: &Path) -> Result<Checkpoint> {
        let bytes = fs::read(path).with_context(|| format!("read checkpoint {}", path.display()))?;
        // The tag comes first, so another version is named before its body is decoded.
        if let Ok((format, _)) = postcard::take_from_bytes::<String>(&bytes) {
            let old = match format.as_str() {
                V13 => Some(old::read::<old::ConfigV13>(&bytes)),
                V14 => Some(old::read::<old::ConfigV14>(&bytes)),
                V15 => Some(old::read::<old::ConfigV15>(&bytes)),
                V16 => Some(old::read::<old::ConfigV16>(&bytes)),
                _ => None,
            };
            if let Some(ck) = old {
                let ck = ck.with_context(|| {
                    format!(
                        "{} is not a {format} checkpoint (truncated or corrupted)",
                        path.display()
                    )
                })?;
                ck.config
                    .validate()
                    .with_context(|| format!("checkpoint {}", path.display()))?;
                return Ok(ck);
            }
            if format != CHECKPOINT_FORMAT && format.starts_with("visa-train-checkpoint") {
                let reader = match LAST_READER.iter().find(|(f, _)| *f == format) {
                    Some((_, commit)) => format!("the last commit that reads it is {commit}"),
                    None => "it is newer than this build".to_string(),
                };
                bail!(
                    "{} is a `{format}` checkpoint; this build reads {CHECKPOINT_FORMAT} ({reader}: resume with that \
                     visa-train, or train again)",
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

    /// Writes `DIR/checkpoint.bin` and then `DIR/learner.bin`, each atomically (a crash leaves
    /// the previous one).
    pub fn save(&self, dir: &Path) -> Result<()> {
        let bytes = postcard::to_allocvec(self).context("encode checkpoint")?;
        write_atomic(&dir.join(CHECKPOINT_FILE), &bytes)?;
        self.save_learner(dir)
    }

    /// Writes `DIR/learner.bin` alone, atomically: the run without its replay buffer.
    pub fn save_learner(&self, dir: &Path) -> Result<()> {
        let empty = ReplayBuffer::new(self.config.buffer);
        let learner = Borrowed {
            format: &self.format,
            config: &self.config,
            agent: &self.agent,
            buffer: &empty,
            env_steps: self.env_steps,
            episodes: self.episodes,
            iteration: self.iteration,
            last_eval: &self.last_eval,
        };
        let bytes = postcard::to_allocvec(&learner).context("encode the learner checkpoint")?;
        write_atomic(&dir.join(LEARNER_FILE), &bytes)
    }
}

/// Writes `bytes` to `path` through `PATH.tmp`, synced before it is renamed into place, so a
/// file that exists under its name is complete: a crash or a full disk leaves the previous one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut name = path
        .file_name()
        .with_context(|| format!("{} names no file", path.display()))?
        .to_os_string();
    name.push(".tmp");
    let tmp = path.with_file_name(name);
    let mut f = fs::File::create(&tmp).with_context(|| format!("create {}", tmp.display()))?;
    f.write_all(bytes)
        .and_then(|_| f.sync_all())
        .with_context(|| format!("write {}", tmp.display()))?;
    fs::rename(&tmp, path).with_context(|| format!("move {} into place", path.display()))
}

/// The older layouts this build reads and brings forward: v13 (no gaps, a plant without its
/// dead time), v14 (the gaps, the same plant), v15 (the dead time) and v16 (the learner's
/// widths, no reset-pose start). The first three hold the claw's learner without its widths
/// and the claw's episodes in fixed-width rows; v16 holds today's learner and replay. They
/// differ otherwise only in the run settings, so one checkpoint shape serves, generic over
/// them. Postcard writes a struct as its fields one after another, so the settings the
/// versions share are one nested struct with the same bytes as the fields inline.
mod old {
    use serde::Deserialize;

    use super::super::eval::Evaluation;
    use super::super::train::{Plant, TrainConfig};
    use crate::learners::{Agent, AgentV15, LearnerConfig, LearnerConfigV15};
    use crate::replay::{ReplayBuffer, ReplayBufferV15};

    #[derive(Deserialize)]
    #[cfg_attr(test, derive(serde::Serialize))]
    struct Checkpoint<C, A, B> {
        format: String,
        config: C,
        agent: A,
        buffer: B,
        env_steps: u64,
        episodes: u64,
        iteration: u64,
        last_eval: Option<Evaluation>,
    }

    /// The plant before v15: no dead time.
    #[derive(Deserialize)]
    #[cfg_attr(test, derive(serde::Serialize))]
    struct PlantV14 {
        kp: f64,
        valve_damping: f64,
        valve_friction: f64,
    }

    impl From<PlantV14> for Plant {
        fn from(p: PlantV14) -> Plant {
            Plant {
                kp: p.kp,
                valve_damping: p.valve_damping,
                valve_friction: p.valve_friction,
                delay: 0.0,
            }
        }
    }

    /// The settings before the plant, the same in every version.
    #[derive(Deserialize)]
    #[cfg_attr(test, derive(serde::Serialize))]
    struct Head {
        task: String,
        random_dynamics: bool,
        env_steps: u64,
        seed: u64,
        envs: usize,
        warmup: u64,
        utd: f64,
        eval_every: u64,
        checkpoint_every: u64,
        eval_episodes: usize,
        buffer: usize,
    }

    impl Head {
        fn current(self, plant: Option<Plant>, gaps: dclaw_sim::Gaps, learner: LearnerConfig) -> TrainConfig {
            TrainConfig {
                task: self.task,
                random_dynamics: self.random_dynamics,
                env_steps: self.env_steps,
                seed: self.seed,
                envs: self.envs,
                warmup: self.warmup,
                utd: self.utd,
                eval_every: self.eval_every,
                checkpoint_every: self.checkpoint_every,
                eval_episodes: self.eval_episodes,
                buffer: self.buffer,
                plant,
                gaps,
                reset_pose: false,
                learner,
            }
        }
    }

    /// [`TrainConfig`] of v13: without `gaps`.
    #[derive(Deserialize)]
    #[cfg_attr(test, derive(serde::Serialize))]
    pub(super) struct ConfigV13 {
        head: Head,
        plant: Option<PlantV14>,
        learner: LearnerConfigV15,
    }

    /// [`TrainConfig`] of v14: the plant without its dead time.
    #[derive(Deserialize)]
    #[cfg_attr(test, derive(serde::Serialize))]
    pub(super) struct ConfigV14 {
        head: Head,
        plant: Option<PlantV14>,
        gaps: dclaw_sim::Gaps,
        learner: LearnerConfigV15,
    }

    /// [`TrainConfig`] of v15: the learner without its widths.
    #[derive(Deserialize)]
    #[cfg_attr(test, derive(serde::Serialize))]
    pub(super) struct ConfigV15 {
        head: Head,
        plant: Option<Plant>,
        gaps: dclaw_sim::Gaps,
        learner: LearnerConfigV15,
    }

    /// [`TrainConfig`] of v16: without the reset-pose start.
    #[derive(Deserialize)]
    #[cfg_attr(test, derive(serde::Serialize))]
    pub(super) struct ConfigV16 {
        head: Head,
        plant: Option<Plant>,
        gaps: dclaw_sim::Gaps,
        learner: LearnerConfig,
    }

    /// An old run's settings, brought forward, with the learner and replay layouts of its
    /// version.
    pub(super) trait Config: for<'de> Deserialize<'de> {
        /// The format tag of the checkpoints that hold these settings.
        const FORMAT: &'static str;
        /// The learner as the version stored it.
        type Agent: for<'de> Deserialize<'de> + Into<Agent>;
        /// The replay buffer as the version stored it.
        type Buffer: for<'de> Deserialize<'de> + TryInto<ReplayBuffer>;
        fn current(self) -> TrainConfig;
    }

    impl Config for ConfigV13 {
        const FORMAT: &'static str = super::V13;
        type Agent = AgentV15;
        type Buffer = ReplayBufferV15;
        fn current(self) -> TrainConfig {
            self.head
                .current(self.plant.map(Plant::from), dclaw_sim::Gaps::NONE, self.learner.into())
        }
    }

    impl Config for ConfigV14 {
        const FORMAT: &'static str = super::V14;
        type Agent = AgentV15;
        type Buffer = ReplayBufferV15;
        fn current(self) -> TrainConfig {
            self.head
                .current(self.plant.map(Plant::from), self.gaps, self.learner.into())
        }
    }

    impl Config for ConfigV15 {
        const FORMAT: &'static str = super::V15;
        type Agent = AgentV15;
        type Buffer = ReplayBufferV15;
        fn current(self) -> TrainConfig {
            self.head.current(self.plant, self.gaps, self.learner.into())
        }
    }

    impl Config for ConfigV16 {
        const FORMAT: &'static str = super::V16;
        type Agent = Agent;
        type Buffer = ReplayBuffer;
        fn current(self) -> TrainConfig {
            self.head.current(self.plant, self.gaps, self.learner)
        }
    }

    /// An old checkpoint as the same run in the current format, its format tag renewed.
    pub(super) fn read<C: Config>(bytes: &[u8]) -> anyhow::Result<super::Checkpoint>
    where
        <C::Buffer as TryInto<ReplayBuffer>>::Error: std::error::Error + Send + Sync + 'static,
    {
        let old: Checkpoint<C, C::Agent, C::Buffer> = postcard::from_bytes(bytes)?;
        anyhow::ensure!(old.format == C::FORMAT, "its tag `{}` is not {}", old.format, C::FORMAT);
        Ok(super::Checkpoint {
            format: super::CHECKPOINT_FORMAT.to_string(),
            config: old.config.current(),
            agent: old.agent.into(),
            buffer: old.buffer.try_into()?,
            env_steps: old.env_steps,
            episodes: old.episodes,
            iteration: old.iteration,
            last_eval: old.last_eval,
        })
    }

    /// The v13, v14, v15 or v16 bytes (`format`) of a current claw checkpoint that each could
    /// have written: none with a reset-pose start, for v13 and v14 no dead time, and for v13
    /// no gaps.
    #[cfg(test)]
    pub(super) fn bytes_of(ck: &super::Checkpoint, format: &str) -> Vec<u8> {
        let c = ck.config.clone();
        assert!(!c.reset_pose, "no version before v17 had the reset-pose start");
        let head = Head {
            task: c.task,
            random_dynamics: c.random_dynamics,
            env_steps: c.env_steps,
            seed: c.seed,
            envs: c.envs,
            warmup: c.warmup,
            utd: c.utd,
            eval_every: c.eval_every,
            checkpoint_every: c.checkpoint_every,
            eval_episodes: c.eval_episodes,
            buffer: c.buffer,
        };
        let plant_v14 = || {
            assert!(
                c.plant.is_none_or(|p| p.delay == 0.0),
                "neither v13 nor v14 had a dead time"
            );
            c.plant.map(|p| PlantV14 {
                kp: p.kp,
                valve_damping: p.valve_damping,
                valve_friction: p.valve_friction,
            })
        };
        fn encode<C: serde::Serialize, A: serde::Serialize + From<Agent>, B: serde::Serialize + From<ReplayBuffer>>(
            ck: &super::Checkpoint,
            format: &str,
            config: C,
        ) -> Vec<u8> {
            let old = Checkpoint {
                format: format.to_string(),
                config,
                agent: A::from(ck.agent.clone()),
                buffer: B::from(ck.buffer.clone()),
                env_steps: ck.env_steps,
                episodes: ck.episodes,
                iteration: ck.iteration,
                last_eval: ck.last_eval,
            };
            postcard::to_allocvec(&old).unwrap()
        }
        let learner = LearnerConfigV15::from(c.learner.clone());
        match format {
            super::V13 => {
                assert_eq!(c.gaps, dclaw_sim::Gaps::NONE, "v13 had no gaps");
                let plant = plant_v14();
                encode::<_, AgentV15, ReplayBufferV15>(ck, format, ConfigV13 { head, plant, learner })
            }
            super::V14 => {
                let plant = plant_v14();
                let gaps = c.gaps;
                encode::<_, AgentV15, ReplayBufferV15>(
                    ck,
                    format,
                    ConfigV14 {
                        head,
                        plant,
                        gaps,
                        learner,
                    },
                )
            }
            super::V15 => {
                let (plant, gaps) = (c.plant, c.gaps);
                encode::<_, AgentV15, ReplayBufferV15>(
                    ck,
                    format,
                    ConfigV15 {
                        head,
                        plant,
                        gaps,
                        learner,
                    },
                )
            }
            _ => {
                assert_eq!(format, super::V16);
                let (plant, gaps, learner) = (c.plant, c.gaps, c.learner);
                encode::<_, Agent, ReplayBuffer>(
                    ck,
                    format,
                    ConfigV16 {
                        head,
                        plant,
                        gaps,
                        learner,
                    },
                )
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learners::{Algo, LearnerConfig};
    use dclaw_sim::Task;

    /// An atomic write replaces the file whole and leaves no temporary beside it; a path
    /// that names no file, or a folder that is not there, is an error that names it, and
    /// the file already there stays as it was.
    #[test]
    fn atomic_writes_replace_whole_files_or_nothing() {
        let dir = std::env::temp_dir().join(format!("visa-ck-atomic-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        let path = dir.join("model.bin");
        write_atomic(&path, b"first, longer contents").unwrap();
        write_atomic(&path, b"second").unwrap();
        assert_eq!(fs::read(&path).unwrap(), b"second");
        let names: Vec<_> = fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, ["model.bin"]);
        let err = format!("{:#}", write_atomic(&dir.join(".."), b"x").unwrap_err());
        assert!(err.contains("names no file"), "{err}");
        let err = format!("{:#}", write_atomic(&dir.join("absent/model.bin"), b"x").unwrap_err());
        assert!(err.contains("absent/model.bin.tmp"), "{err}");
        assert_eq!(fs::read(&path).unwrap(), b"second");
        let _ = fs::remove_dir_all(&dir);
    }

    /// A v13 checkpoint (a run from before the gaps), a v14 one (from before the plant's
    /// dead time), a v15 one (from before the learner's widths, its episodes in the claw's
    /// fixed-width rows) and a v16 one (from before the reset-pose start) load as the same run, replay included, so they resume with this
    /// build; an old file cut short is named as such.
    #[test]
    fn old_checkpoints_load_as_the_same_run() {
        let dir = std::env::temp_dir().join(format!("visa-ck-old-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        let mut learner = LearnerConfig::new(Algo::CrlCpc);
        learner.networks.hidden = vec![8, 8];
        let mut config = TrainConfig::new(Task::TurnUniform, learner.clone());
        config.plant = Some(crate::run::Plant {
            kp: 1.2,
            valve_damping: 0.2,
            valve_friction: 0.01,
            delay: 0.0,
        });
        let ck = Checkpoint {
            format: CHECKPOINT_FORMAT.to_string(),
            config,
            agent: Agent::new(learner, 3),
            buffer: {
                let mut b = ReplayBuffer::new(100);
                let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(2);
                let env = crate::env::Sim::Claw(dclaw_sim::EnvConfig::new(Task::TurnUniform));
                let (episodes, _) =
                    crate::run::collect::run_episodes(env, &[1], crate::run::collect::Acting::Random, &mut rng)
                        .unwrap();
                assert!(b.push(episodes[0].clone()));
                assert!(b.transitions() > 0);
                b
            },
            env_steps: 1234,
            episodes: 17,
            iteration: 5,
            last_eval: None,
        };
        for format in [V13, V14, V15, V16] {
            let bytes = old::bytes_of(&ck, format);
            fs::write(dir.join("checkpoint.bin"), &bytes).unwrap();
            assert_eq!(Checkpoint::load(&dir).unwrap(), ck, "{format}");
            fs::write(dir.join("checkpoint.bin"), &bytes[..bytes.len() / 2]).unwrap();
            let err = format!("{:#}", Checkpoint::load(&dir).unwrap_err());
            assert!(err.contains(&format!("is not a {format} checkpoint")), "{err}");
        }
        let _ = fs::remove_dir_all(&dir);
    }
}
