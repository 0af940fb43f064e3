//! The learners: CRL (NCE and CPC), ViSA, C-learning and GCBC, one update each, sharing the
//! tanh-Gaussian actor with automatic entropy tuning (`../shared/docs/algorithm.md`).
//!
//! An update computes every gradient from the same parameters (the actor's pass through the
//! critic uses the critic before its step, as a joint `jax.grad` would), checks each loss term
//! and gradient for NaN, and only then steps the optimisers: a bad batch never reaches the
//! weights. The critic and the actor branches run on both cores.

use std::fmt;
use std::str::FromStr;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use visa_runtime::contract::{ActorInput, GOAL_DIM, JOINTS, MAX_ACTOR_INPUT, STATE_DIM, VALVE_IN_STATE};

use crate::denormals::flushed;
use crate::energy::Energy;
use crate::gemm::{gemm, Precision};
use crate::losses::{self, Softmax};
use crate::nn::{Adam, Mlp, ParamGrad, Tape};
use crate::replay::{Augmentation, Row};

/// Which learner.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Algo {
    /// Contrastive RL, binary NCE critic.
    CrlNce,
    /// Contrastive RL, InfoNCE critic with the logsumexp² term.
    CrlCpc,
    /// ViSA: the SaFE objective over ψ, φ and φ̂.
    Visa,
    /// C-learning: a TD classifier with twin critics and Polyak targets.
    CLearning,
    /// Goal-conditioned behaviour cloning.
    Gcbc,
}

impl Algo {
    /// Every learner, in `--algo` order.
    pub const ALL: [Algo; 5] = [Algo::Visa, Algo::CrlNce, Algo::CrlCpc, Algo::CLearning, Algo::Gcbc];

    /// The `--algo` name.
    pub fn name(self) -> &'static str {
        match self {
            Algo::CrlNce => "crl-nce",
            Algo::CrlCpc => "crl-cpc",
            Algo::Visa => "visa",
            Algo::CLearning => "c-learning",
            Algo::Gcbc => "gcbc",
        }
    }

    /// Whether the learner has a contrastive critic ψ(s,a)ᵀφ(g).
    pub fn is_contrastive(self) -> bool {
        matches!(self, Algo::CrlNce | Algo::CrlCpc | Algo::Visa)
    }
}

impl fmt::Display for Algo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An `--algo` that is not one of ours.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown algo `{0}`: expected one of visa, crl-nce, crl-cpc, c-learning, gcbc")]
pub struct UnknownAlgo(pub String);

impl FromStr for Algo {
    type Err = UnknownAlgo;
    fn from_str(s: &str) -> Result<Algo, UnknownAlgo> {
        Algo::ALL
            .into_iter()
            .find(|a| a.name() == s)
            .ok_or_else(|| UnknownAlgo(s.to_string()))
    }
}

/// Which reading of I_SaFE ViSA maximises (`../shared/docs/algorithm.md`, "Sign reading"),
/// each a function of `losses` over the same logits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum SafeObjective {
    /// I_BO(L_va) + I_NCE(L_v) − λ·I_CLUB(L_va), every gradient on: degenerate, since
    /// I_NCE − I_CLUB ignores the positives and L_va goes flat ([`losses::safe_ours`]).
    Ours,
    /// The paper's eq. (14) taken literally: I_BO(L_va) − I_NCE(L_v) + λ·I_CLUB(L_va):
    /// divergent, since it is unbounded in the logit scale ([`losses::safe_literal`]).
    Literal,
    /// I_NCE(L_va) + I_NCE(L_v), with I_CLUB reported only ([`losses::safe_boosted`]).
    Boosted,
    /// `boosted` plus λ·I_CLUB of a separate critic fitted by InfoNCE in its own optimiser
    /// and frozen for the encoders ([`losses::safe_factorcl`]).
    FactorCl,
    /// `boosted` plus λ times a conditional CLUB on ψᵀφ̂ with negatives from p(s_a | s_v),
    /// its gradient into ψ only ([`losses::safe_conditional`]).
    Conditional,
}

impl SafeObjective {
    /// Every reading, in `--safe` order.
    pub const ALL: [SafeObjective; 5] = [
        SafeObjective::Ours,
        SafeObjective::Literal,
        SafeObjective::Boosted,
        SafeObjective::FactorCl,
        SafeObjective::Conditional,
    ];

    /// The `--safe` name.
    pub fn name(self) -> &'static str {
        match self {
            SafeObjective::Ours => "ours",
            SafeObjective::Literal => "literal",
            SafeObjective::Boosted => "boosted",
            SafeObjective::FactorCl => "factorcl",
            SafeObjective::Conditional => "conditional",
        }
    }

    /// Whether the reading keeps the boosted critic informative (`ours` flattens it,
    /// `literal` diverges).
    pub fn is_sound(self) -> bool {
        !matches!(self, SafeObjective::Ours | SafeObjective::Literal)
    }
}

impl fmt::Display for SafeObjective {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for SafeObjective {
    type Err = String;
    fn from_str(s: &str) -> Result<SafeObjective, String> {
        SafeObjective::ALL.into_iter().find(|o| o.name() == s).ok_or_else(|| {
            format!("unknown --safe `{s}`: expected one of ours, literal, boosted, factorcl, conditional")
        })
    }
}

/// Hidden width of `factorcl`'s CLUB critic c_ω(ψ, φ + φ̂) = g_ω(ψ)ᵀh_ω(φ + φ̂), two MLPs of one
/// hidden layer over the 64-d features: a few percent of the update's work.
pub const CLUB_CRITIC_HIDDEN: usize = 256;

/// Every learner setting; stored in checkpoints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LearnerConfig {
    /// The learner.
    pub algo: Algo,
    /// Discount of the future-state distribution.
    pub gamma: f64,
    /// Minibatch rows (each from its own episode).
    pub batch: usize,
    /// Hidden widths of the actor, and of the critics unless `critic_hidden` says otherwise.
    pub hidden: Vec<usize>,
    /// Hidden widths of the critics' networks (ψ, φ, φ̂; C-learning's classifiers) where they
    /// differ from the actor's, so the critic can grow without changing the exported policy
    /// (the runtime's inference budget). `None` (the paper's): the same as `hidden`.
    #[serde(default)]
    pub critic_hidden: Option<Vec<usize>>,
    /// Representation width of ψ, φ, φ̂.
    pub repr: usize,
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
    /// Fraction of actor rows whose goal is another row's future goal.
    pub random_goal_frac: f64,
    /// λ of the CLUB term.
    pub lambda_club: f32,
    /// Weight of CPC's logsumexp² term on L_v (CRL-CPC and ViSA).
    pub lse_coef: f32,
    /// The reading of I_SaFE that ViSA maximises (`safe_sign` in runs before it had five).
    #[serde(alias = "safe_sign")]
    pub safe: SafeObjective,
    /// Augmented-state distribution (ViSA).
    pub aug: Augmentation,
    /// Polyak rate of C-learning's target critics.
    pub tau: f32,
    /// Upper clip of C-learning's importance weight w.
    pub w_clip: f32,
    /// Weight of a behaviour-cloning term on the batch's actions in the actor loss
    /// (fine-tuning on logged rollouts; 0 in simulation).
    pub bc: f32,
    /// Rounding of every matrix product of the update (the acting policy and the exported
    /// model always run in f32).
    pub precision: Precision,
    /// Harmonics (cos 2ᵏθ, sin 2ᵏθ), k = 1…K, of the valve angle added to the contrastive
    /// critic's inputs, for the state's valve and for every goal. A ReLU MLP fed only
    /// (cos θ, sin θ) learns sharp functions of θ slowly; ROBEL's success needs 0.1 rad.
    /// 0 (the default) is the paper's critic. The actor's inputs never change.
    #[serde(default)]
    pub angle_octaves: usize,
    /// Every integer harmonic (cos mθ, sin mθ), m = 2…N, instead of the octaves: the odd
    /// ones change sign between θ and θ + π, which every octave (all even) cannot tell
    /// apart, so far goals stay distinct from the start while near ones get sharp
    /// features. 0 (the default): none. Exclusive with `angle_octaves`.
    #[serde(default)]
    pub angle_harmonics: usize,
    /// How the contrastive critic turns ψ(s, a) and φ(g) into a logit: the paper's inner
    /// product, or JaxGCRL's negative L2 distance.
    #[serde(default)]
    pub energy: Energy,
    /// How the actor's input is built from the state and the goal (the runtime's contract;
    /// the exported model names it, so the controller builds the same row).
    #[serde(default)]
    pub actor_input: ActorInput,
    /// Fraction of each minibatch (at most half) drawn as near twins of other rows: rows from
    /// other episodes whose positive goal is close to theirs, so the contrastive critic is
    /// made to tell goals a tenth of a radian apart (`ReplayBuffer::sample_with_twins`).
    /// 0 (the default): every row drawn independently, the paper's sampling. Applies to
    /// `train`'s simulated replay.
    #[serde(default)]
    pub near_negatives: f32,
    /// Layer-normalise the critics' hidden layers ([`Mlp::layer_norm`]), as OGBench's and
    /// JaxGCRL's contrastive critics do. The actor (the exported model) stays the plain MLP.
    /// `false` (the default) is the paper's critic.
    #[serde(default)]
    pub critic_layer_norm: bool,
    /// Show each minibatch row in one of the claw's three symmetric poses, drawn uniformly
    /// (`ClawSymmetry`'s turns: fingers moved round by one, valve and goals turned by −120°),
    /// so that every stored transition teaches the critic and the actor about three scenes. `false`
    /// (the paper's, and this constructor's): the rows as collected; the `train` command
    /// turns it on unless given `--no-symmetry`. Applies to `train`'s simulated replay.
    #[serde(default)]
    pub symmetry: bool,
    /// Also show each row mirrored, with probability ½ (`ClawSymmetry`'s mirror: fingers 0
    /// and 1 swapped, base joints negated, valve and goals from θ to −θ), so that every
    /// clockwise turn the claw made also teaches the anticlockwise one. With `symmetry` the
    /// rows are drawn over all six of the claw's poses. `false`: the paper's; `--mirror`.
    #[serde(default)]
    pub mirror: bool,
    /// Also shift each row's valve and goals by a whole spoke, +2π/3 times 0, 1 or 2 drawn
    /// uniformly, the fingers left in place (`ClawSymmetry::with_spokes`: the valve's three
    /// spokes are identical, so the physics and the task are the same), so that the fingers
    /// in one pose learn about the valve at θ and θ ± 2π/3 at once. `false`: the paper's;
    /// `--spokes`.
    #[serde(default)]
    pub spokes: bool,
}

