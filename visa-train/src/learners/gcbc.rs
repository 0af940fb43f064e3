//! Goal-conditioned behaviour cloning: the actor alone, fitted to the data's actions toward
//! each row's own future goal.

use super::actor::behaviour_cloning;
use super::{Batch, TermResult, UpdateBuffers, UpdateStats};
use crate::nn::Mlp;

/// GCBC: maximise log π(a_data | s, goal(s_v)). Returns the mean log-likelihood.
pub(super) fn gradients(actor: &Mlp, batch: &Batch, work: &mut UpdateBuffers, stats: &mut UpdateStats) -> TermResult {
    let lp = behaviour_cloning(actor, batch, 1.0, false, work);
    stats.actor_loss = -lp;
    Ok(lp)
}
