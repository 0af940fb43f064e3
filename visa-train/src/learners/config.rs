//! Every learner setting, in one place and grouped by concern: the defaults are the paper's
//! ([`LearnerConfig::new`]) and the main job's ([`LearnerConfig::main_job`]), and the
//! commands only override them.

use serde::{Deserialize, Serialize};

use super::visa::SafeObjective;
use super::Algo;
use crate::env::Dims;
use crate::nn::gemm::Precision;
use crate::replay::Augmentation;

/// Hidden width of `factorcl`'s CLUB critic c_ω(ψ, φ + φ̂) = g_ω(ψ)ᵀh_ω(φ + φ̂), two MLPs of one
/// hidden layer over the 64-d features: a few percent of the update's work.
pub const CLUB_CRITIC_HIDDEN: usize = 256;

/// Every learner setting, by concern; stored in checkpoints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LearnerConfig {
    /// The learner.
    pub algo: Algo,
    /// The task family's state, goal and action widths (checkpoints before v16 hold none:
    /// they were the claw's, [`LearnerConfigV15`]). Defaulted to the claw's in JSON, so the
    /// `config.json` of a run from before them still reads as a run's settings (and `curves`
    /// merges its seeds with today's runs of the same command); postcard encodes it always.
    #[serde(default)]
    pub dims: Dims,
    /// The networks' shapes and the contrastive critic's inputs.
    pub networks: Networks,
    /// Learning rates and the entropy temperature.
    pub optimiser: Optimiser,
    /// How a minibatch is drawn from the replay.
    pub sampling: Sampling,
    /// The loss terms' weights, and ViSA's reading of SaFE.
    pub objective: Objective,
    /// C-learning's own settings.
    pub c_learning: CLearning,
    /// Rounding of every matrix product of the update (the acting policy and the exported
    /// model always run in f32): a property of the machine more than of the learner, which
    /// `train --resume --precision` may change.
    pub precision: Precision,
}

/// The networks' shapes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Networks {
    /// Hidden widths of the actor, and of the critics unless `critic_hidden` says otherwise.
    pub hidden: Vec<usize>,
    /// Hidden widths of the critics' networks (ψ, φ, φ̂; C-learning's classifiers) where they
    /// differ from the actor's, so the critic can grow without changing the exported policy
    /// (the runtime's inference budget). `None` (the paper's): the same as `hidden`.
    pub critic_hidden: Option<Vec<usize>>,
    /// Representation width of ψ, φ, φ̂.
    pub repr: usize,
    /// Harmonics (cos 2ᵏθ, sin 2ᵏθ), k = 1…K, of the valve angle added to the contrastive
    /// critic's inputs, for the state's valve and for every goal. A ReLU MLP fed only
    /// (cos θ, sin θ) learns sharp functions of θ slowly; ROBEL's success needs 0.1 rad.
    /// 0 is the paper's critic. The actor's inputs never change.
    pub angle_octaves: usize,
}

/// Adam's learning rates and SAC's entropy temperature.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Optimiser {
    /// Critic learning rate.
    pub lr_critic: f32,
    /// Actor learning rate.
    pub lr_actor: f32,
    /// Entropy-temperature learning rate.
    pub lr_alpha: f32,
    /// Fixed entropy temperature; `None` tunes it toward `target_entropy`.
    pub alpha: Option<f32>,
    /// Target entropy of the automatic tuning.
    pub target_entropy: f32,
}

/// How a minibatch is drawn from the replay.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sampling {
    /// Minibatch rows (each from its own episode).
    pub batch: usize,
    /// Discount of the future-state distribution: the positive lies a truncated-geometric(γ)
    /// number of steps ahead (and C-learning's TD target is discounted by it).
    pub gamma: f64,
    /// Augmented-state distribution (ViSA).
    pub aug: Augmentation,
    /// Show each minibatch row in one of the claw's three symmetric poses, drawn uniformly
    /// ([`crate::replay::ClawTurn`]: fingers moved round by one, valve and goals turned by
    /// −120°), so that every stored transition teaches the critic and the actor about three
    /// scenes. `false` (the paper's): the rows as collected. Applies to `train`'s simulated
    /// replay.
    pub symmetry: bool,
}

