//! What CRL and ViSA share: the contrastive critic's inputs and its inner-product energy
//! L_ij = ψ(s_i, a_i)ᵀφ(g_j), and the two phases of their update around the objective each
//! learner puts on the logits ([`super::crl`], [`super::visa`]).
//!
//! Two phases of two balanced branches each (multiply-accumulates per row in parentheses, see
//! `PERF.md`): forwards of ψ and φ (171k) beside φ̂, the actor and the actor's pass through ψ
//! (248k); then the backwards of ψ and φ (342k) beside the actor's side and φ̂ (407k).

use super::actor::{actor_output_grad, sample_actor, ActorSamples};
use super::{concat, join, Batch, LearnerConfig, UpdateBuffers, UpdateStats};
use crate::nn::gemm::{gemm, Precision};
use crate::nn::{Mlp, ParamGrad};

impl LearnerConfig {
    /// The multiples m of the valve angle whose (cos mθ, sin mθ) the critic also sees.
    pub(crate) fn frequencies(&self) -> Vec<u32> {
        (1..=self.networks.angle_octaves as u32).map(|k| 1 << k).collect()
    }

    /// Width of a contrastive critic's state-action input: `[s, a, harmonics of s's valve]`.
    pub(crate) fn sa_width(&self) -> usize {
        self.dims.state + self.dims.action + 2 * self.frequencies().len()
    }

    /// Width of a contrastive critic's goal input: `[g, harmonics of g]`.
    pub(crate) fn goal_width(&self) -> usize {
        self.dims.goal + 2 * self.frequencies().len()
    }

    /// Rows `[s, a, harmonics of s's valve angle]` of the critic's state-action encoder.
    pub(crate) fn sa_input(&self, state: &[f32], action: &[f32], rows: usize, out: &mut [f32]) {
        let f = self.frequencies();
        let d = self.dims;
        // `validate` refuses harmonics without an angle, so `f` is empty there.
        let h = harmonics(state, d.state, d.angle_in_state.unwrap_or(0), rows, &f);
        concat(&[(state, d.state), (action, d.action), (&h, 2 * f.len())], rows, out);
    }

    /// Rows `[g, harmonics of g]` of the critic's goal encoders.
    pub(crate) fn goal_input(&self, goal: &[f32], rows: usize) -> Vec<f32> {
        let f = self.frequencies();
        let g = self.dims.goal;
        let h = harmonics(goal, g, 0, rows, &f);
        let mut out = vec![0.0; rows * self.goal_width()];
        concat(&[(goal, g), (&h, 2 * f.len())], rows, &mut out);
        out
    }
}