impl LearnerConfig {
    /// The paper's settings for `algo` (`algorithm.md`: Adam 3e-4, MLPs 256×256, repr 64, γ 0.99).
    pub fn new(algo: Algo) -> LearnerConfig {
        LearnerConfig {
            algo,
            gamma: 0.99,
            batch: 256,
            hidden: vec![256, 256],
            critic_hidden: None,
            repr: 64,
            lr_critic: 3e-4,
            lr_actor: 3e-4,
            lr_alpha: 3e-4,
            alpha: None,
            target_entropy: 0.0,
            random_goal_frac: 0.5,
            lambda_club: 1.0,
            lse_coef: 0.01,
            safe: SafeObjective::Boosted,
            aug: Augmentation::Strong,
            tau: 0.005,
            w_clip: 20.0,
            bc: 0.0,
            precision: Precision::F32,
            angle_octaves: 0,
            angle_harmonics: 0,
            energy: Energy::Dot,
            actor_input: ActorInput::Absolute,
            near_negatives: 0.0,
            critic_layer_norm: false,
            symmetry: false,
            mirror: false,
            spokes: false,
        }
    }

    /// Checks the settings an update cannot run with, for every command that builds an
    /// agent (`train`, `bench-update`).
    pub fn validate(&self) -> Result<(), InvalidLearner> {
        let bad = |m: String| Err(InvalidLearner(m));
        if self.batch < 2 {
            return bad("--batch must be at least 2: the other rows are each row's negatives".into());
        }
        if !(0.0..1.0).contains(&self.gamma) {
            return bad(format!("--gamma must be in [0, 1), got {}", self.gamma));
        }
        let bad_widths = |h: &[usize]| h.is_empty() || h.contains(&0);
        if bad_widths(&self.hidden) || self.critic_hidden.as_deref().is_some_and(bad_widths) || self.repr == 0 {
            return bad("network widths must be positive".into());
        }
        if self.safe == SafeObjective::Conditional && self.energy != Energy::Dot {
            return bad("--safe conditional scores ψᵀφ̂, the dot energy's split of L_va: it needs --energy dot".into());
        }
        let contrastive = "(visa, crl-cpc, crl-nce)";
        if (self.angle_octaves > 0 || self.angle_harmonics > 0) && !self.algo.is_contrastive() {
            return bad(format!(
                "--angle-octaves and --angle-harmonics feed a contrastive critic {contrastive}; {} has none",
                self.algo
            ));
        }
        if self.near_negatives != 0.0 && !self.algo.is_contrastive() {
            return bad(format!(
                "--near-negatives shapes a contrastive critic's negatives {contrastive}; {} has none",
                self.algo
            ));
        }
        if !(0.0..=0.5).contains(&self.near_negatives) {
            return bad(format!(
                "--near-negatives must be in [0, 0.5] (a fraction of the batch, each twin of another row), got {}",
                self.near_negatives
            ));
        }
        if self.angle_octaves > 0 && self.angle_harmonics > 0 {
            return bad("--angle-octaves and --angle-harmonics are two choices of the same inputs: give one".into());
        }
        if self.angle_harmonics == 1 || self.angle_harmonics > 64 {
            return bad(format!(
                "--angle-harmonics {} must be 0 (none) or 2…64 (cos mθ, sin mθ for m = 2…N)",
                self.angle_harmonics
            ));
        }
        if self.energy != Energy::Dot && !self.algo.is_contrastive() {
            return bad(format!(
                "--energy {} shapes a contrastive critic's logits {contrastive}; {} has none",
                self.energy, self.algo
            ));
        }
        if self.angle_octaves > 6 {
            return bad(format!(
                "--angle-octaves {} is more than 6 (2⁶θ already resolves 0.1 rad many times over)",
                self.angle_octaves
            ));
        }
        Ok(())
    }

    /// The multiples m of the valve angle whose (cos mθ, sin mθ) the critic also sees.
    fn frequencies(&self) -> Vec<u32> {
        if self.angle_harmonics > 0 {
            (2..=self.angle_harmonics as u32).collect()
        } else {
            (1..=self.angle_octaves as u32).map(|k| 1 << k).collect()
        }
    }

    /// Width of a contrastive critic's state-action input: `[s, a, harmonics of s's valve]`.
    fn sa_width(&self) -> usize {
        STATE_DIM + JOINTS + 2 * self.frequencies().len()
    }

    /// Width of a contrastive critic's goal input: `[g, harmonics of g]`.
    fn goal_width(&self) -> usize {
        GOAL_DIM + 2 * self.frequencies().len()
    }

    /// Rows `[s, a, harmonics of s's valve angle]` of the critic's state-action encoder.
    fn sa_input(&self, state: &[f32], action: &[f32], rows: usize, out: &mut [f32]) {
        let f = self.frequencies();
        let h = harmonics(state, STATE_DIM, VALVE_IN_STATE, rows, &f);
        concat(&[(state, STATE_DIM), (action, JOINTS), (&h, 2 * f.len())], rows, out);
    }

    /// Rows `[g, harmonics of g]` of the critic's goal encoders.
    fn goal_input(&self, goal: &[f32], rows: usize) -> Vec<f32> {
        let f = self.frequencies();
        let h = harmonics(goal, GOAL_DIM, 0, rows, &f);
        let mut out = vec![0.0; rows * self.goal_width()];
        concat(&[(goal, GOAL_DIM), (&h, 2 * f.len())], rows, &mut out);
        out
    }

    /// Whether each minibatch row needs a second augmented state ([`Batch::alt_augmented_goal`]).
    pub fn needs_alt_augmented(&self) -> bool {
        self.algo == Algo::Visa && self.safe == SafeObjective::Conditional
    }

    /// Rows of each minibatch drawn as near twins (`near_negatives` of the batch).
    pub fn twins(&self) -> usize {
        (self.near_negatives * self.batch as f32).round() as usize
    }

    /// The critics' hidden widths: `critic_hidden`, else the actor's.
    pub fn critic_hidden(&self) -> &[usize] {
        self.critic_hidden.as_deref().unwrap_or(&self.hidden)
    }

    /// Layer widths of the actor, inputs to outputs.
    fn actor_widths(&self, inputs: usize, outputs: usize) -> Vec<usize> {
        widths(inputs, &self.hidden, outputs)
    }

    /// Layer widths of a critic network, inputs to outputs.
    fn critic_widths(&self, inputs: usize, outputs: usize) -> Vec<usize> {
        widths(inputs, self.critic_hidden(), outputs)
    }
}

/// `factorcl`'s CLUB critic: g_ω over ψ(s,a) and h_ω over φ + φ̂, each `repr → 256 → repr`.
pub(crate) fn club_critic(repr: usize, rng: &mut ChaCha8Rng) -> [Mlp; 2] {
    let w = [repr, CLUB_CRITIC_HIDDEN, repr];
    [Mlp::new(&w, rng), Mlp::new(&w, rng)]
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

/// One minibatch, column blocks row-major.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Batch {
    /// Rows.
    pub rows: usize,
    /// s_t, `rows × 20`.
    pub state: Vec<f32>,
    /// a_t, `rows × 9`.
    pub action: Vec<f32>,
    /// goal(s_v), `rows × 2`.
    pub future_goal: Vec<f32>,
    /// goal(s_a), `rows × 2`.
    pub augmented_goal: Vec<f32>,
    /// goal(s_a′), a second draw from p(s_a | s_v) (`--safe conditional`'s negative), `rows × 2`.
    pub alt_augmented_goal: Vec<f32>,
    /// s_{t+1}, `rows × 20`.
    pub next_state: Vec<f32>,
    /// goal(s_{t+1}), `rows × 2`.
    pub next_goal: Vec<f32>,
}

impl Batch {
    /// Packs replay rows.
    pub fn from_rows(rows: &[Row]) -> Batch {
        Batch {
            rows: rows.len(),
            state: rows.iter().flat_map(|r| r.state).collect(),
            action: rows.iter().flat_map(|r| r.action).collect(),
            future_goal: rows.iter().flat_map(|r| r.future_goal).collect(),
            augmented_goal: rows.iter().flat_map(|r| r.augmented_goal).collect(),
            alt_augmented_goal: rows.iter().flat_map(|r| r.alt_augmented_goal).collect(),
            next_state: rows.iter().flat_map(|r| r.next_state).collect(),
            next_goal: rows.iter().flat_map(|r| r.next_goal).collect(),
        }
    }

