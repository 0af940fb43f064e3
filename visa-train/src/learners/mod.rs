//! The learners: CRL (NCE and CPC), ViSA, C-learning and GCBC, sharing the tanh-Gaussian
//! actor with automatic entropy tuning (`../shared/docs/algorithm.md`). One file per learner,
//! each with its update read top to bottom: [`crl`], [`visa`], [`c_learning`], [`gcbc`];
//! [`contrastive`] holds the encoders and the two phases CRL and ViSA share, [`actor`] the
//! policy's sampling and its gradient, [`config`] every setting with its default.
//!
//! An update computes every gradient from the same parameters (the actor's pass through the
//! critic uses the critic before its step, as a joint `jax.grad` would), checks each loss term
//! and gradient for NaN, and only then steps the optimisers: a bad batch never reaches the
//! weights. The critic and the actor branches run on both cores.

use std::fmt;
use std::str::FromStr;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::losses::Softmax;
use crate::nn::denormals::flushed;
use crate::nn::gemm::Precision;
use crate::nn::{Adam, Mlp, Tape};

pub mod actor;
mod batch;
pub mod c_learning;
pub mod config;
pub mod contrastive;
pub mod crl;
pub mod gcbc;
pub mod visa;

pub use batch::Batch;
pub(crate) use config::LearnerConfigV15;
pub use config::{InvalidLearner, LearnerConfig, CLUB_CRITIC_HIDDEN};
pub use visa::SafeObjective;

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
    /// The reading's CLUB estimate (ViSA; see [`visa::SafeTerms::i_club`]).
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
    /// Critic networks: ψ, φ, φ̂ (contrastive; `factorcl` adds its CLUB critic's two) or
    /// C₁, C₂ (C-learning); none for GCBC.
    critics: Vec<Mlp>,
    critic_opts: Vec<Adam>,
    /// C-learning's Polyak targets.
    targets: Vec<Mlp>,
    log_alpha: f32,
    alpha_opt: Adam,
    rng: ChaCha8Rng,
    updates: u64,
    #[serde(skip)]
    buffers: UpdateBuffers,
}

/// [`Agent`] as checkpoints before v16 hold it: its settings without the widths (the
/// claw's), the rest field for field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct AgentV15 {
    config: LearnerConfigV15,
    actor: Mlp,
    actor_opt: Adam,
    critics: Vec<Mlp>,
    critic_opts: Vec<Adam>,
    targets: Vec<Mlp>,
    log_alpha: f32,
    alpha_opt: Adam,
    rng: ChaCha8Rng,
    updates: u64,
}

impl From<AgentV15> for Agent {
    fn from(a: AgentV15) -> Agent {
        Agent {
            config: a.config.into(),
            actor: a.actor,
            actor_opt: a.actor_opt,
            critics: a.critics,
            critic_opts: a.critic_opts,
            targets: a.targets,
            log_alpha: a.log_alpha,
            alpha_opt: a.alpha_opt,
            rng: a.rng,
            updates: a.updates,
            buffers: UpdateBuffers::default(),
        }
    }
}

#[cfg(test)]
impl From<Agent> for AgentV15 {
    fn from(a: Agent) -> AgentV15 {
        AgentV15 {
            config: a.config.into(),
            actor: a.actor,
            actor_opt: a.actor_opt,
            critics: a.critics,
            critic_opts: a.critic_opts,
            targets: a.targets,
            log_alpha: a.log_alpha,
            alpha_opt: a.alpha_opt,
            rng: a.rng,
            updates: a.updates,
        }
    }
}

/// Tapes and gradient buffers reused by every update, so that an update allocates little.
#[derive(Debug, Clone, Default)]
pub struct UpdateBuffers {
    /// ψ, φ, φ̂ (contrastive) or C₁, C₂ (C-learning) on the batch.
    tapes: [Tape; 3],
    actor: Tape,
    /// The critic at the actor's sampled actions: ψ(s, ã), or C₁ and C₂ (C-learning).
    at_policy: [Tape; 2],
    /// C-learning's targets at (s′, π(s′, g)).
    target: [Tape; 2],
    /// `factorcl`'s CLUB critic (g_ω, h_ω).
    club: [Tape; 2],
    /// φ̂ at the conditional negatives (`conditional`).
    hat_alt: Tape,
    /// Parameter gradients of each critic network, in `Agent::critics` order.
    grads: [Vec<f32>; 5],
    actor_grad: Vec<f32>,
    /// L_v, L_va and their gradients.
    lv: Vec<f32>,
    lva: Vec<f32>,
    dlv: Vec<f32>,
    dlva: Vec<f32>,
    /// φ + φ̂, the boosted critic's goal side.
    sum: Vec<f32>,
    /// Gradients into ψ, φ and φ̂'s outputs.
    dz: Vec<f32>,
    dphi: Vec<f32>,
    dphihat: Vec<f32>,
    /// Copies of ψ and φ's outputs (the backward passes reuse the tapes).
    z_buf: Vec<f32>,
    phi_buf: Vec<f32>,
    sm_v: Softmax,
    sm_va: Softmax,
    /// The CLUB estimators' gradients into ψ and into the goal side φ + φ̂.
    dz_club: Vec<f32>,
    dw_club: Vec<f32>,
}

