//! Contrastive RL (Eysenbach et al. 2022): a critic ψ(s, a)ᵀφ(g) trained to pick each row's
//! own future state among the batch's, and an actor that climbs it. Two critic objectives:
//! binary NCE (`crl-nce`) and InfoNCE with CPC's logsumexp² term (`crl-cpc`).

use super::contrastive::{self, clear_encoder_grads, logits_backward};
use super::{Algo, Batch, LearnerConfig, TermResult, UpdateBuffers, UpdateStats};
use crate::losses::{binary_nce, i_nce, lse_squared, Softmax};
use crate::nn::Mlp;

/// `crl-nce`'s critic loss: −binary NCE of every logit against the identity. I_NCE(L_v) is
/// reported alone. Adds ∂loss/∂L to `dlv`.
pub fn nce_loss(lv: &[f32], sm: &Softmax, b: usize, dlv: &mut [f32], stats: &mut UpdateStats) -> f32 {
    stats.i_nce = i_nce(lv, sm, b, 0.0, dlv);
    -binary_nce(lv, b, -1.0, dlv)
}

/// `crl-cpc`'s critic loss: −I_NCE(L_v) + c·mean_i(logsumexp_j L_ij)². Adds ∂loss/∂L to `dlv`.
pub fn cpc_loss(lv: &[f32], sm: &Softmax, b: usize, lse_coef: f32, dlv: &mut [f32], stats: &mut UpdateStats) -> f32 {
    let regulariser = lse_coef * lse_squared(sm, b, lse_coef, dlv);
    stats.i_nce = i_nce(lv, sm, b, -1.0, dlv);
    regulariser - stats.i_nce
}

/// One CRL update's gradients: critic gradients into `buf.grads`, the actor's into
/// `buf.actor_grad`. Returns the mean log π of the actor's samples.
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
    let fwd = contrastive::forward(cfg, critics, actor, batch, eps, false, buf, stats);
    let UpdateBuffers { lv, dlv, sm_v, .. } = &mut *buf;
    stats.critic_loss = match cfg.algo {
        Algo::CrlNce => nce_loss(lv, sm_v, b, dlv, stats),
        _ => cpc_loss(lv, sm_v, b, cfg.objective.lse_coef, dlv, stats),
    };
    if !stats.i_nce.is_finite() {
        return Err("I_NCE term");
    }
    clear_encoder_grads(buf, b, r);
    let UpdateBuffers {
        z_buf,
        phi_buf,
        dlv,
        dz,
        dphi,
        ..
    } = &mut *buf;
    logits_backward(cfg.precision, b, r, z_buf, phi_buf, dlv, dz, dphi);
    Ok(contrastive::actor_and_backward(
        cfg, critics, actor, fwd, alpha, false, buf, stats,
    ))
}
