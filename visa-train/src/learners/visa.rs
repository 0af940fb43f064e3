//! ViSA (Visited-State Augmentation): CRL's critic L_v = ψ(s,a)ᵀφ(s_v) plus a boosted critic
//! L_va = ψ(s,a)ᵀ(φ(s_v) + φ̂(s_v, s_a)) over a visited future s_v and an augmented state s_a,
//! trained by a reading of the paper's SaFE objective (`../shared/docs/algorithm.md`, "Sign
//! reading"); the actor climbs L_v as in CRL. The five readings are the small functions below,
//! each adding its gradient on the logits.

use std::fmt;
use std::str::FromStr;

use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::contrastive::{self, clear_encoder_grads, logits, logits_backward};
use super::{concat, Batch, LearnerConfig, TermResult, UpdateBuffers, UpdateStats, CLUB_CRITIC_HIDDEN};
use crate::losses::{i_club, i_club_conditional, i_nce, lse_squared, Logits, Softmax};
use crate::nn::gemm::{gemm, Precision};
use crate::nn::{Mlp, ParamGrad, Tape};
use crate::replay::Augmentation;

/// Which reading of I_SaFE ViSA maximises (`../shared/docs/algorithm.md`, "Sign reading"),
/// each a function below over the same logits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum SafeObjective {
    /// I_BO(L_va) + I_NCE(L_v) − λ·I_CLUB(L_va), every gradient on: degenerate, since
    /// I_NCE − I_CLUB ignores the positives and L_va goes flat ([`safe_ours`]).
    Ours,
    /// The paper's eq. (14) taken literally: I_BO(L_va) − I_NCE(L_v) + λ·I_CLUB(L_va):
    /// divergent, since it is unbounded in the logit scale ([`safe_literal`]).
    Literal,
    /// I_NCE(L_va) + I_NCE(L_v), with I_CLUB reported only ([`safe_boosted`]).
    Boosted,
    /// `boosted` plus λ·I_CLUB of a separate critic fitted by InfoNCE in its own optimiser
    /// and frozen for the encoders ([`safe_factorcl`]).
    FactorCl,
    /// `boosted` plus λ times a conditional CLUB on ψᵀφ̂ with negatives from p(s_a | s_v),
    /// its gradient into ψ only ([`safe_conditional`]).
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

/// What one SaFE reading measured on a batch, nats (before + log B).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SafeTerms {
    /// I_NCE(L_v): the lower bound of the critic the actor uses.
    pub i_nce: f32,
    /// I_BO = I_NCE(L_va): the boosted critic's lower bound on J.
    pub i_bo: f32,
    /// The CLUB estimate: of L_va for `ours`, `literal` and `boosted`, of the fitted CLUB
    /// critic for `factorcl`, the conditional one for `conditional`.
    pub i_club: f32,
    /// The loss the reading minimises (without the CPC logsumexp² term, which is common).
    pub loss: f32,
    /// `factorcl`: I_NCE of the CLUB critic's logits, which that critic maximises.
    pub club_fit: f32,
}

impl SafeTerms {
    /// The value I_SaFE = I_BO + I_NCE − I_CLUB, reported for every reading alike (a value;
    /// which of its terms carries a gradient is the reading's business).
    pub fn safe(&self) -> f32 {
        self.i_bo + self.i_nce - self.i_club
    }
}

/// `ours` (algorithm.md's sign, λ = 1 by default): maximise I_BO(L_va) + I_NCE(L_v) −
/// λ·I_CLUB(L_va) with every gradient. **Degenerate**: I_NCE(L) − I_CLUB(L) =
/// mean_i(mean_j L_ij − logsumexp_j L_ij) ≤ 0 ignores the positives and peaks at constant
/// rows, so L_va goes flat (I_BO → −log B) and ψ, φ get CRL's gradient. Adds ∂loss/∂L to
/// `dlv`, `dlva`.
pub fn safe_ours(v: Logits, va: Logits, lambda: f32, dlv: &mut [f32], dlva: &mut [f32]) -> SafeTerms {
    signed_safe(v, va, lambda, 1.0, dlv, dlva)
}

