//! `visa-train export`: the actor of a checkpoint as the runtime's compact model, through the
//! runtime's own writer and loader (one definition of the format), with the action error of
//! reduced-precision weights measured on the run's own replayed states.

use anyhow::{bail, Context, Result};
use dclaw_sim::Task;
use visa_runtime::contract::{ActionTransform, ACTOR_INPUT, GOAL_DIM, JOINTS, STATE_DIM};
use visa_runtime::export::{write_model, DenseF32, ExportMeta};
use visa_runtime::model::{Activation, DType, Policy, Sampling, Scratch};

use crate::learners::Agent;
use crate::nn::Mlp;

/// The actor's layers in the runtime's layout (`[outputs][inputs]`, ours is `[inputs][outputs]`).
pub fn dense_layers(actor: &Mlp) -> Vec<DenseF32> {
    let n = actor.sizes.len() - 1;
    actor
        .layers()
        .enumerate()
        .map(|(l, (i, o, w, b))| DenseF32 {
            inputs: i,
            outputs: o,
            weights: (0..o * i).map(|k| w[(k % i) * o + k / i]).collect(),
            bias: b.to_vec(),
            activation: if l + 1 < n {
                Activation::Relu
            } else {
                Activation::Linear
            },
        })
        .collect()
}

/// The model file of `agent`'s actor for `task`, weights stored as `dtype`.
pub fn model_bytes(agent: &Agent, task: Task, dtype: DType) -> Result<Vec<u8>> {
    let meta = ExportMeta {
        task: task.name().to_string(),
        control_rate_hz: (1.0 / visa_runtime::contract::CONTROL_PERIOD_S) as f32,
        episode_len: task.episode_len() as u32,
        // The trainer feeds raw observations: the normalisation is the identity.
        input_mean: vec![0.0; ACTOR_INPUT],
        input_std: vec![1.0; ACTOR_INPUT],
        action: ActionTransform::dclaw(),
    };
    if agent.actor.inputs() != ACTOR_INPUT || agent.actor.outputs() != 2 * JOINTS {
        bail!(
            "the actor maps {} inputs to {} outputs; the D'Claw contract is {} → {}",
            agent.actor.inputs(),
            agent.actor.outputs(),
            ACTOR_INPUT,
            2 * JOINTS
        );
    }
    write_model(&meta, &dense_layers(&agent.actor), dtype).context("encode the model")
}

/// Deterministic actions of a model file on `inputs` (state, goal pairs).
pub fn model_actions(bytes: &[u8], inputs: &[(Vec<f32>, Vec<f32>)]) -> Result<Vec<[f32; JOINTS]>> {
    let mut storage = vec![0f32; bytes.len() + 1024];
    let policy = Policy::load(bytes, &mut storage).context("load the exported model back")?;
    let mut scratch = Scratch::default();
    inputs
        .iter()
        .map(|(s, g)| -> Result<[f32; JOINTS]> {
            let s: &[f32; STATE_DIM] = s.as_slice().try_into().context("a claw state")?;
            let g: &[f32; GOAL_DIM] = g.as_slice().try_into().context("a claw goal")?;
            Ok(policy.act(s, g, &mut scratch, Sampling::Deterministic))
        })
        .collect()
}

/// Largest and mean |action difference| of `reduced` against `reference` on `inputs`.
pub fn action_error(reference: &[u8], reduced: &[u8], inputs: &[(Vec<f32>, Vec<f32>)]) -> Result<(f32, f32)> {
    let a = model_actions(reference, inputs)?;
    let b = model_actions(reduced, inputs)?;
    let mut max = 0f32;
    let mut sum = 0f64;
    for (x, y) in a.iter().zip(&b) {
        for (p, q) in x.iter().zip(y) {
            let d = (p - q).abs();
            max = max.max(d);
            sum += d as f64;
        }
    }
    Ok((max, (sum / (a.len() * JOINTS).max(1) as f64) as f32))
}