impl UpdateBuffers {
    fn set_precision(&mut self, p: Precision) {
        let UpdateBuffers {
            tapes,
            actor,
            at_policy,
            target,
            club,
            hat_alt,
            ..
        } = self;
        for t in tapes
            .iter_mut()
            .chain([actor, hat_alt])
            .chain(at_policy.iter_mut())
            .chain(target.iter_mut())
            .chain(club.iter_mut())
        {
            t.precision = p;
        }
    }
}

/// Scratch holds no state between updates, so any two are equal (agents compare by weights,
/// optimiser state and RNG).
impl PartialEq for UpdateBuffers {
    fn eq(&self, _: &UpdateBuffers) -> bool {
        true
    }
}

/// What a learner's gradient pass returns: the mean log π of the actor's samples (of the data,
/// for GCBC), or the name of the loss term that stopped being a number.
pub(crate) type TermResult = Result<f32, &'static str>;

/// `rayon::join` with both halves under the update's flush-to-zero mode (either may run on
/// another worker thread).
pub(crate) fn join<A: FnOnce() -> RA + Send, B: FnOnce() -> RB + Send, RA: Send, RB: Send>(a: A, b: B) -> (RA, RB) {
    rayon::join(|| flushed(a), || flushed(b))
}

/// Copies column blocks (each `width` wide, row-major) side by side into `out`.
pub(crate) fn concat(blocks: &[(&[f32], usize)], rows: usize, out: &mut [f32]) {
    let width: usize = blocks.iter().map(|b| b.1).sum();
    for r in 0..rows {
        let mut off = r * width;
        for (data, w) in blocks {
            out[off..off + w].copy_from_slice(&data[r * w..(r + 1) * w]);
            off += w;
        }
    }
}

/// Which networks an update changes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Networks {
    /// Actor, critics and temperature: a normal update.
    All,
    /// The critics only.
    Critics,
}

impl Agent {
    /// Fresh networks for `config`, initialised from `seed`.
    pub fn new(config: LearnerConfig, seed: u64) -> Agent {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let d = config.dims;
        let sa = d.state + d.action;
        let actor = Mlp::new(&config.actor_widths(d.actor_input(), 2 * d.action), &mut rng);
        let (sa_in, g_in) = (config.sa_width(), config.goal_width());
        let critics: Vec<Mlp> = match config.algo {
            Algo::CrlNce | Algo::CrlCpc => vec![
                Mlp::new(&config.critic_widths(sa_in, config.networks.repr), &mut rng),
                Mlp::new(&config.critic_widths(g_in, config.networks.repr), &mut rng),
            ],
            Algo::Visa => {
                let mut nets = vec![
                    Mlp::new(&config.critic_widths(sa_in, config.networks.repr), &mut rng),
                    Mlp::new(&config.critic_widths(g_in, config.networks.repr), &mut rng),
                    Mlp::new(&config.critic_widths(2 * g_in, config.networks.repr), &mut rng),
                ];
                if config.objective.safe == SafeObjective::FactorCl {
                    nets.extend(visa::club_critic(config.networks.repr, &mut rng));
                }
                nets
            }
            Algo::CLearning => vec![
                Mlp::new(&config.critic_widths(sa + d.goal, 1), &mut rng),
                Mlp::new(&config.critic_widths(sa + d.goal, 1), &mut rng),
            ],
            Algo::Gcbc => vec![],
        };
        let targets = if config.algo == Algo::CLearning {
            critics.clone()
        } else {
            vec![]
        };
        Agent {
            actor_opt: Adam::new(actor.params.len(), config.optimiser.lr_actor),
            critic_opts: critics
                .iter()
                .map(|c| Adam::new(c.params.len(), config.optimiser.lr_critic))
                .collect(),
            alpha_opt: Adam::new(1, config.optimiser.lr_alpha),
            log_alpha: 0.0,
            actor,
            critics,
            targets,
            rng,
            updates: 0,
            buffers: UpdateBuffers::default(),
            config,
        }
    }