/// The loss terms' weights.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Objective {
    /// Fraction of actor rows whose goal is another row's future goal.
    pub random_goal_frac: f64,
    /// λ of the CLUB term (ViSA).
    pub lambda_club: f32,
    /// Weight of CPC's logsumexp² term on L_v (CRL-CPC and ViSA).
    pub lse_coef: f32,
    /// The reading of I_SaFE that ViSA maximises.
    pub safe: SafeObjective,
    /// Weight of a behaviour-cloning term on the batch's actions in the actor loss
    /// (fine-tuning on logged rollouts, `finetune --bc`; 0 in simulation).
    pub bc: f32,
}

/// C-learning's target critics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CLearning {
    /// Polyak rate of the target critics.
    pub tau: f32,
    /// Upper clip of the importance weight w.
    pub w_clip: f32,
}

impl LearnerConfig {
    /// The paper's settings for `algo` (`algorithm.md`: Adam 3e-4, MLPs 256×256, repr 64,
    /// γ 0.99, batch 256, and 128 for ViSA), in f32: what `experiment` runs.
    pub fn new(algo: Algo) -> LearnerConfig {
        LearnerConfig {
            algo,
            dims: Dims::CLAW,
            networks: Networks {
                hidden: vec![256, 256],
                critic_hidden: None,
                repr: 64,
                angle_octaves: 0,
            },
            optimiser: Optimiser {
                lr_critic: 3e-4,
                lr_actor: 3e-4,
                lr_alpha: 3e-4,
                alpha: None,
                target_entropy: 0.0,
            },
            sampling: Sampling {
                batch: if algo == Algo::Visa { 128 } else { 256 },
                gamma: 0.99,
                aug: Augmentation::Strong,
                symmetry: false,
            },
            objective: Objective {
                random_goal_frac: 0.5,
                lambda_club: 1.0,
                lse_coef: 0.01,
                safe: SafeObjective::Boosted,
                bc: 0.0,
            },
            c_learning: CLearning {
                tau: 0.005,
                w_clip: 20.0,
            },
            precision: Precision::F32,
        }
    }

    /// The main job's settings for `algo`, what `train` and `bench-update` start from: the
    /// paper's, with the three additions measured to lift the main job from 61–69 % to over
    /// 80 % (`results/main-job`): three hidden layers of 256, the claw's turn symmetry and (for
    /// the contrastive learners) three angle octaves; products at the faster precision here.
    pub fn main_job(algo: Algo) -> LearnerConfig {
        LearnerConfig::main_job_on(algo, Dims::CLAW)
    }

    /// [`LearnerConfig::main_job`] sized for `dims`: where the goal is not an angle (Fetch)
    /// there are no angle harmonics and no claw symmetry, the rest is the same.
    pub fn main_job_on(algo: Algo, dims: Dims) -> LearnerConfig {
        let mut c = LearnerConfig::new(algo);
        let angular = dims.angle_in_state.is_some();
        c.dims = dims;
        c.networks.hidden = vec![256, 256, 256];
        c.networks.angle_octaves = if algo.is_contrastive() && angular { 3 } else { 0 };
        c.sampling.symmetry = dims == Dims::CLAW;
        c.precision = crate::nn::gemm::Precision::fastest_here();
        c
    }