    /// A batch of random values in the standard shapes (benchmarks and tests).
    pub fn random(rows: usize, rng: &mut impl Rng) -> Batch {
        let mut v = |w: usize, lo: f32, hi: f32| (0..rows * w).map(|_| rng.random_range(lo..hi)).collect();
        Batch {
            rows,
            state: v(STATE_DIM, -1.0, 1.0),
            action: v(JOINTS, -1.0, 1.0),
            future_goal: v(GOAL_DIM, -1.0, 1.0),
            augmented_goal: v(GOAL_DIM, -1.0, 1.0),
            next_state: v(STATE_DIM, -1.0, 1.0),
            next_goal: v(GOAL_DIM, -1.0, 1.0),
            alt_augmented_goal: v(GOAL_DIM, -1.0, 1.0),
        }
    }

    /// Row of the goal the actor is trained toward: its own future goal, or (for the last
    /// `frac` of the rows) the next row's, i.e. another episode's.
    fn actor_goal_row(&self, i: usize, frac: f64) -> usize {
        let own = self.rows - (self.rows as f64 * frac).round() as usize;
        if i < own {
            i
        } else {
            (i + 1) % self.rows
        }
    }
}

/// Why an update changed no weights.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum UpdateError {
    /// A loss term or gradient stopped being a number.
    #[error("update {update}: the {term} is not finite (NaN or infinite); no weights were changed")]
    NonFinite {
        /// Updates completed before this one.
        update: u64,
        /// Which term.
        term: &'static str,
    },
    /// `--safe conditional` was given a batch whose second augmented states are all its
    /// first ones: its CLUB would be 0 and the run silently `boosted`.
    #[error(
        "update {update}: --safe conditional needs a second augmented state per row, and every row's is its first \
         (draw the rows with ReplayBuffer::redraw_augmented); no weights were changed"
    )]
    NoConditionalNegatives {
        /// Updates completed before this one.
        update: u64,
    },
}

/// What one update measured.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct UpdateStats {
    /// Critic loss (minimised).
    pub critic_loss: f32,
    /// Actor loss.
    pub actor_loss: f32,
    /// Entropy temperature.
    pub alpha: f32,
    /// Mean log π of the actor's samples (or of the data, for GCBC).
    pub log_prob: f32,
    /// Fraction of rows whose positive has the largest logit (contrastive critics).
    pub accuracy: f32,
    /// I_NCE(L_v).
    pub i_nce: f32,
    /// I_BO(L_va) (ViSA).
    pub i_bo: f32,
    /// The reading's CLUB estimate (ViSA; see [`losses::SafeTerms::i_club`]).
    pub i_club: f32,
    /// I_NCE of `factorcl`'s CLUB critic c_ω, the fit it maximises in its own optimiser
    /// (−this is c_ω's loss); 0 for the other learners.
    #[serde(default)]
    pub club_fit: f32,
}

/// Networks of one learner and their optimisers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Agent {
    /// Settings.
    pub config: LearnerConfig,
    /// π(a | s, g): `[s, g] → [μ, log σ]`.
    pub actor: Mlp,
    actor_opt: Adam,
    /// Critic networks: ψ, φ, φ̂ (contrastive) or C₁, C₂ (C-learning); none for GCBC.
    critics: Vec<Mlp>,
    critic_opts: Vec<Adam>,
    /// C-learning's Polyak targets.
    targets: Vec<Mlp>,
    log_alpha: f32,
    alpha_opt: Adam,
    rng: ChaCha8Rng,
    updates: u64,
    #[serde(skip)]
    work: Work,
}

/// Buffers reused by every update.
#[derive(Debug, Clone, Default)]
struct Work {
    tapes: [Tape; 3],
    actor: Tape,
    through: Tape,
    through2: Tape,
    target: [Tape; 2],
    /// `factorcl`'s CLUB critic (g_ω, h_ω).
    club: [Tape; 2],
    /// φ̂ at the conditional negatives (`conditional`).
    hat_alt: Tape,
    grads: [Vec<f32>; 5],
    actor_grad: Vec<f32>,
    lv: Vec<f32>,
    lva: Vec<f32>,
    dlv: Vec<f32>,
    dlva: Vec<f32>,
    sum: Vec<f32>,
    dz: Vec<f32>,
    dphi: Vec<f32>,
    dphihat: Vec<f32>,
    z_buf: Vec<f32>,
    phi_buf: Vec<f32>,
    sm_v: Softmax,
    sm_va: Softmax,
    /// The CLUB estimators' gradients into ψ and into the goal side φ + φ̂.
    dz_club: Vec<f32>,
    dw_club: Vec<f32>,
}

impl Work {
    fn set_precision(&mut self, p: Precision) {
        let Work {
            tapes,
            actor,
            through,
            through2,
            target,
            club,
            hat_alt,
            ..
        } = self;
        for t in tapes
            .iter_mut()
            .chain([actor, through, through2, hat_alt])
            .chain(target.iter_mut())
            .chain(club.iter_mut())
        {
            t.precision = p;
        }
    }
}

/// Scratch holds no state between updates, so any two are equal (agents compare by weights,
/// optimiser state and RNG).
impl PartialEq for Work {
    fn eq(&self, _: &Work) -> bool {
        true
    }
}

/// (cos mθ, sin mθ) for each m of `multiples` (ascending) of the unit vector (cos θ, sin θ)
/// at column `col` of each `width`-wide row, by double angles where the next multiple is
/// twice the last and angle addition otherwise (no trigonometry; at most 64 steps, so the
/// rounding stays near f32's epsilon times m).
fn harmonics(x: &[f32], width: usize, col: usize, rows: usize, multiples: &[u32]) -> Vec<f32> {
    let mut out = Vec::with_capacity(rows * 2 * multiples.len());
    for r in 0..rows {
        let (c1, s1) = (x[r * width + col], x[r * width + col + 1]);
        let (mut c, mut s, mut m) = (c1, s1, 1);
        for &want in multiples {
            if want == 2 * m {
                (c, s, m) = (c * c - s * s, 2.0 * c * s, want);
            }
            while m < want {
                (c, s) = (c * c1 - s * s1, s * c1 + c * s1);
                m += 1;
            }
            out.extend([c, s]);
        }
    }
    out
}

fn concat(blocks: &[(&[f32], usize)], rows: usize, out: &mut [f32]) {
    let width: usize = blocks.iter().map(|b| b.1).sum();
    for r in 0..rows {
        let mut off = r * width;
        for (data, w) in blocks {
            out[off..off + w].copy_from_slice(&data[r * w..(r + 1) * w]);
            off += w;
        }
    }
}

fn finite(x: &[f32]) -> bool {
    x.iter().all(|v| v.is_finite())
}

/// Standard normal draws, from the agent's own serialisable RNG.
fn normals(rng: &mut ChaCha8Rng, out: &mut [f32]) {
    out.iter_mut().for_each(|x| *x = rng.sample(StandardNormal));
}

/// The actor's reparameterised samples: actions, log π, and the per-row gradient pieces.
struct ActorSamples {
    actions: Vec<f32>,
    log_prob: Vec<f32>,
    parts: Vec<losses::TanhSample>,
}

fn sample_actor(out: &[f32], rows: usize, eps: &[f32]) -> ActorSamples {
    let mut s = ActorSamples {
        actions: Vec::with_capacity(rows * JOINTS),
        log_prob: vec![0.0; rows],
        parts: Vec::with_capacity(rows * JOINTS),
    };
    for r in 0..rows {
        let o = &out[r * 2 * JOINTS..(r + 1) * 2 * JOINTS];
        for k in 0..JOINTS {
            let t = losses::tanh_gaussian(o[k], o[JOINTS + k], eps[r * JOINTS + k]);
            s.actions.push(t.action);
            s.log_prob[r] += t.log_prob;
            s.parts.push(t);
        }
    }
    s
}

/// The output gradient of the actor for loss `mean(α·log π − Q)`, given ∂(−mean Q)/∂a.
fn actor_output_grad(s: &ActorSamples, da: &[f32], alpha: f32, rows: usize) -> Vec<f32> {
    let mut d = vec![0.0; rows * 2 * JOINTS];
    let inv = 1.0 / rows as f32;
    for r in 0..rows {
        for k in 0..JOINTS {
            let p = &s.parts[r * JOINTS + k];
            let g = da[r * JOINTS + k];
            d[r * 2 * JOINTS + k] = alpha * inv * p.dlogp_dmu + g * p.da_dmu;
            d[r * 2 * JOINTS + JOINTS + k] = alpha * inv * p.dlogp_dlogstd + g * p.da_dlogstd;
        }
    }
    d
}

impl Agent {
    /// Fresh networks for `config`, initialised from `seed`.
    pub fn new(config: LearnerConfig, seed: u64) -> Agent {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let sa = STATE_DIM + JOINTS;
        let actor = Mlp::new(&config.actor_widths(config.actor_input.width(), 2 * JOINTS), &mut rng);
        let (sa_in, g_in) = (config.sa_width(), config.goal_width());
        let mut critics: Vec<Mlp> = match config.algo {
            Algo::CrlNce | Algo::CrlCpc => vec![
                Mlp::new(&config.critic_widths(sa_in, config.repr), &mut rng),
                Mlp::new(&config.critic_widths(g_in, config.repr), &mut rng),
            ],
            Algo::Visa => {
                let mut nets = vec![
                    Mlp::new(&config.critic_widths(sa_in, config.repr), &mut rng),
                    Mlp::new(&config.critic_widths(g_in, config.repr), &mut rng),
                    Mlp::new(&config.critic_widths(2 * g_in, config.repr), &mut rng),
                ];
                if config.safe == SafeObjective::FactorCl {
                    nets.extend(club_critic(config.repr, &mut rng));
                }
                nets
            }
            Algo::CLearning => vec![
                Mlp::new(&config.critic_widths(sa + GOAL_DIM, 1), &mut rng),
                Mlp::new(&config.critic_widths(sa + GOAL_DIM, 1), &mut rng),
            ],
            Algo::Gcbc => vec![],
        };
        for c in &mut critics {
            c.layer_norm = config.critic_layer_norm;
        }
        let targets = if config.algo == Algo::CLearning {
            critics.clone()
        } else {
            vec![]
        };
        Agent {
            actor_opt: Adam::new(actor.params.len(), config.lr_actor),
            critic_opts: critics
                .iter()
                .map(|c| Adam::new(c.params.len(), config.lr_critic))
                .collect(),
            alpha_opt: Adam::new(1, config.lr_alpha),
            log_alpha: 0.0,
            actor,
            critics,
            targets,
            rng,
            updates: 0,
            work: Work::default(),
            config,
        }
    }