    /// The same agent continuing as `algo`, for fine-tuning: ViSA and CRL (CPC or NCE) share
    /// ψ, φ and the actor; ViSA's φ̂ is dropped, or drawn fresh from `seed`.
    pub fn continue_as(mut self, algo: Algo, seed: u64) -> Result<Agent, String> {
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
                    .critic_widths(2 * self.config.goal_width(), self.config.networks.repr),
                &mut rng,
            );
            self.critics.push(hat);
            if self.config.objective.safe == SafeObjective::FactorCl {
                self.critics
                    .extend(visa::club_critic(self.config.networks.repr, &mut rng));
            }
            for c in &self.critics[2..] {
                self.critic_opts
                    .push(Adam::new(c.params.len(), self.config.optimiser.lr_critic));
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
        self.config.optimiser.alpha.unwrap_or(self.log_alpha.exp())
    }

    /// The critic networks (ψ, φ, φ̂ for the contrastive learners).
    pub fn critics(&self) -> &[Mlp] {
        &self.critics
    }

    /// Weight and bias count of every network.
    pub fn parameters(&self) -> usize {
        self.actor.params.len() + self.critics.iter().map(|c| c.params.len()).sum::<usize>()
    }

    /// Sets the actor's and the critics' learning rates (in the settings and their optimisers,
    /// whose moments are kept): fine-tuning on a robot's few episodes may want smaller steps.
    pub fn set_learning_rates(&mut self, actor: Option<f32>, critic: Option<f32>) {
        if let Some(lr) = actor {
            self.config.optimiser.lr_actor = lr;
            self.actor_opt.lr = lr;
        }
        if let Some(lr) = critic {
            self.config.optimiser.lr_critic = lr;
            for o in &mut self.critic_opts {
                o.lr = lr;
            }
        }
    }

    /// One gradient step on `batch`, with subnormals flushed to zero ([`crate::nn::denormals`]).
    /// On a non-finite term nothing is changed.
    pub fn update(&mut self, batch: &Batch) -> Result<UpdateStats, UpdateError> {
        self.update_networks(batch, Networks::All)
    }

    /// One gradient step on `batch` that changes only the critics (and their targets): the
    /// actor and the temperature stay where they are. Fine-tuning's `--critic-warmup` uses it,
    /// so the actor is not pulled by a critic that has not yet seen the robot's dynamics.
    pub fn update_critics(&mut self, batch: &Batch) -> Result<UpdateStats, UpdateError> {
        self.update_networks(batch, Networks::Critics)
    }

    fn update_networks(&mut self, batch: &Batch, which: Networks) -> Result<UpdateStats, UpdateError> {
        let b = batch.rows;
        let a = self.config.dims.action;
        let mut eps = vec![0.0; 2 * b * a];
        actor::normals(&mut self.rng, &mut eps);
        let (eps1, eps2) = eps.split_at(b * a);
        flushed(|| {
            let stats = self.gradients(batch, eps1, eps2)?;
            self.step(&stats, which)?;
            Ok(stats)
        })
    }

