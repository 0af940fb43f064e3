//! C-learning (Eysenbach et al. 2021), the TD classifier baseline: twin classifiers with
//! Polyak targets, and an actor that maximises the smaller of the two logits.

use super::actor::{actor_output_grad, sample_actor};
use super::{concat, Batch, LearnerConfig, TermResult, UpdateBuffers, UpdateStats};
use crate::nn::{Mlp, ParamGrad, Tape};

/// C-learning (TD): twin classifiers C(s,a,g) = σ(f), half the rows with the next state as a
/// positive (weight 1−γ), half with another row's goal labelled γw/(1+γw) (weight 1+γw), w from
/// the target critics at (s′, π(s′,g)). The actor maximises min(f₁, f₂), i.e. log w.
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
pub(super) fn gradients(
    cfg: &LearnerConfig,
    critics: &[Mlp],
    targets: &[Mlp],
    actor: &Mlp,
    batch: &Batch,
    eps: [&[f32]; 2],
    alpha: f32,
    work: &mut UpdateBuffers,
    stats: &mut UpdateStats,
) -> TermResult {
    let (b, d) = (batch.rows, batch.dims);
    let (sd, ad, gd) = (d.state, d.action, d.goal);
    let gamma = cfg.sampling.gamma as f32;
    let w_in = sd + ad + gd;
    let half = b / 2;
    // Goals: positives are goal(s_{t+1}); negatives another row's future goal.
    let goals: Vec<f32> = (0..b)
        .flat_map(|i| {
            let (src, row) = if i < half {
                (&batch.next_goal, i)
            } else {
                (&batch.future_goal, (i + 1) % b)
            };
            src[row * gd..(row + 1) * gd].to_vec()
        })
        .collect();
    // w at (s′, π(s′, g)) from the targets.
    let mut x = vec![0.0; b * d.actor_input()];
    d.actor_input_rows(&batch.next_state, &goals, b, &mut x);
    let mut t = Tape::new(cfg.precision);
    let next = sample_actor(actor.forward(&x, b, &mut t), b, eps[1]);
    let mut xn = vec![0.0; b * w_in];
    concat(
        &[(&batch.next_state, sd), (&next.actions, ad), (&goals, gd)],
        b,
        &mut xn,
    );
    let f1 = targets[0].forward(&xn, b, &mut work.target[0]).to_vec();
    let f2 = targets[1].forward(&xn, b, &mut work.target[1]);
    let w: Vec<f32> = f1
        .iter()
        .zip(f2)
        .map(|(a, c)| a.min(*c).exp().clamp(0.0, cfg.c_learning.w_clip))
        .collect();
    // Classifier loss on the data.
    let mut xd = vec![0.0; b * w_in];
    concat(&[(&batch.state, sd), (&batch.action, ad), (&goals, gd)], b, &mut xd);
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
    let lp = actor_gradients(cfg, critics, actor, batch, eps[0], alpha, work, stats);
    if !w.iter().all(|v| v.is_finite()) {
        return Err("C-learning importance weight");
    }
    Ok(lp)
}

/// The actor's gradient into `work.actor_grad` for its loss mean(α·log π − min(f₁, f₂)) at
/// (s, ã, g) with the actor's goals, the classifiers frozen. Returns the mean log π.
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
fn actor_gradients(
    cfg: &LearnerConfig,
    critics: &[Mlp],
    actor: &Mlp,
    batch: &Batch,
    eps: &[f32],
    alpha: f32,
    work: &mut UpdateBuffers,
    stats: &mut UpdateStats,
) -> f32 {
    let (b, d) = (batch.rows, batch.dims);
    let (sd, ad, gd) = (d.state, d.action, d.goal);
    let w_in = sd + ad + gd;
    let goal_rows: Vec<usize> = (0..b)
        .map(|i| batch.actor_goal_row(i, cfg.objective.random_goal_frac))
        .collect();
    let ag: Vec<f32> = goal_rows
        .iter()
        .flat_map(|&g| batch.future_goal[g * gd..(g + 1) * gd].to_vec())
        .collect();
    d.actor_input_rows(&batch.state, &ag, b, work.actor.input_mut(b, d.actor_input()));
    let out = actor.forward_tape(b, &mut work.actor);
    let s = sample_actor(out, b, eps);
    let mut xa = vec![0.0; b * w_in];
    concat(&[(&batch.state, sd), (&s.actions, ad), (&ag, gd)], b, &mut xa);
    let [at_policy1, at_policy2] = &mut work.at_policy;
    let q1 = critics[0].forward(&xa, b, at_policy1).to_vec();
    let q2 = critics[1].forward(&xa, b, at_policy2).to_vec();
    let mut da = vec![0.0; b * ad];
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
        let tape = &mut work.at_policy[c];
        critics[c].backward(tape, &dq, ParamGrad::Skip, Some(&mut dx));
        for i in 0..b {
            for k in 0..ad {
                da[i * ad + k] += dx[i * w_in + sd + k];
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
    lp
}
