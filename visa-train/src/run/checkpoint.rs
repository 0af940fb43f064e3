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
/// learner settings grouped by concern; v14: the sim-to-real gaps (`train --robust`).
pub const CHECKPOINT_FORMAT: &str = "visa-train-checkpoint-v14";

/// v13, which this build also reads: v14 less the gaps, which a v13 run did not have.
const V13: &str = "visa-train-checkpoint-v13";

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
            if format == V13 {
                let old: v13::Checkpoint = postcard::from_bytes(&bytes).with_context(|| {
                    format!("{} is not a {V13} checkpoint (truncated or corrupted)", path.display())
                })?;
                let ck = old.into_current();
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
        write_atomic(dir, CHECKPOINT_FILE, &bytes)?;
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
        write_atomic(dir, LEARNER_FILE, &bytes)
    }
}

fn write_atomic(dir: &Path, name: &str, bytes: &[u8]) -> Result<()> {
    let tmp = dir.join(format!("{name}.tmp"));
    let mut f = fs::File::create(&tmp).with_context(|| format!("create {}", tmp.display()))?;
    f.write_all(bytes)
        .and_then(|_| f.sync_all())
        .with_context(|| format!("write {}", tmp.display()))?;
    fs::rename(&tmp, dir.join(name)).with_context(|| format!("move {name} into place"))
}

/// The v13 layout, read and brought forward: its run settings lack the gaps (v13 runs had none).
mod v13 {
    use serde::Deserialize;

    use super::super::eval::Evaluation;
    use super::super::train::{Plant, TrainConfig};
    use crate::learners::{Agent, LearnerConfig};
    use crate::replay::ReplayBuffer;

    #[derive(Deserialize)]
    #[cfg_attr(test, derive(serde::Serialize))]
    pub(super) struct Checkpoint {
        format: String,
        config: Config,
        agent: Agent,
        buffer: ReplayBuffer,
        env_steps: u64,
        episodes: u64,
        iteration: u64,
        last_eval: Option<Evaluation>,
    }

    /// [`TrainConfig`] without `gaps`, field for field in its order.
    #[derive(Deserialize)]
    #[cfg_attr(test, derive(serde::Serialize))]
    struct Config {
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
        plant: Option<Plant>,
        learner: LearnerConfig,
    }

    impl Checkpoint {
        /// The same run in the current format, its format tag renewed.
        pub(super) fn into_current(self) -> super::Checkpoint {
            debug_assert_eq!(self.format, super::V13);
            let c = self.config;
            super::Checkpoint {
                format: super::CHECKPOINT_FORMAT.to_string(),
                config: TrainConfig {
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
                    plant: c.plant,
                    gaps: dclaw_sim::Gaps::NONE,
                    learner: c.learner,
                },
                agent: self.agent,
                buffer: self.buffer,
                env_steps: self.env_steps,
                episodes: self.episodes,
                iteration: self.iteration,
                last_eval: self.last_eval,
            }
        }
    }

    /// The v13 bytes of a current checkpoint that has no gaps: what v13's build wrote.
    #[cfg(test)]
    pub(super) fn bytes_of(ck: &super::Checkpoint) -> Vec<u8> {
        assert_eq!(ck.config.gaps, dclaw_sim::Gaps::NONE, "v13 had no gaps");
        let c = ck.config.clone();
        let old = Checkpoint {
            format: super::V13.to_string(),
            config: Config {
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
                plant: c.plant,
                learner: c.learner,
            },
            agent: ck.agent.clone(),
            buffer: ck.buffer.clone(),
            env_steps: ck.env_steps,
            episodes: ck.episodes,
            iteration: ck.iteration,
            last_eval: ck.last_eval,
        };
        postcard::to_allocvec(&old).unwrap()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learners::{Algo, LearnerConfig};
    use dclaw_sim::Task;

    /// A v13 checkpoint (a run from before the gaps) loads as the same run with no gaps, so it
    /// resumes with this build; a v13 file cut short is named as such.
    #[test]
    fn a_v13_checkpoint_loads_as_the_same_run_without_gaps() {
        let dir = std::env::temp_dir().join(format!("visa-ck-v13-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        let mut learner = LearnerConfig::new(Algo::CrlCpc);
        learner.networks.hidden = vec![8, 8];
        let ck = Checkpoint {
            format: CHECKPOINT_FORMAT.to_string(),
            config: TrainConfig::new(Task::TurnUniform, learner.clone()),
            agent: Agent::new(learner, 3),
            buffer: ReplayBuffer::new(100),
            env_steps: 1234,
            episodes: 17,
            iteration: 5,
            last_eval: None,
        };
        let bytes = v13::bytes_of(&ck);
        fs::write(dir.join("checkpoint.bin"), &bytes).unwrap();
        assert_eq!(Checkpoint::load(&dir).unwrap(), ck);
        fs::write(dir.join("checkpoint.bin"), &bytes[..bytes.len() / 2]).unwrap();
        let err = format!("{:#}", Checkpoint::load(&dir).unwrap_err());
        assert!(err.contains("is not a visa-train-checkpoint-v13 checkpoint"), "{err}");
        let _ = fs::remove_dir_all(&dir);
    }
}