    /// Every loss term's gradient, into the update's buffers, for the given policy noise
    /// (`eps` for the actor's samples, `eps_next` for C-learning's bootstrap). Checks each term
    /// and gradient for NaN.
    fn gradients(&mut self, batch: &Batch, eps: &[f32], eps_next: &[f32]) -> Result<UpdateStats, UpdateError> {
        let b = batch.rows;
        assert!(b >= 2, "a contrastive batch needs at least two rows");
        assert_eq!(
            batch.dims, self.config.dims,
            "a batch of other widths than the learner's"
        );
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
        let work = &mut self.buffers;
        work.set_precision(self.config.precision);
        // Sized only: every learner's backward passes write (not add to) each gradient.
        for (g, c) in work.grads.iter_mut().zip(&self.critics) {
            g.resize(c.params.len(), 0.0);
        }
        work.actor_grad.resize(self.actor.params.len(), 0.0);
        let log_prob_mean = match self.config.algo {
            Algo::CrlNce | Algo::CrlCpc | Algo::Visa => {
                let gradients = if self.config.algo == Algo::Visa {
                    visa::gradients
                } else {
                    crl::gradients
                };
                gradients(
                    &self.config,
                    &self.critics,
                    &self.actor,
                    batch,
                    eps,
                    alpha,
                    work,
                    &mut stats,
                )
            }
            Algo::CLearning => c_learning::gradients(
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
            Algo::Gcbc => gcbc::gradients(&self.actor, batch, work, &mut stats),
        }
        .map_err(fail)?;
        if self.config.objective.bc > 0.0 && self.config.algo != Algo::Gcbc {
            let lp = actor::behaviour_cloning(&self.actor, batch, self.config.objective.bc, true, work);
            stats.actor_loss -= self.config.objective.bc * lp;
        }
        stats.log_prob = log_prob_mean;
        if !stats.critic_loss.is_finite() {
            return Err(fail("critic loss"));
        }
        if !stats.actor_loss.is_finite() {
            return Err(fail("actor loss"));
        }
        for g in &work.grads[..self.critics.len()] {
            if !contrastive::finite(g) {
                return Err(fail("critic gradient"));
            }
        }
        if !contrastive::finite(&work.actor_grad) {
            return Err(fail("actor gradient"));
        }
        Ok(stats)
    }

    /// Applies the gradients of the last [`Agent::gradients`]: optimisers, temperature, targets.
    fn step(&mut self, stats: &UpdateStats, which: Networks) -> Result<(), UpdateError> {
        let (alpha, log_prob_mean) = (stats.alpha, stats.log_prob);
        let work = &self.buffers;
        let fail = |term| UpdateError::NonFinite {
            update: self.updates,
            term,
        };
        // Entropy tuning: loss α·mean(−log π − H̄), gradient with respect to log α.
        let alpha_grad = alpha * (-log_prob_mean - self.config.optimiser.target_entropy);
        if self.config.algo != Algo::Gcbc && !alpha_grad.is_finite() {
            return Err(fail("entropy temperature gradient"));
        }
        // Optimiser steps, the networks split over both cores.
        let (critics, critic_opts, grads) = (&mut self.critics, &mut self.critic_opts, &work.grads);
        let (actor, actor_opt, actor_grad) = (&mut self.actor, &mut self.actor_opt, &work.actor_grad);
        let mut jobs: Vec<(&mut Mlp, &mut Adam, &Vec<f32>)> = match which {
            Networks::All => vec![(actor, actor_opt, actor_grad)],
            Networks::Critics => Vec::new(),
        };
        jobs.extend(
            critics
                .iter_mut()
                .zip(critic_opts.iter_mut())
                .zip(grads)
                .map(|((c, o), g)| (c, o, g)),
        );
        jobs.into_par_iter()
            .for_each(|(net, opt, g)| flushed(|| opt.step(&mut net.params, g)));
        if which == Networks::All && self.config.optimiser.alpha.is_none() && self.config.algo != Algo::Gcbc {
            let mut la = [self.log_alpha];
            self.alpha_opt.step(&mut la, &[alpha_grad]);
            self.log_alpha = la[0];
        }
        let tau = self.config.c_learning.tau;
        for (t, c) in self.targets.iter_mut().zip(&self.critics) {
            for (tp, cp) in t.params.iter_mut().zip(&c.params) {
                *tp += tau * (cp - *tp);
            }
        }
        self.updates += 1;
        Ok(())
    }

    /// The actor's Gaussian for one state and goal: `(μ, log σ)` (raw, before the clip).
    pub fn distribution(&self, state: &[f32], goal: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let d = self.config.dims;
        let mut x = vec![0.0; d.actor_input()];
        d.actor_input_row(state, goal, &mut x);
        let mut t = Tape::default();
        let out = self.actor.forward(&x, 1, &mut t);
        (out[..d.action].to_vec(), out[d.action..].to_vec())
    }

    /// The deterministic policy's action for one state and goal: tanh(μ), in [−1, 1] (what
    /// `eval` and `render` act with).
    pub fn mean_action(&self, state: &[f32], goal: &[f32]) -> Vec<f32> {
        self.distribution(state, goal).0.iter().map(|m| m.tanh()).collect()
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
        contrastive::logits(Precision::F32, b, self.config.networks.repr, &z, &phi, &mut l);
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

#[cfg(test)]
mod tests;
