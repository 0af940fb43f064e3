//! The tanh-Gaussian actor every learner trains: reparameterised samples, the gradient of
//! `mean(α·log π − Q)` at its outputs, and behaviour cloning (GCBC, and fine-tuning's `--bc`).

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::{Batch, UpdateBuffers};
use crate::losses;
use crate::nn::{Mlp, ParamGrad};

/// Standard normal draws, from the agent's own serialisable RNG.
pub(crate) fn normals(rng: &mut ChaCha8Rng, out: &mut [f32]) {
    out.iter_mut().for_each(|x| *x = rng.sample(StandardNormal));
}

/// The actor's reparameterised samples: actions, log π, and the per-row gradient pieces.
pub(crate) struct ActorSamples {
    pub(crate) actions: Vec<f32>,
    pub(crate) log_prob: Vec<f32>,
    parts: Vec<losses::TanhSample>,
}

/// Samples of the actor outputs `out` (`rows × 2A`: μ then log σ of each of A actions), with
/// the standard normals `eps` (`rows × A`).
pub(crate) fn sample_actor(out: &[f32], rows: usize, eps: &[f32]) -> ActorSamples {
    let a = out.len() / (2 * rows);
    let mut s = ActorSamples {
        actions: Vec::with_capacity(rows * a),
        log_prob: vec![0.0; rows],
        parts: Vec::with_capacity(rows * a),
    };
    for r in 0..rows {
        let o = &out[r * 2 * a..(r + 1) * 2 * a];
        for k in 0..a {
            let t = losses::tanh_gaussian(o[k], o[a + k], eps[r * a + k]);
            s.actions.push(t.action);
            s.log_prob[r] += t.log_prob;
            s.parts.push(t);
        }
    }
    s
}

/// The output gradient of the actor for loss `mean(α·log π − Q)`, given ∂(−mean Q)/∂a.
pub(crate) fn actor_output_grad(s: &ActorSamples, da: &[f32], alpha: f32, rows: usize) -> Vec<f32> {
    let a = s.actions.len() / rows;
    let mut d = vec![0.0; rows * 2 * a];
    let inv = 1.0 / rows as f32;
    for r in 0..rows {
        for k in 0..a {
            let p = &s.parts[r * a + k];
            let g = da[r * a + k];
            d[r * 2 * a + k] = alpha * inv * p.dlogp_dmu + g * p.da_dmu;
            d[r * 2 * a + a + k] = alpha * inv * p.dlogp_dlogstd + g * p.da_dlogstd;
        }
    }
    d
}

/// Behaviour cloning: `scale · ∂(−mean log π(a_data | s, goal(s_v)))` into the actor gradient,
/// added to it when `add` (else written). Returns the mean log-likelihood. GCBC is this alone;
/// fine-tuning adds it to the RL actor loss (`--bc`).
pub(crate) fn behaviour_cloning(actor: &Mlp, batch: &Batch, scale: f32, add: bool, work: &mut UpdateBuffers) -> f32 {
    let (b, d) = (batch.rows, batch.dims);
    let a = d.action;
    d.actor_input_rows(
        &batch.state,
        &batch.future_goal,
        b,
        work.actor.input_mut(b, d.actor_input()),
    );
    let out = actor.forward_tape(b, &mut work.actor);
    let mut dout = vec![0.0; b * 2 * a];
    let mut lp = 0.0;
    let inv = 1.0 / b as f32;
    for r in 0..b {
        for k in 0..a {
            let o = r * 2 * a;
            let (l, dmu, dls) = losses::tanh_gaussian_log_prob(out[o + k], out[o + a + k], batch.action[r * a + k]);
            lp += l;
            dout[o + k] = -scale * dmu * inv;
            dout[o + a + k] = -scale * dls * inv;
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