    /// Checks the settings an update cannot run with, for every command that builds an
    /// agent (`train`, `bench-update`).
    pub fn validate(&self) -> Result<(), InvalidLearner> {
        let bad = |m: String| Err(InvalidLearner(m));
        let (net, sampling) = (&self.networks, &self.sampling);
        if sampling.batch < 2 {
            return bad("--batch must be at least 2: the other rows are each row's negatives".into());
        }
        if !(0.0..1.0).contains(&sampling.gamma) {
            return bad(format!("--gamma must be in [0, 1), got {}", sampling.gamma));
        }
        let bad_widths = |h: &[usize]| h.is_empty() || h.contains(&0);
        if bad_widths(&net.hidden) || net.critic_hidden.as_deref().is_some_and(bad_widths) || net.repr == 0 {
            return bad("network widths must be positive".into());
        }
        if net.angle_octaves > 0 && !self.algo.is_contrastive() {
            return bad(format!(
                "--angle-octaves feeds a contrastive critic (visa, crl-cpc, crl-nce); {} has none",
                self.algo
            ));
        }
        if net.angle_octaves > 0 && self.dims.angle_in_state.is_none() {
            return bad("--angle-octaves needs a goal that is an angle (the claw's valve); this task's is not".into());
        }
        if sampling.symmetry && self.dims != Dims::CLAW {
            return bad("the turn symmetry is the claw's; this task has none (give --no-symmetry)".into());
        }
        let d = &self.dims;
        if d.state == 0 || d.goal == 0 || d.action == 0 {
            return bad(format!("state, goal and action widths must be positive: {d:?}"));
        }
        if net.angle_octaves > 6 {
            return bad(format!(
                "--angle-octaves {} is more than 6 (2⁶θ already resolves 0.1 rad many times over)",
                net.angle_octaves
            ));
        }
        Ok(())
    }

    /// Whether each minibatch row needs a second augmented state ([`super::Batch::alt_augmented_goal`]).
    pub fn needs_alt_augmented(&self) -> bool {
        self.algo == Algo::Visa && self.objective.safe == SafeObjective::Conditional
    }

    /// The critics' hidden widths: `critic_hidden`, else the actor's.
    pub fn critic_hidden(&self) -> &[usize] {
        self.networks.critic_hidden.as_deref().unwrap_or(&self.networks.hidden)
    }

    /// Layer widths of the actor, inputs to outputs.
    pub(super) fn actor_widths(&self, inputs: usize, outputs: usize) -> Vec<usize> {
        widths(inputs, &self.networks.hidden, outputs)
    }

    /// Layer widths of a critic network, inputs to outputs.
    pub(super) fn critic_widths(&self, inputs: usize, outputs: usize) -> Vec<usize> {
        widths(inputs, self.critic_hidden(), outputs)
    }
}

/// Layer widths of an MLP, inputs to outputs.
pub(crate) fn widths(inputs: usize, hidden: &[usize], outputs: usize) -> Vec<usize> {
    let mut v = vec![inputs];
    v.extend(hidden);
    v.push(outputs);
    v
}

/// A learner setting an update cannot run with; the message names the flag.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct InvalidLearner(String);

/// [`LearnerConfig`] as checkpoints before v16 hold it: without the widths, which were the
/// claw's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct LearnerConfigV15 {
    algo: Algo,
    networks: Networks,
    optimiser: Optimiser,
    sampling: Sampling,
    objective: Objective,
    c_learning: CLearning,
    precision: Precision,
}

impl From<LearnerConfigV15> for LearnerConfig {
    fn from(c: LearnerConfigV15) -> LearnerConfig {
        LearnerConfig {
            algo: c.algo,
            dims: Dims::CLAW,
            networks: c.networks,
            optimiser: c.optimiser,
            sampling: c.sampling,
            objective: c.objective,
            c_learning: c.c_learning,
            precision: c.precision,
        }
    }
}

#[cfg(test)]
impl From<LearnerConfig> for LearnerConfigV15 {
    fn from(c: LearnerConfig) -> LearnerConfigV15 {
        assert_eq!(c.dims, Dims::CLAW, "checkpoints before v16 were the claw's");
        LearnerConfigV15 {
            algo: c.algo,
            networks: c.networks,
            optimiser: c.optimiser,
            sampling: c.sampling,
            objective: c.objective,
            c_learning: c.c_learning,
            precision: c.precision,
        }
    }
}