    /// The same agent continuing as `algo`, for fine-tuning: ViSA and CRL (CPC or NCE) share
    /// ψ, φ and the actor; ViSA's φ̂ is dropped, or drawn fresh from `seed`.
    pub fn convert(mut self, algo: Algo, seed: u64) -> Result<Agent, String> {
        let from = self.config.algo;
        if from == algo {
            return Ok(self);
        }
        if !(from.is_contrastive() && algo.is_contrastive()) {
            return Err(format!(
                "a {from} run cannot continue as {algo}: only visa, crl-cpc and crl-nce share networks"
            ));
        }
        if from == Algo::Visa {
            self.critics.truncate(2);
            self.critic_opts.truncate(2);
        } else if algo == Algo::Visa {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let hat = Mlp::new(
                &self
                    .config
                    .critic_widths(2 * self.config.goal_width(), self.config.repr),
                &mut rng,
            )
            .with_layer_norm(self.config.critic_layer_norm);
            self.critics.push(hat);
            if self.config.safe == SafeObjective::FactorCl {
                self.critics.extend(club_critic(self.config.repr, &mut rng));
            }
            for c in &self.critics[2..] {
                self.critic_opts.push(Adam::new(c.params.len(), self.config.lr_critic));
            }
        }
        self.config.algo = algo;
        Ok(self)
    }

    /// Updates completed.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// The entropy temperature in use.
    pub fn alpha(&self) -> f32 {
        self.config.alpha.unwrap_or(self.log_alpha.exp())
    }

    /// The critic networks (ψ, φ, φ̂ for the contrastive learners).
    pub fn critics(&self) -> &[Mlp] {
        &self.critics
    }

    /// Weight and bias count of every network.
    pub fn parameters(&self) -> usize {
        self.actor.params.len() + self.critics.iter().map(|c| c.params.len()).sum::<usize>()
    }

    /// One gradient step on `batch`, with subnormals flushed to zero ([`crate::denormals`]).
    /// On a non-finite term nothing is changed.
    pub fn update(&mut self, batch: &Batch) -> Result<UpdateStats, UpdateError> {
        let b = batch.rows;
        let mut eps = vec![0.0; 2 * b * JOINTS];
        normals(&mut self.rng, &mut eps);
        let (eps1, eps2) = eps.split_at(b * JOINTS);
        flushed(|| {
            let stats = self.gradients(batch, eps1, eps2)?;
            self.step(&stats)?;
            Ok(stats)
        })
    }

    /// Every loss term's gradient, into the update's buffers, for the given policy noise
    /// (`eps` for the actor's samples, `eps_next` for C-learning's bootstrap). Checks each term
    /// and gradient for NaN.
    fn gradients(&mut self, batch: &Batch, eps: &[f32], eps_next: &[f32]) -> Result<UpdateStats, UpdateError> {
        let b = batch.rows;
        assert!(b >= 2, "a contrastive batch needs at least two rows");
        let alpha = self.alpha();
        let fail = |term| UpdateError::NonFinite {
            update: self.updates,
            term,
        };
        if self.config.needs_alt_augmented() && batch.alt_augmented_goal == batch.augmented_goal {
            return Err(UpdateError::NoConditionalNegatives { update: self.updates });
        }
        let mut stats = UpdateStats {
            alpha,
            ..UpdateStats::default()
        };
        let work = &mut self.work;
        work.set_precision(self.config.precision);
        // Sized only: every learner's backward passes write (not add to) each gradient.
        for (g, c) in work.grads.iter_mut().zip(&self.critics) {
            g.resize(c.params.len(), 0.0);
        }
        work.actor_grad.resize(self.actor.params.len(), 0.0);
        let log_prob_mean = match self.config.algo {
            Algo::CrlNce | Algo::CrlCpc | Algo::Visa => contrastive(
                &self.config,
                &self.critics,
                &self.actor,
                batch,
                eps,
                alpha,
                work,
                &mut stats,
            ),
            Algo::CLearning => c_learning(
                &self.config,
                &self.critics,
                &self.targets,
                &self.actor,
                batch,
                [eps, eps_next],
                alpha,
                work,
                &mut stats,
            ),
            Algo::Gcbc => gcbc(&self.actor, self.config.actor_input, batch, work, &mut stats),
        }
        .map_err(fail)?;
        if self.config.bc > 0.0 && self.config.algo != Algo::Gcbc {
            let lp = behaviour_cloning(&self.actor, self.config.actor_input, batch, self.config.bc, true, work);
            stats.actor_loss -= self.config.bc * lp;
        }
        stats.log_prob = log_prob_mean;
        if !stats.critic_loss.is_finite() {
            return Err(fail("critic loss"));
        }
        if !stats.actor_loss.is_finite() {
            return Err(fail("actor loss"));
        }
        for g in &work.grads[..self.critics.len()] {
            if !finite(g) {
                return Err(fail("critic gradient"));
            }
        }
        if !finite(&work.actor_grad) {
            return Err(fail("actor gradient"));
        }
        Ok(stats)
    }

    /// Applies the gradients of the last [`Agent::gradients`]: optimisers, temperature, targets.
    fn step(&mut self, stats: &UpdateStats) -> Result<(), UpdateError> {
        let (alpha, log_prob_mean) = (stats.alpha, stats.log_prob);
        let work = &self.work;
        let fail = |term| UpdateError::NonFinite {
            update: self.updates,
            term,
        };
        // Entropy tuning: loss α·mean(−log π − H̄), gradient with respect to log α.
        let alpha_grad = alpha * (-log_prob_mean - self.config.target_entropy);
        if self.config.algo != Algo::Gcbc && !alpha_grad.is_finite() {
            return Err(fail("entropy temperature gradient"));
        }
        // Optimiser steps, the networks split over both cores.
        let (critics, critic_opts, grads) = (&mut self.critics, &mut self.critic_opts, &work.grads);
        let (actor, actor_opt, actor_grad) = (&mut self.actor, &mut self.actor_opt, &work.actor_grad);
        let mut jobs: Vec<(&mut Mlp, &mut Adam, &Vec<f32>)> = vec![(actor, actor_opt, actor_grad)];
        jobs.extend(
            critics
                .iter_mut()
                .zip(critic_opts.iter_mut())
                .zip(grads)
                .map(|((c, o), g)| (c, o, g)),
        );
        jobs.into_par_iter()
            .for_each(|(net, opt, g)| flushed(|| opt.step(&mut net.params, g)));
        if self.config.alpha.is_none() && self.config.algo != Algo::Gcbc {
            let mut la = [self.log_alpha];
            self.alpha_opt.step(&mut la, &[alpha_grad]);
            self.log_alpha = la[0];
        }
        let tau = self.config.tau;
        for (t, c) in self.targets.iter_mut().zip(&self.critics) {
            for (tp, cp) in t.params.iter_mut().zip(&c.params) {
                *tp += tau * (cp - *tp);
            }
        }
        self.updates += 1;
        Ok(())
    }

    /// The actor's Gaussian for one state and goal: `(μ, log σ)` (raw, before the clip).
    pub fn distribution(&self, state: &[f32; STATE_DIM], goal: &[f32; GOAL_DIM]) -> (Vec<f32>, Vec<f32>) {
        let mut x = [0.0; MAX_ACTOR_INPUT];
        let input = self.config.actor_input;
        input.write(state, goal, &mut x);
        let mut t = Tape::default();
        let out = self.actor.forward(&x[..input.width()], 1, &mut t);
        (out[..JOINTS].to_vec(), out[JOINTS..].to_vec())
    }

    /// The contrastive critic's logits `E(ψ(s_i,a_i), φ(g_j))` for a batch (`rows × rows`), for
    /// offline metrics; `None` for learners without one.
    pub fn logits(&self, batch: &Batch) -> Option<Vec<f32>> {
        if !self.config.algo.is_contrastive() {
            return None;
        }
        let b = batch.rows;
        let z = self.encode_state_actions(&batch.state, &batch.action, b);
        let phi = self.encode_goals(&batch.future_goal, b);
        let mut l = vec![0.0; b * b];
        self.config
            .energy
            .logits(Precision::F32, b, self.config.repr, &z, &phi, &mut l);
        Some(l)
    }

    /// The contrastive critic's ψ(s, a) of `rows` state and action rows (`rows × repr`).
    /// Panics for a learner without one.
    pub fn encode_state_actions(&self, state: &[f32], action: &[f32], rows: usize) -> Vec<f32> {
        let mut tape = Tape::default();
        self.config
            .sa_input(state, action, rows, tape.input_mut(rows, self.config.sa_width()));
        self.critics[0].forward_tape(rows, &mut tape).to_vec()
    }