/// (cos mθ, sin mθ) for each m of `multiples` (ascending) of the unit vector (cos θ, sin θ)
/// at column `col` of each `width`-wide row, by double angles where the next multiple is
/// twice the last and angle addition otherwise (no trigonometry; at most 64 steps, so the
/// rounding stays near f32's epsilon times m).
pub(crate) fn harmonics(x: &[f32], width: usize, col: usize, rows: usize, multiples: &[u32]) -> Vec<f32> {
    let mut out = Vec::with_capacity(rows * 2 * multiples.len());
    if multiples.is_empty() {
        return out;
    }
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

/// The `b × b` logits `out[i·b + j] = z_iᵀg_j` of `b` representations of width `r`.
pub fn logits(precision: Precision, b: usize, r: usize, z: &[f32], g: &[f32], out: &mut [f32]) {
    gemm(precision, b, r, b, 1.0, z, false, g, true, 0.0, out);
}

/// Adds `D·G` to `dz` and `Dᵀ·Z` to `dg`: the gradients into both sides of [`logits`] for
/// the objective's gradient `d` on them.
#[allow(clippy::too_many_arguments)]
pub(crate) fn logits_backward(
    precision: Precision,
    b: usize,
    r: usize,
    z: &[f32],
    g: &[f32],
    d: &[f32],
    dz: &mut [f32],
    dg: &mut [f32],
) {
    gemm(precision, b, b, r, 1.0, d, false, g, false, 1.0, dz);
    gemm(precision, b, b, r, 1.0, d, true, z, false, 1.0, dg);
}

pub(crate) fn accuracy(l: &[f32], b: usize) -> f32 {
    let hits = (0..b)
        .filter(|&i| {
            let row = &l[i * b..(i + 1) * b];
            row.iter().all(|&x| x <= row[i])
        })
        .count();
    hits as f32 / b as f32
}

pub(crate) fn finite(x: &[f32]) -> bool {
    x.iter().all(|v| v.is_finite())
}

/// What the forward phase leaves for the objective and the backward phase.
pub(super) struct Forward {
    /// Row of each actor row's goal ([`Batch::actor_goal_row`]).
    goal_rows: Vec<usize>,
    /// The actor's samples on the batch.
    samples: ActorSamples,
    /// φ's inputs: `[goal(s_v), harmonics]` of every row.
    pub(super) future: Vec<f32>,
}

/// Phase 1: ψ(s, a) and φ(g) beside the actor, its samples ã and ψ(s, ã), and (with `hat`,
/// ViSA) φ̂(s_v, s_a). Leaves ψ and φ's outputs in `z_buf`, `phi_buf`, the logits L_v in `lv`
/// with their softmax, a zeroed `dlv`, and the critic's accuracy in `stats`.
#[allow(clippy::too_many_arguments)]
pub(super) fn forward(
    cfg: &LearnerConfig,
    critics: &[Mlp],
    actor: &Mlp,
    batch: &Batch,
    eps: &[f32],
    hat: bool,
    buf: &mut UpdateBuffers,
    stats: &mut UpdateStats,
) -> Forward {
    let b = batch.rows;
    let UpdateBuffers {
        tapes: [t_psi, t_phi, t_hat],
        actor: actor_tape,
        at_policy: [psi_at_policy, _],
        lv,
        dlv,
        sm_v,
        z_buf,
        phi_buf,
        ..
    } = buf;
    let goal_rows: Vec<usize> = (0..b)
        .map(|i| batch.actor_goal_row(i, cfg.objective.random_goal_frac))
        .collect();
    let (sa_in, g_in) = (cfg.sa_width(), cfg.goal_width());
    cfg.sa_input(&batch.state, &batch.action, b, t_psi.input_mut(b, sa_in));
    let future = cfg.goal_input(&batch.future_goal, b);
    if hat {
        let augmented = cfg.goal_input(&batch.augmented_goal, b);
        concat(&[(&future, g_in), (&augmented, g_in)], b, t_hat.input_mut(b, 2 * g_in));
    }
    let d = cfg.dims;
    let (sd, gd, w) = (d.state, d.goal, d.actor_input());
    let x = actor_tape.input_mut(b, w);
    for (i, &gi) in goal_rows.iter().enumerate() {
        d.actor_input_row(
            &batch.state[i * sd..(i + 1) * sd],
            &batch.future_goal[gi * gd..(gi + 1) * gd],
            &mut x[i * w..(i + 1) * w],
        );
    }
    let ((), samples) = join(
        || {
            critics[0].forward_tape(b, t_psi);
            critics[1].forward(&future, b, t_phi);
        },
        || {
            if hat {
                critics[2].forward_tape(b, t_hat);
            }
            let s = sample_actor(actor.forward_tape(b, actor_tape), b, eps);
            cfg.sa_input(&batch.state, &s.actions, b, psi_at_policy.input_mut(b, sa_in));
            critics[0].forward_tape(b, psi_at_policy);
            s
        },
    );
    // Copies, because the backward passes reuse the tapes.
    z_buf.clear();
    z_buf.extend_from_slice(t_psi.output());
    phi_buf.clear();
    phi_buf.extend_from_slice(t_phi.output());
    lv.resize(b * b, 0.0);
    logits(cfg.precision, b, cfg.networks.repr, z_buf, phi_buf, lv);
    stats.accuracy = accuracy(lv, b);
    dlv.clear();
    dlv.resize(b * b, 0.0);
    sm_v.compute(lv, b);
    Forward {
        goal_rows,
        samples,
        future,
    }
}

/// Zeroed gradients into ψ, φ and φ̂'s outputs, for the objective's logit gradients to land in.
pub(super) fn clear_encoder_grads(buf: &mut UpdateBuffers, b: usize, r: usize) {
    for d in [&mut buf.dz, &mut buf.dphi, &mut buf.dphihat] {
        d.clear();
        d.resize(b * r, 0.0);
    }
}

/// The actor's loss `mean(α·log π(ã|s,g) − ψ(s,ã)ᵀφ(g))` with the critic frozen (φ(g) reuses
/// the critic's φ rows, because the actor's goals are rows' future goals), then phase 2: the
/// backwards of ψ and φ from `dz`, `dphi` beside the actor's, and (with `hat`) φ̂'s from
/// `dphihat`. Returns the mean log π.
#[allow(clippy::too_many_arguments)]
pub(super) fn actor_and_backward(
    cfg: &LearnerConfig,
    critics: &[Mlp],
    actor: &Mlp,
    fwd: Forward,
    alpha: f32,
    hat: bool,
    buf: &mut UpdateBuffers,
    stats: &mut UpdateStats,
) -> f32 {
    let r = cfg.networks.repr;
    let b = fwd.goal_rows.len();
    let sa_in = cfg.sa_width();
    let UpdateBuffers {
        tapes: [t_psi, t_phi, t_hat],
        actor: actor_tape,
        at_policy: [psi_at_policy, _],
        grads,
        actor_grad,
        dz,
        dphi,
        dphihat,
        phi_buf: phi,
        ..
    } = buf;
    let zpi = psi_at_policy.output();
    let mut q = 0.0;
    let mut dzpi = vec![0.0; b * r];
    for (i, &gi) in fwd.goal_rows.iter().enumerate() {
        let (pg, zi) = (&phi[gi * r..(gi + 1) * r], &zpi[i * r..(i + 1) * r]);
        q += zi.iter().zip(pg).map(|(a, c)| a * c).sum::<f32>();
        // ∂(−zᵀg/b)/∂z = −g/b.
        for (d, c) in dzpi[i * r..(i + 1) * r].iter_mut().zip(pg) {
            *d = -c / b as f32;
        }
    }
    let samples = fwd.samples;
    let lp = samples.log_prob.iter().sum::<f32>() / b as f32;
    stats.actor_loss = alpha * lp - q / b as f32;

    let (g_psi, rest) = grads.split_at_mut(1);
    let (g_phi, g_hat) = rest.split_at_mut(1);
    join(
        || {
            critics[0].backward(t_psi, dz, ParamGrad::Set(&mut g_psi[0]), None);
            critics[1].backward(t_phi, dphi, ParamGrad::Set(&mut g_phi[0]), None);
        },
        || {
            let mut dx = vec![0.0; b * sa_in];
            critics[0].backward(psi_at_policy, &dzpi, ParamGrad::Skip, Some(&mut dx));
            let da: Vec<f32> = dx
                .chunks_exact(sa_in)
                .flat_map(|row| row[cfg.dims.state..cfg.dims.state + cfg.dims.action].iter().copied())
                .collect();
            let dout = actor_output_grad(&samples, &da, alpha, b);
            actor.backward(actor_tape, &dout, ParamGrad::Set(actor_grad), None);
            if hat {
                critics[2].backward(t_hat, dphihat, ParamGrad::Set(&mut g_hat[0]), None);
            }
        },
    );
    lp
}