/// `literal` (eq. 14 as printed): maximise I_BO(L_va) − I_NCE(L_v) + λ·I_CLUB(L_va).
/// **Divergent**: the L_va part grows linearly with the logit scale and −I_NCE(L_v) is
/// unbounded below. Adds ∂loss/∂L to `dlv`, `dlva`.
pub fn safe_literal(v: Logits, va: Logits, lambda: f32, dlv: &mut [f32], dlva: &mut [f32]) -> SafeTerms {
    signed_safe(v, va, lambda, -1.0, dlv, dlva)
}

/// `only-augment` (Fig. 6): maximise J's bound I_BO(L_va) alone; I_NCE(L_v) and I_CLUB(L_va)
/// are reported without a gradient. Adds ∂loss/∂L to `dlva`.
pub fn safe_only_bo(v: Logits, va: Logits, dlva: &mut [f32]) -> SafeTerms {
    signed_safe(v, va, 0.0, 0.0, &mut [], dlva)
}

/// I_BO(L_va) + s·I_NCE(L_v) − s·λ·I_CLUB(L_va) for a sign s: the two printed readings' shared form.
fn signed_safe(v: Logits, va: Logits, lambda: f32, sign: f32, dlv: &mut [f32], dlva: &mut [f32]) -> SafeTerms {
    let i_bo = i_nce(va.l, va.sm, va.b, -1.0, dlva);
    let i_club = i_club(va.l, va.b, sign * lambda, dlva);
    let i_nce = i_nce(v.l, v.sm, v.b, -sign, dlv);
    SafeTerms {
        i_nce,
        i_bo,
        i_club,
        loss: -i_bo - sign * i_nce + sign * lambda * i_club,
        club_fit: 0.0,
    }
}

/// `boosted` (the auxiliary-information reading, l. 280 and 304): maximise I_NCE(L_va) +
/// I_NCE(L_v); I_CLUB(L_va) is reported with no gradient. The boosted critic is a second
/// InfoNCE head over (s_v, s_a) that shapes the shared ψ and φ. Adds ∂loss/∂L to `dlv`, `dlva`.
pub fn safe_boosted(v: Logits, va: Logits, dlv: &mut [f32], dlva: &mut [f32]) -> SafeTerms {
    let i_bo = i_nce(va.l, va.sm, va.b, -1.0, dlva);
    let i_nce = i_nce(v.l, v.sm, v.b, -1.0, dlv);
    SafeTerms {
        i_nce,
        i_bo,
        i_club: i_club(va.l, va.b, 0.0, &mut []),
        loss: -i_bo - i_nce,
        club_fit: 0.0,
    }
}

/// `factorcl` (FactorCL's scheme): `boosted`'s two bounds, and a separate CLUB critic c_ω
/// whose logits `c` score ψ(s,a) against the pair (s_v, s_a) (see the trainer). Two
/// gradients on `c`: `dc_fit` (∂/∂L_c of −I_NCE(L_c), for c_ω's own optimiser, over
/// stop-gradient features) and `dc_enc` (∂/∂L_c of λ·I_CLUB(L_c), for the encoders through c_ω
/// frozen). CLUB bounds the information from above only for a critic fitted to the data,
/// which is why the critic fits and the encoders minimise. Adds ∂loss/∂L to every buffer.
pub fn safe_factorcl(
    v: Logits,
    va: Logits,
    c: Logits,
    lambda: f32,
    [dlv, dlva, dc_fit, dc_enc]: [&mut [f32]; 4],
) -> SafeTerms {
    let boosted = safe_boosted(v, va, dlv, dlva);
    let club_fit = i_nce(c.l, c.sm, c.b, -1.0, dc_fit);
    let i_club = i_club(c.l, c.b, lambda, dc_enc);
    SafeTerms {
        i_club,
        club_fit,
        loss: boosted.loss + lambda * i_club,
        ..boosted
    }
}