    /// The contrastive critic's φ(g) of `rows` goals (`rows × repr`). Panics for a learner
    /// without one.
    pub fn encode_goals(&self, goals: &[f32], rows: usize) -> Vec<f32> {
        let mut tape = Tape::default();
        self.critics[1]
            .forward(&self.config.goal_input(goals, rows), rows, &mut tape)
            .to_vec()
    }
}

fn accuracy(l: &[f32], b: usize) -> f32 {
    let hits = (0..b)
        .filter(|&i| {
            let row = &l[i * b..(i + 1) * b];
            row.iter().all(|&x| x <= row[i])
        })
        .count();
    hits as f32 / b as f32
}

type Outcome = Result<f32, &'static str>;

/// `rayon::join` with both halves under the update's flush-to-zero mode (either may run on
/// another worker thread).
fn join<A: FnOnce() -> RA + Send, B: FnOnce() -> RB + Send, RA: Send, RB: Send>(a: A, b: B) -> (RA, RB) {
    rayon::join(|| flushed(a), || flushed(b))
}

/// CRL and ViSA: critic gradients into `work.grads`, actor gradient into `work.actor_grad`.
/// Returns the mean log π of the actor's samples.
///
/// Two phases of two balanced branches each (multiply-accumulates per row in brackets, see
/// `PERF.md`): forwards of ψ and φ [171k] beside φ̂, the actor and the actor's pass through ψ
/// [248k]; then the backwards of ψ and φ [342k] beside the actor's side and φ̂ [407k].
#[allow(clippy::too_many_arguments)]
fn contrastive(
    cfg: &LearnerConfig,
    critics: &[Mlp],
    actor: &Mlp,
    batch: &Batch,
    eps: &[f32],
    alpha: f32,
    work: &mut Work,
    stats: &mut UpdateStats,
) -> Outcome {
    let b = batch.rows;
    let r = cfg.repr;
    let visa = cfg.algo == Algo::Visa;
    let Work {
        tapes,
        actor: actor_tape,
        through,
        grads,
        actor_grad,
        lv,
        lva,
        dlv,
        dlva,
        sum,
        dz,
        dphi,
        dphihat,
        sm_v,
        sm_va,
        z_buf,
        phi_buf,
        club: club_tapes,
        hat_alt,
        dz_club,
        dw_club,
        ..
    } = work;
    let [t_psi, t_phi, t_hat] = tapes;
    let goal_rows: Vec<usize> = (0..b).map(|i| batch.actor_goal_row(i, cfg.random_goal_frac)).collect();
    let (sa_in, g_in) = (cfg.sa_width(), cfg.goal_width());
    cfg.sa_input(&batch.state, &batch.action, b, t_psi.input_mut(b, sa_in));
    let future = cfg.goal_input(&batch.future_goal, b);
    if visa {
        let augmented = cfg.goal_input(&batch.augmented_goal, b);
        concat(&[(&future, g_in), (&augmented, g_in)], b, t_hat.input_mut(b, 2 * g_in));
    }
    {
        let input = cfg.actor_input;
        let (x, w) = (actor_tape.input_mut(b, input.width()), input.width());
        for (i, &gi) in goal_rows.iter().enumerate() {
            input.write(
                &batch.state[i * STATE_DIM..(i + 1) * STATE_DIM],
                &batch.future_goal[gi * GOAL_DIM..(gi + 1) * GOAL_DIM],
                &mut x[i * w..(i + 1) * w],
            );
        }
    }
    // Phase 1: forwards.
    let ((), samples) = join(
        || {
            critics[0].forward_tape(b, t_psi);
            critics[1].forward(&future, b, t_phi);
        },
        || {
            if visa {
                critics[2].forward_tape(b, t_hat);
            }
            let s = sample_actor(actor.forward_tape(b, actor_tape), b, eps);
            cfg.sa_input(&batch.state, &s.actions, b, through.input_mut(b, sa_in));
            critics[0].forward_tape(b, through);
            s
        },
    );
    // Copies, because the backward passes below reuse the tapes.
    z_buf.clear();
    z_buf.extend_from_slice(t_psi.output());
    phi_buf.clear();
    phi_buf.extend_from_slice(t_phi.output());
    let (z, phi) = (&z_buf[..], &phi_buf[..]);

    // The critic's objective on the logits.
    lv.resize(b * b, 0.0);
    cfg.energy.logits(cfg.precision, b, r, z, phi, lv);
    stats.accuracy = accuracy(lv, b);
    dlv.clear();
    dlv.resize(b * b, 0.0);
    sm_v.compute(lv, b);
    let mut loss = match cfg.algo {
        Algo::CrlNce => {
            stats.i_nce = losses::infonce(lv, sm_v, b, 0.0, dlv);
            -losses::binary_nce(lv, b, -1.0, dlv)
        }
        _ => {
            stats.i_nce = losses::infonce(lv, sm_v, b, 0.0, dlv);
            cfg.lse_coef * losses::lse_squared(sm_v, b, cfg.lse_coef, dlv)
        }
    };
    dz_club.clear();
    dz_club.resize(b * r, 0.0);
    dw_club.clear();
    dw_club.resize(b * r, 0.0);
    if visa {
        sum.clear();
        sum.extend(phi.iter().zip(t_hat.output()).map(|(a, c)| a + c));
        lva.resize(b * b, 0.0);
        cfg.energy.logits(cfg.precision, b, r, z, sum, lva);
        dlva.clear();
        dlva.resize(b * b, 0.0);
        sm_va.compute(lva, b);
        let v = losses::Logits { l: lv, sm: sm_v, b };
        let va = losses::Logits { l: lva, sm: sm_va, b };
        let terms = match (cfg.aug, cfg.safe) {
            (Augmentation::OnlyAugment, _) => losses::safe_only_bo(v, va, dlva),
            (_, SafeObjective::Ours) => losses::safe_ours(v, va, cfg.lambda_club, dlv, dlva),
            (_, SafeObjective::Literal) => losses::safe_literal(v, va, cfg.lambda_club, dlv, dlva),
            (_, SafeObjective::Boosted) => losses::safe_boosted(v, va, dlv, dlva),
            (_, SafeObjective::FactorCl) => factorcl(
                (cfg.precision, cfg.lambda_club),
                &critics[3..5],
                club_tapes,
                (z, sum),
                (v, va),
                [dlv, dlva],
                &mut grads[3..5],
                (dz_club, dw_club),
            ),
            (_, SafeObjective::Conditional) => {
                let alt = cfg.goal_input(&batch.alt_augmented_goal, b);
                concat(&[(&future, g_in), (&alt, g_in)], b, hat_alt.input_mut(b, 2 * g_in));
                let hat_alt = critics[2].forward_tape(b, hat_alt);
                let hat = t_hat.output();
                losses::safe_conditional(v, va, z, hat, hat_alt, cfg.lambda_club, [dlv, dlva, dz_club])
            }
        };
        stats.i_nce = terms.i_nce;
        stats.i_bo = terms.i_bo;
        stats.i_club = terms.i_club;
        stats.club_fit = terms.club_fit;
        loss += terms.loss;
        if !stats.i_bo.is_finite() {
            return Err("I_BO term");
        }
        if !stats.i_club.is_finite() {
            return Err("I_CLUB term");
        }
    } else if cfg.algo == Algo::CrlCpc {
        losses::infonce(lv, sm_v, b, -1.0, dlv);
        loss -= stats.i_nce;
    }
    if !stats.i_nce.is_finite() {
        return Err("I_NCE term");
    }
    stats.critic_loss = loss;
    dz.clear();
    dz.resize(b * r, 0.0);
    dphi.clear();
    dphi.resize(b * r, 0.0);
    dphihat.clear();
    dphihat.resize(b * r, 0.0);
    match cfg.energy {
        Energy::Dot if visa => {
            // L_va = Z(Φ+Φ̂)ᵀ is linear in the goal side, so with D = dL_v + dL_va:
            // dZ = D·Φ + dL_va·Φ̂, dΦ = Dᵀ·Z, dΦ̂ = dL_vaᵀ·Z — one product fewer than the
            // generic path below, and the rounding the committed runs were made with.
            for (d, a) in dlv.iter_mut().zip(dlva.iter()) {
                *d += a;
            }
            Energy::Dot.backward(cfg.precision, b, r, z, phi, lv, dlv, dz, dphi);
            gemm(cfg.precision, b, b, r, 1.0, dlva, false, t_hat.output(), false, 1.0, dz);
            gemm(cfg.precision, b, b, r, 1.0, dlva, true, z, false, 0.0, dphihat);
        }
        energy => {
            // L_v = E(Z, Φ) and, for ViSA, L_va = E(Z, Φ + Φ̂): φ̂'s gradient is the second
            // pair's goal side, and φ's gets both pairs' goal sides.
            energy.backward(cfg.precision, b, r, z, phi, lv, dlv, dz, dphi);
            if visa {
                energy.backward(cfg.precision, b, r, z, sum, lva, dlva, dz, dphihat);
                for (d, a) in dphi.iter_mut().zip(dphihat.iter()) {
                    *d += a;
                }
            }
        }
    }
    if visa && matches!(cfg.safe, SafeObjective::FactorCl | SafeObjective::Conditional) {
        // The CLUB estimators' gradients: into ψ, and into the goal side φ + φ̂ of L_va.
        for (d, c) in dz.iter_mut().zip(dz_club.iter()) {
            *d += c;
        }
        for ((p, h), w) in dphi.iter_mut().zip(dphihat.iter_mut()).zip(dw_club.iter()) {
            *p += w;
            *h += w;
        }
    }
    // The actor's loss mean(α·log π(ã|s,g) − E(ψ(s,ã), φ(g))) with the critic frozen; φ(g)
    // reuses the critic's φ rows, because the actor's goals are rows' future goals.
    let zpi = through.output();
    let mut q = 0.0;
    let mut dzpi = vec![0.0; b * r];
    for (i, &gi) in goal_rows.iter().enumerate() {
        let (pg, zi) = (&phi[gi * r..(gi + 1) * r], &zpi[i * r..(i + 1) * r]);
        let e = cfg.energy.pair(zi, pg);
        q += e;
        cfg.energy
            .actor_grad_z(zi, pg, e, b as f32, &mut dzpi[i * r..(i + 1) * r]);
    }
    let lp = samples.log_prob.iter().sum::<f32>() / b as f32;
    stats.actor_loss = alpha * lp - q / b as f32;

    // Phase 2: backwards.
    let (g_psi, rest) = grads.split_at_mut(1);
    let (g_phi, g_hat) = rest.split_at_mut(1);
    join(
        || {
            critics[0].backward(t_psi, dz, ParamGrad::Set(&mut g_psi[0]), None);
            critics[1].backward(t_phi, dphi, ParamGrad::Set(&mut g_phi[0]), None);
        },
        || {
            let mut dx = vec![0.0; b * sa_in];
            critics[0].backward(through, &dzpi, ParamGrad::Skip, Some(&mut dx));
            let da: Vec<f32> = dx
                .chunks_exact(sa_in)
                .flat_map(|row| row[STATE_DIM..STATE_DIM + JOINTS].iter().copied())
                .collect();
            let dout = actor_output_grad(&samples, &da, alpha, b);
            actor.backward(actor_tape, &dout, ParamGrad::Set(actor_grad), None);
            if visa {
                critics[2].backward(t_hat, dphihat, ParamGrad::Set(&mut g_hat[0]), None);
            }
        },
    );
    Ok(lp)
}

