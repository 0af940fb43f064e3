//! The on-disk checkpoint: everything a run needs to continue bit for bit.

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

impl Checkpoint {
    /// Reads `DIR/checkpoint.bin`.
    pub fn load(dir: &Path) -> Result<Checkpoint> {
        let path = dir.join("checkpoint.bin");
        let bytes = fs::read(&path).with_context(|| format!("read checkpoint {}", path.display()))?;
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