/// `conditional`: `boosted`'s two bounds, and λ times the conditional CLUB
/// ([`i_club_conditional`]) minimised through ψ only. Adds ∂loss/∂L to `dlv`, `dlva` and
/// ∂loss/∂ψ to `dz`.
#[allow(clippy::too_many_arguments)]
pub fn safe_conditional(
    v: Logits,
    va: Logits,
    z: &[f32],
    hat: &[f32],
    hat_alt: &[f32],
    lambda: f32,
    [dlv, dlva, dz]: [&mut [f32]; 3],
) -> SafeTerms {
    let boosted = safe_boosted(v, va, dlv, dlva);
    let r = z.len() / v.b;
    let i_club = i_club_conditional(z, hat, hat_alt, r, lambda, dz);
    SafeTerms {
        i_club,
        loss: boosted.loss + lambda * i_club,
        ..boosted
    }
}

/// `factorcl`'s CLUB critic: g_ω over ψ(s,a) and h_ω over φ + φ̂, each `repr → 256 → repr`.
pub(crate) fn club_critic(repr: usize, rng: &mut ChaCha8Rng) -> [Mlp; 2] {
    let w = [repr, CLUB_CRITIC_HIDDEN, repr];
    [Mlp::new(&w, rng), Mlp::new(&w, rng)]
}