/// `factorcl`'s CLUB critic c_ω(ψ_i, w_j) = g_ω(ψ_i)ᵀh_ω(w_j), w = φ + φ̂ the boosted goal
/// side: fitted by InfoNCE (its parameter gradients into `grads`, the features held fixed),
/// and, frozen, giving the encoders the gradient of λ·I_CLUB into ψ (`dz`) and into w (`dw`).
/// Both steps of FactorCL's alternation in every update, from the same parameters.
/// The estimator study (`mi`) runs this same step on its Gaussians.
#[allow(clippy::too_many_arguments)]
pub(crate) fn factorcl(
    (precision, lambda): (Precision, f32),
    nets: &[Mlp],
    tapes: &mut [Tape; 2],
    (z, w): (&[f32], &[f32]),
    (v, va): (losses::Logits, losses::Logits),
    [dlv, dlva]: [&mut [f32]; 2],
    grads: &mut [Vec<f32>],
    (dz, dw): (&mut [f32], &mut [f32]),
) -> losses::SafeTerms {
    let (b, rc) = (v.b, nets[0].outputs());
    let [tg, th] = tapes;
    let gz = nets[0].forward(z, b, tg).to_vec();
    let hw = nets[1].forward(w, b, th).to_vec();
    let mut lc = vec![0.0; b * b];
    gemm(precision, b, rc, b, 1.0, &gz, false, &hw, true, 0.0, &mut lc);
    let sm = Softmax::of(&lc, b);
    let (mut fit, mut enc) = (vec![0.0; b * b], vec![0.0; b * b]);
    let c = losses::Logits { l: &lc, sm: &sm, b };
    let terms = losses::safe_factorcl(v, va, c, lambda, [dlv, dlva, &mut fit, &mut enc]);
    // L_c = G·Hᵀ: dG = dL_c·H, dH = dL_cᵀ·G, once per gradient.
    let (mut dg, mut dh) = (vec![0.0; b * rc], vec![0.0; b * rc]);
    for (d, into_params) in [(&fit, true), (&enc, false)] {
        gemm(precision, b, b, rc, 1.0, d, false, &hw, false, 0.0, &mut dg);
        gemm(precision, b, b, rc, 1.0, d, true, &gz, false, 0.0, &mut dh);
        let (g0, g1) = grads.split_at_mut(1);
        if into_params {
            nets[0].backward(tg, &dg, ParamGrad::Set(&mut g0[0]), None);
            nets[1].backward(th, &dh, ParamGrad::Set(&mut g1[0]), None);
        } else {
            nets[0].backward(tg, &dg, ParamGrad::Skip, Some(&mut *dz));
            nets[1].backward(th, &dh, ParamGrad::Skip, Some(&mut *dw));
        }
    }
    terms
}

/// Behaviour cloning: `scale · ∂(−mean log π(a_data | s, goal(s_v)))` into the actor gradient,
/// added to it when `add` (else written). Returns the mean log-likelihood. GCBC is this alone;
/// fine-tuning adds it to the RL actor loss (`--bc`).
fn behaviour_cloning(actor: &Mlp, input: ActorInput, batch: &Batch, scale: f32, add: bool, work: &mut Work) -> f32 {
    let b = batch.rows;
    input.write_rows(
        &batch.state,
        &batch.future_goal,
        b,
        work.actor.input_mut(b, input.width()),
    );
    let out = actor.forward_tape(b, &mut work.actor);
    let mut dout = vec![0.0; b * 2 * JOINTS];
    let mut lp = 0.0;
    let inv = 1.0 / b as f32;
    for r in 0..b {
        for k in 0..JOINTS {
            let o = r * 2 * JOINTS;
            let (l, dmu, dls) =
                losses::tanh_gaussian_log_prob(out[o + k], out[o + JOINTS + k], batch.action[r * JOINTS + k]);
            lp += l;
            dout[o + k] = -scale * dmu * inv;
            dout[o + JOINTS + k] = -scale * dls * inv;
        }
    }
    let grad = if add {
        ParamGrad::Add(&mut work.actor_grad)
    } else {
        ParamGrad::Set(&mut work.actor_grad)
    };
    actor.backward(&mut work.actor, &dout, grad, None);
    lp * inv
}

/// GCBC: maximise log π(a_data | s, goal(s_v)). Returns the mean log-likelihood.
fn gcbc(actor: &Mlp, input: ActorInput, batch: &Batch, work: &mut Work, stats: &mut UpdateStats) -> Outcome {
    let lp = behaviour_cloning(actor, input, batch, 1.0, false, work);
    stats.actor_loss = -lp;
    Ok(lp)
}

