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

/// The last commit of this repository whose `visa-train` reads each older format, to name in
/// the refusal: a run in one of them resumes with that build.
const LAST_READER: [(&str, &str); 13] = [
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
    ("visa-train-checkpoint-v13", "d71982e"),
];

impl Checkpoint {
    /// Reads `DIR/checkpoint.bin`.
    pub fn load(dir: &Path) -> Result<Checkpoint> {
        let path = dir.join("checkpoint.bin");
        let bytes = fs::read(&path).with_context(|| format!("read checkpoint {}", path.display()))?;
        // The tag comes first, so another version is named before its body is decoded.
        if let Ok((format, _)) = postcard::take_from_bytes::<String>(&bytes) {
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