/// `factorcl`'s CLUB critic c_ω(ψ_i, w_j) = g_ω(ψ_i)ᵀh_ω(w_j), w = φ + φ̂ the boosted goal
/// side: fitted by InfoNCE (its parameter gradients into `grads`, the features held fixed),
/// and, frozen, giving the encoders the gradient of λ·I_CLUB into ψ (`dz`) and into w (`dw`).
/// Both steps of FactorCL's alternation in every update, from the same parameters.
/// The estimator study (`mi`) runs this same step on its Gaussians.
#[allow(clippy::too_many_arguments)]
pub(crate) fn factorcl_step(
    (precision, lambda): (Precision, f32),
    nets: &[Mlp],
    tapes: &mut [Tape; 2],
    (z, w): (&[f32], &[f32]),
    (v, va): (Logits, Logits),
    [dlv, dlva]: [&mut [f32]; 2],
    grads: &mut [Vec<f32>],
    (dz, dw): (&mut [f32], &mut [f32]),
) -> SafeTerms {
    let (b, rc) = (v.b, nets[0].outputs());
    let [tg, th] = tapes;
    let gz = nets[0].forward(z, b, tg).to_vec();
    let hw = nets[1].forward(w, b, th).to_vec();
    let mut lc = vec![0.0; b * b];
    gemm(precision, b, rc, b, 1.0, &gz, false, &hw, true, 0.0, &mut lc);
    let sm = Softmax::of(&lc, b);
    let (mut fit, mut enc) = (vec![0.0; b * b], vec![0.0; b * b]);
    let c = Logits { l: &lc, sm: &sm, b };
    let terms = safe_factorcl(v, va, c, lambda, [dlv, dlva, &mut fit, &mut enc]);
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

/// One ViSA update's gradients: critic gradients into `buf.grads` (ψ, φ, φ̂, and `factorcl`'s
/// CLUB critic), the actor's into `buf.actor_grad`. Returns the mean log π of the actor's samples.
#[allow(clippy::too_many_arguments)]
pub(super) fn gradients(
    cfg: &LearnerConfig,
    critics: &[Mlp],
    actor: &Mlp,
    batch: &Batch,
    eps: &[f32],
    alpha: f32,
    buf: &mut UpdateBuffers,
    stats: &mut UpdateStats,
) -> TermResult {
    let (b, r) = (batch.rows, cfg.networks.repr);
    let fwd = contrastive::forward(cfg, critics, actor, batch, eps, true, buf, stats);
    let g_in = cfg.goal_width();
    let UpdateBuffers {
        tapes: [_, _, t_hat],
        grads,
        lv,
        lva,
        dlv,
        dlva,
        sum,
        sm_v,
        sm_va,
        z_buf: z,
        phi_buf: phi,
        club: club_tapes,
        hat_alt,
        dz_club,
        dw_club,
        ..
    } = &mut *buf;
    stats.i_nce = i_nce(lv, sm_v, b, 0.0, dlv);
    let mut loss = cfg.objective.lse_coef * lse_squared(sm_v, b, cfg.objective.lse_coef, dlv);
    for d in [&mut *dz_club, &mut *dw_club] {
        d.clear();
        d.resize(b * r, 0.0);
    }
    // L_va = ψᵀ(φ + φ̂).
    sum.clear();
    sum.extend(phi.iter().zip(t_hat.output()).map(|(a, c)| a + c));
    lva.resize(b * b, 0.0);
    logits(cfg.precision, b, r, z, sum, lva);
    dlva.clear();
    dlva.resize(b * b, 0.0);
    sm_va.compute(lva, b);
    let v = Logits { l: lv, sm: sm_v, b };
    let va = Logits { l: lva, sm: sm_va, b };
    let terms = match (cfg.sampling.aug, cfg.objective.safe) {
        (Augmentation::OnlyAugment, _) => safe_only_bo(v, va, dlva),
        (_, SafeObjective::Ours) => safe_ours(v, va, cfg.objective.lambda_club, dlv, dlva),
        (_, SafeObjective::Literal) => safe_literal(v, va, cfg.objective.lambda_club, dlv, dlva),
        (_, SafeObjective::Boosted) => safe_boosted(v, va, dlv, dlva),
        (_, SafeObjective::FactorCl) => factorcl_step(
            (cfg.precision, cfg.objective.lambda_club),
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
            concat(&[(&fwd.future, g_in), (&alt, g_in)], b, hat_alt.input_mut(b, 2 * g_in));
            let hat_alt = critics[2].forward_tape(b, hat_alt);
            let hat = t_hat.output();
            safe_conditional(v, va, z, hat, hat_alt, cfg.objective.lambda_club, [dlv, dlva, dz_club])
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
    if !stats.i_nce.is_finite() {
        return Err("I_NCE term");
    }
    stats.critic_loss = loss;
    clear_encoder_grads(buf, b, r);
    let UpdateBuffers {
        tapes: [_, _, t_hat],
        dlv,
        dlva,
        z_buf: z,
        phi_buf: phi,
        dz,
        dphi,
        dphihat,
        dz_club,
        dw_club,
        ..
    } = &mut *buf;
    // L_va = Z(Φ+Φ̂)ᵀ is linear in the goal side, so with D = dL_v + dL_va:
    // dZ = D·Φ + dL_va·Φ̂, dΦ = Dᵀ·Z, dΦ̂ = dL_vaᵀ·Z — one product fewer than backing
    // through the two logit matrices apart.
    for (d, a) in dlv.iter_mut().zip(dlva.iter()) {
        *d += a;
    }
    logits_backward(cfg.precision, b, r, z, phi, dlv, dz, dphi);
    gemm(cfg.precision, b, b, r, 1.0, dlva, false, t_hat.output(), false, 1.0, dz);
    gemm(cfg.precision, b, b, r, 1.0, dlva, true, z, false, 0.0, dphihat);
    if matches!(cfg.objective.safe, SafeObjective::FactorCl | SafeObjective::Conditional) {
        // The CLUB estimators' gradients: into ψ, and into the goal side φ + φ̂ of L_va.
        for (d, c) in dz.iter_mut().zip(dz_club.iter()) {
            *d += c;
        }
        for ((p, h), w) in dphi.iter_mut().zip(dphihat.iter_mut()).zip(dw_club.iter()) {
            *p += w;
            *h += w;
        }
    }
    Ok(contrastive::actor_and_backward(
        cfg, critics, actor, fwd, alpha, true, buf, stats,
    ))
}