/// C-learning (TD): twin classifiers C(s,a,g) = σ(f), half the rows with the next state as a
/// positive (weight 1−γ), half with another row's goal labelled γw/(1+γw) (weight 1+γw), w from
/// the target critics at (s′, π(s′,g)). The actor maximises min(f₁, f₂), i.e. log w.
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
fn c_learning(
    cfg: &LearnerConfig,
    critics: &[Mlp],
    targets: &[Mlp],
    actor: &Mlp,
    batch: &Batch,
    eps: [&[f32]; 2],
    alpha: f32,
    work: &mut Work,
    stats: &mut UpdateStats,
) -> Outcome {
    let b = batch.rows;
    let gamma = cfg.gamma as f32;
    let w_in = STATE_DIM + JOINTS + GOAL_DIM;
    let half = b / 2;
    // Goals: positives are goal(s_{t+1}); negatives another row's future goal.
    let goals: Vec<f32> = (0..b)
        .flat_map(|i| {
            let (src, row) = if i < half {
                (&batch.next_goal, i)
            } else {
                (&batch.future_goal, (i + 1) % b)
            };
            src[row * GOAL_DIM..(row + 1) * GOAL_DIM].to_vec()
        })
        .collect();
    // w at (s′, π(s′, g)) from the targets.
    let mut x = vec![0.0; b * cfg.actor_input.width()];
    cfg.actor_input.write_rows(&batch.next_state, &goals, b, &mut x);
    let mut t = Tape::new(cfg.precision);
    let next = sample_actor(actor.forward(&x, b, &mut t), b, eps[1]);
    let mut xn = vec![0.0; b * w_in];
    concat(
        &[
            (&batch.next_state, STATE_DIM),
            (&next.actions, JOINTS),
            (&goals, GOAL_DIM),
        ],
        b,
        &mut xn,
    );
    let f1 = targets[0].forward(&xn, b, &mut work.target[0]).to_vec();
    let f2 = targets[1].forward(&xn, b, &mut work.target[1]);
    let w: Vec<f32> = f1
        .iter()
        .zip(f2)
        .map(|(a, c)| a.min(*c).exp().clamp(0.0, cfg.w_clip))
        .collect();
    // Classifier loss on the data.
    let mut xd = vec![0.0; b * w_in];
    concat(
        &[(&batch.state, STATE_DIM), (&batch.action, JOINTS), (&goals, GOAL_DIM)],
        b,
        &mut xd,
    );
    let mut critic_loss = 0.0;
    for c in 0..2 {
        let f = critics[c].forward(&xd, b, &mut work.tapes[c]).to_vec();
        let mut df = vec![0.0; b];
        for i in 0..b {
            let (y, weight) = if i < half {
                (1.0, 1.0 - gamma)
            } else {
                (gamma * w[i] / (1.0 + gamma * w[i]), 1.0 + gamma * w[i])
            };
            let x = f[i];
            critic_loss += weight * (x.max(0.0) - y * x + (-x.abs()).exp().ln_1p()) / b as f32;
            df[i] = weight * (1.0 / (1.0 + (-x).exp()) - y) / b as f32;
        }
        critics[c].backward(&mut work.tapes[c], &df, ParamGrad::Set(&mut work.grads[c]), None);
    }
    stats.critic_loss = critic_loss;
    // Actor: mean(α·log π − min(f₁, f₂)) at (s, ã, g) with the actor's goals.
    let goal_rows: Vec<usize> = (0..b).map(|i| batch.actor_goal_row(i, cfg.random_goal_frac)).collect();
    let ag: Vec<f32> = goal_rows
        .iter()
        .flat_map(|&g| batch.future_goal[g * GOAL_DIM..(g + 1) * GOAL_DIM].to_vec())
        .collect();
    let input = cfg.actor_input;
    input.write_rows(&batch.state, &ag, b, work.actor.input_mut(b, input.width()));
    let out = actor.forward_tape(b, &mut work.actor);
    let s = sample_actor(out, b, eps[0]);
    let mut xa = vec![0.0; b * w_in];
    concat(
        &[(&batch.state, STATE_DIM), (&s.actions, JOINTS), (&ag, GOAL_DIM)],
        b,
        &mut xa,
    );
    let q1 = critics[0].forward(&xa, b, &mut work.through).to_vec();
    let q2 = critics[1].forward(&xa, b, &mut work.through2).to_vec();
    let mut da = vec![0.0; b * JOINTS];
    let mut q = 0.0;
    for c in 0..2 {
        let dq: Vec<f32> = (0..b)
            .map(|i| {
                let pick = if c == 0 { q1[i] <= q2[i] } else { q1[i] > q2[i] };
                if pick {
                    -1.0 / b as f32
                } else {
                    0.0
                }
            })
            .collect();
        let mut dx = vec![0.0; b * w_in];
        let tape = if c == 0 { &mut work.through } else { &mut work.through2 };
        critics[c].backward(tape, &dq, ParamGrad::Skip, Some(&mut dx));
        for i in 0..b {
            for k in 0..JOINTS {
                da[i * JOINTS + k] += dx[i * w_in + STATE_DIM + k];
            }
        }
    }
    for i in 0..b {
        q += q1[i].min(q2[i]);
    }
    let lp = s.log_prob.iter().sum::<f32>() / b as f32;
    let dout = actor_output_grad(&s, &da, alpha, b);
    actor.backward(&mut work.actor, &dout, ParamGrad::Set(&mut work.actor_grad), None);
    stats.actor_loss = alpha * lp - q / b as f32;
    if !w.iter().all(|v| v.is_finite()) {
        return Err("C-learning importance weight");
    }
    Ok(lp)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny(algo: Algo) -> Agent {
        tiny_with_octaves(algo, 0)
    }

    fn tiny_with_octaves(algo: Algo, angle_octaves: usize) -> Agent {
        let config = LearnerConfig {
            batch: 6,
            hidden: vec![8, 8],
            repr: 4,
            angle_octaves,
            ..LearnerConfig::new(algo)
        };
        Agent::new(config, 5)
    }

    #[test]
    fn harmonics_are_the_multiple_angles() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let theta: Vec<f64> = (0..50).map(|_| rng.random_range(-3.2..3.2)).collect();
        // Rows of width 3 with the unit vector at column 1.
        let x: Vec<f32> = theta
            .iter()
            .flat_map(|t| [7.0, t.cos() as f32, t.sin() as f32])
            .collect();
        // The octaves, every integer multiple up to 9, and a sparse mixture.
        for multiples in [vec![2, 4, 8], (2..=9).collect(), vec![3, 6, 7, 14]] {
            let n = multiples.len();
            let h = harmonics(&x, 3, 1, theta.len(), &multiples);
            for (r, t) in theta.iter().enumerate() {
                for (k, &m) in multiples.iter().enumerate() {
                    let a = f64::from(m) * t;
                    let (c, s) = (h[r * 2 * n + 2 * k], h[r * 2 * n + 2 * k + 1]);
                    assert!(
                        (f64::from(c) - a.cos()).abs() < 1e-5 && (f64::from(s) - a.sin()).abs() < 1e-5,
                        "θ {t}, m {m}"
                    );
                }
            }
        }
        assert!(harmonics(&x, 3, 1, theta.len(), &[]).is_empty());
    }

    /// The critic's inputs with harmonics: the valve's are taken from the state's valve
    /// columns (the contract's layout), the goal's from the goal.
    #[test]
    fn the_critic_sees_the_harmonics_of_the_state_valve_and_of_the_goal() {
        let cfg = tiny_with_octaves(Algo::Visa, 2).config;
        let obs = visa_runtime::contract::ObservationInput {
            joints: [0.1; JOINTS],
            valve: 0.7,
            last_action: [0.2; JOINTS],
            goal: -1.1,
        };
        let mut x = vec![0.0; cfg.sa_width()];
        cfg.sa_input(&obs.state(), &[0.3; JOINTS], 1, &mut x);
        assert_eq!(&x[..STATE_DIM], &obs.state());
        assert_eq!(&x[STATE_DIM..STATE_DIM + JOINTS], &[0.3; JOINTS]);
        for (k, m) in [2.0f64, 4.0].iter().enumerate() {
            let (c, s) = (x[STATE_DIM + JOINTS + 2 * k], x[STATE_DIM + JOINTS + 2 * k + 1]);
            assert!((f64::from(c) - (m * 0.7).cos()).abs() < 1e-5 && (f64::from(s) - (m * 0.7).sin()).abs() < 1e-5);
        }
        let g = cfg.goal_input(&obs.goal(), 1);
        assert_eq!(g.len(), cfg.goal_width());
        assert!((f64::from(g[4]) - (-4.4f64).cos()).abs() < 1e-5 && (f64::from(g[5]) - (-4.4f64).sin()).abs() < 1e-5);
        // Integer harmonics 2…4: three pairs, the odd one (3θ) third and fourth.
        let cfg = LearnerConfig {
            angle_octaves: 0,
            angle_harmonics: 4,
            ..cfg
        };
        let g = cfg.goal_input(&obs.goal(), 1);
        assert_eq!(g.len(), GOAL_DIM + 6);
        assert!((f64::from(g[4]) - (-3.3f64).cos()).abs() < 1e-5 && (f64::from(g[5]) - (-3.3f64).sin()).abs() < 1e-5);
        let mut x = vec![0.0; cfg.sa_width()];
        cfg.sa_input(&obs.state(), &[0.3; JOINTS], 1, &mut x);
        assert_eq!(x.len(), STATE_DIM + JOINTS + 6);
        assert!((f64::from(x[STATE_DIM + JOINTS + 6 - 2]) - (2.8f64).cos()).abs() < 1e-5);
    }

    /// Every learner's critic and actor gradients against central differences of its own
    /// losses, along a random direction per network (f32 losses, so a directional check is
    /// far better conditioned than per-parameter ones).
    #[test]
    fn update_gradients_match_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        // Every learner, and ViSA and CRL with fine-tuning's behaviour-cloning term.
        let cases = Algo::ALL
            .map(|a| (a, 0.0))
            .into_iter()
            .chain([(Algo::Visa, 0.5), (Algo::CrlCpc, 0.5)])
            .map(|(a, bc)| (a, bc, 0, Energy::Dot, false))
            // And the contrastive critics with angle harmonics in their inputs, with the
            // L2 energy, and every critic layer-normalised.
            .chain([Algo::Visa, Algo::CrlCpc, Algo::CrlNce].map(|a| (a, 0.0, 2, Energy::Dot, false)))
            .chain([Algo::Visa, Algo::CrlCpc, Algo::CrlNce].map(|a| (a, 0.0, 0, Energy::L2, false)))
            .chain([Algo::Visa, Algo::CrlCpc, Algo::CrlNce, Algo::CLearning].map(|a| (a, 0.0, 0, Energy::Dot, true)));
        for (algo, bc, octaves, energy, layer_norm) in cases {
            let mut agent = tiny_with_octaves(algo, octaves);
            agent.config.bc = bc;
            agent.config.energy = energy;
            for c in agent.critics.iter_mut().chain(&mut agent.targets) {
                c.layer_norm = layer_norm;
            }
            // A normalised layer puts every unit near its ReLU's kink (the standardised
            // product is O(1) around 0): CRL-NCE's φ crosses one within 2e-3 here, and
            // the difference converges to the analytic value from 1e-3 down.
            let h = if layer_norm { 1e-3 } else { 2e-3 };
            let label = format!("{algo} (bc {bc}, octaves {octaves}, energy {energy}, layer norm {layer_norm})");
            assert_gradients_match(&mut agent, &mut rng, h, &label);
        }
    }

    /// Every SaFE reading's gradients, `factorcl`'s CLUB critic and `conditional`'s
    /// ψ-only CLUB included, against central differences of the loss each network descends.
    #[test]
    fn every_safe_reading_has_the_gradient_of_its_loss() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        for safe in SafeObjective::ALL {
            for seed in 0..4 {
                let config = LearnerConfig {
                    safe,
                    lambda_club: 0.7,
                    ..tiny_with_octaves(Algo::Visa, 2 * (seed % 2) as usize).config
                };
                let mut agent = Agent::new(config, seed);
                let nets = if safe == SafeObjective::FactorCl { 5 } else { 3 };
                assert_eq!(agent.critics.len(), nets, "{safe}");
                let label = format!("visa --safe {safe}, seed {seed}");
                assert_critic_gradients_match(&mut agent, &mut rng, &label);
            }
        }
    }

    /// [`assert_gradients_match`] for the critics along directions in their output layers
    /// alone: the losses are smooth functions of the features, so no ReLU kink lies in the
    /// way of the central difference and the check is exact to f32 rounding at any seed. The
    /// deeper layers' backward is the shared [`Mlp::backward`], checked above.
    fn assert_critic_gradients_match(agent: &mut Agent, rng: &mut ChaCha8Rng, label: &str) {
        let batch = Batch::random(6, rng);
        let mut eps = vec![0.0; 2 * 6 * JOINTS];
        normals(rng, &mut eps);
        let (e1, e2) = eps.split_at(6 * JOINTS);
        agent.gradients(&batch, e1, e2).expect("finite");
        for net in 0..agent.critics.len() {
            let grad = agent.work.grads[net].clone();
            let (i, o, _, _) = agent.critics[net].layers().last().expect("a layer");
            let last = grad.len() - (i * o + o);
            let mut d: Vec<f32> = (0..grad.len())
                .map(|k| if k >= last { rng.random_range(-1.0..1.0) } else { 0.0 })
                .collect();
            let norm = d.iter().map(|x| x * x).sum::<f32>().sqrt();
            d.iter_mut().for_each(|x| *x /= norm);
            let analytic: f32 = grad.iter().zip(&d).map(|(g, x)| g * x).sum();
            let h = 5e-3;
            let loss_at = |sign: f32| {
                let mut a = agent.clone();
                for (p, x) in a.critics[net].params.iter_mut().zip(&d) {
                    *p += sign * h * x;
                }
                let st = a.gradients(&batch, e1, e2).expect("finite");
                critic_loss_of(&a.config, net, &st)
            };
            let fd = (loss_at(1.0) - loss_at(-1.0)) / (2.0 * h);
            assert!(
                (fd - analytic).abs() < 0.01 * analytic.abs() + 2e-4,
                "{label} critic network {net}: finite difference {fd} vs analytic {analytic}"
            );
        }
    }

    /// `conditional` refuses a batch whose rows' second augmented states were never drawn
    /// (its CLUB would be 0), and changes no weight.
    #[test]
    fn conditional_refuses_rows_without_a_second_augmented_state() {
        let config = LearnerConfig {
            safe: SafeObjective::Conditional,
            ..tiny(Algo::Visa).config
        };
        let mut agent = Agent::new(config, 1);
        let before = agent.clone();
        let mut batch = Batch::random(6, &mut ChaCha8Rng::seed_from_u64(4));
        batch.alt_augmented_goal = batch.augmented_goal.clone();
        let err = agent.update(&batch).unwrap_err();
        assert_eq!(err, UpdateError::NoConditionalNegatives { update: 0 });
        assert!(err.to_string().contains("redraw_augmented"), "{err}");
        assert_eq!((&agent.actor, &agent.critics), (&before.actor, &before.critics));
        // The other readings do not need them.
        let mut boosted = tiny(Algo::Visa);
        assert!(boosted.update(&batch).is_ok());
    }

    /// The loss that critic network `net` descends: the critic loss, less what a reading
    /// keeps away from that network (`conditional`'s CLUB from φ̂), or c_ω's own InfoNCE fit.
    fn critic_loss_of(cfg: &LearnerConfig, net: usize, st: &UpdateStats) -> f32 {
        match (cfg.algo, cfg.safe, net) {
            (Algo::Visa, SafeObjective::FactorCl, 3 | 4) => -st.club_fit,
            (Algo::Visa, SafeObjective::Conditional, 2) => st.critic_loss - cfg.lambda_club * st.i_club,
            _ => st.critic_loss,
        }
    }

    /// Checks every network's analytic gradient of its loss (the actor's and each critic's)
    /// along a random direction against a central difference of step `h`.
    fn assert_gradients_match(agent: &mut Agent, rng: &mut ChaCha8Rng, h: f32, label: &str) {
        let batch = Batch::random(6, rng);
        let mut eps = vec![0.0; 2 * 6 * JOINTS];
        normals(rng, &mut eps);
        let (e1, e2) = eps.split_at(6 * JOINTS);
        agent.gradients(&batch, e1, e2).expect("finite");
        let nets = agent.critics.len() + 1;
        for net in 0..nets {
            let grad = if net == 0 {
                agent.work.actor_grad.clone()
            } else {
                agent.work.grads[net - 1].clone()
            };
            let n = grad.len();
            let mut d: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let norm = d.iter().map(|x| x * x).sum::<f32>().sqrt();
            d.iter_mut().for_each(|x| *x /= norm);
            let analytic: f32 = grad.iter().zip(&d).map(|(g, x)| g * x).sum();
            let loss_at = |sign: f32| {
                let mut a = agent.clone();
                let params = if net == 0 {
                    &mut a.actor.params
                } else {
                    &mut a.critics[net - 1].params
                };
                for (p, x) in params.iter_mut().zip(&d) {
                    *p += sign * h * x;
                }
                let st = a.gradients(&batch, e1, e2).expect("finite");
                if net == 0 {
                    st.actor_loss
                } else {
                    critic_loss_of(&a.config, net - 1, &st)
                }
            };
            let fd = (loss_at(1.0) - loss_at(-1.0)) / (2.0 * h);
            assert!(
                (fd - analytic).abs() < 0.02 * analytic.abs() + 1e-3,
                "{label} network {net}: finite difference {fd} vs analytic {analytic}"
            );
        }
    }

    /// A critic deeper than the actor (`critic_hidden`): the critics get the extra layer, the
    /// actor (the exported policy) keeps its shape, and every gradient still matches.
    #[test]
    fn critics_can_be_deeper_than_the_actor() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        for algo in [Algo::Visa, Algo::CrlCpc, Algo::CrlNce, Algo::CLearning] {
            let config = LearnerConfig {
                batch: 6,
                hidden: vec![8, 8],
                critic_hidden: Some(vec![8, 8, 8]),
                repr: 4,
                ..LearnerConfig::new(algo)
            };
            config.validate().expect("valid");
            let mut agent = Agent::new(config, 5);
            assert_eq!(agent.actor.sizes.len(), 4, "{algo}: input, two hidden, output");
            assert!(!agent.critics.is_empty());
            for c in agent.critics.iter().chain(&agent.targets) {
                assert_eq!(c.sizes.len(), 5, "{algo}: input, three hidden, output");
                assert_eq!(&c.sizes[1..4], &[8, 8, 8]);
            }
            assert_gradients_match(&mut agent, &mut rng, 2e-3, &format!("{algo} with a deeper critic"));
        }
        let empty = LearnerConfig {
            critic_hidden: Some(vec![]),
            ..LearnerConfig::new(Algo::Visa)
        };
        assert!(empty.validate().is_err(), "a critic without hidden layers is refused");
    }

    /// bf16 products perturb each gradient (measured 0.5–6.5 % of its norm here: bf16 keeps 8
    /// bits, and a gradient is a sum with much cancellation) but not its direction; a wrong
    /// packing or transpose would be off by ~100 %.
    #[test]
    fn bf16_gradients_agree_with_f32_ones() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for algo in [Algo::Visa, Algo::CrlCpc, Algo::CrlNce, Algo::CLearning, Algo::Gcbc] {
            let config = LearnerConfig {
                batch: 64,
                hidden: vec![64, 64],
                repr: 16,
                ..LearnerConfig::new(algo)
            };
            let batch = Batch::random(64, &mut rng);
            let mut eps = vec![0.0; 2 * 64 * JOINTS];
            normals(&mut rng, &mut eps);
            let (e1, e2) = eps.split_at(64 * JOINTS);
            let grads = |precision| {
                let mut agent = Agent::new(
                    LearnerConfig {
                        precision,
                        ..config.clone()
                    },
                    3,
                );
                agent.gradients(&batch, e1, e2).expect("finite");
                let mut all = vec![agent.work.actor_grad.clone()];
                all.extend(agent.work.grads[..agent.critics.len()].iter().cloned());
                all
            };
            let (exact, rounded) = (grads(Precision::F32), grads(Precision::Bf16));
            for (net, (g, h)) in exact.iter().zip(&rounded).enumerate() {
                let dot: f64 = g.iter().zip(h).map(|(a, b)| *a as f64 * *b as f64).sum();
                let (ng, nh) = (
                    g.iter().map(|a| (*a as f64).powi(2)).sum::<f64>().sqrt(),
                    h.iter().map(|a| (*a as f64).powi(2)).sum::<f64>().sqrt(),
                );
                let err: f64 = g
                    .iter()
                    .zip(h)
                    .map(|(a, b)| (*a as f64 - *b as f64).powi(2))
                    .sum::<f64>()
                    .sqrt();
                assert!(ng > 0.0, "{algo} network {net}: zero gradient");
                assert!(
                    err < 0.1 * ng && dot / (ng * nh) > 0.995,
                    "{algo} network {net}: bf16 gradient off by {:.2} % (cosine {})",
                    100.0 * err / ng,
                    dot / (ng * nh)
                );
            }
        }
    }

    #[test]
    fn a_nan_in_the_batch_is_refused_without_touching_the_weights() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for algo in Algo::ALL {
            let mut agent = tiny(algo);
            let before = agent.clone();
            let mut batch = Batch::random(6, &mut rng);
            batch.state[3] = f32::NAN;
            let err = agent.update(&batch).expect_err("NaN must be refused");
            assert!(matches!(err, UpdateError::NonFinite { update: 0, .. }), "{err}");
            assert_eq!(agent.actor, before.actor, "{algo}");
            assert_eq!(agent.critics, before.critics, "{algo}");
            assert!(err.to_string().contains("not finite"), "{err}");
        }
    }

    #[test]
    fn algo_names_round_trip_and_unknown_ones_are_named() {
        for a in Algo::ALL {
            assert_eq!(a.name().parse::<Algo>(), Ok(a));
        }
        let e = "sac".parse::<Algo>().unwrap_err().to_string();
        assert!(e.contains("sac") && e.contains("visa"), "{e}");
    }
}
