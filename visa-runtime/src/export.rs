//! Writing model files (the trainer's side of [`crate::model`]): from f32 weights, stored as
//! f32, f16 or int8.

use std::vec::Vec;

use crate::contract::{ActionTransform, ACTOR_INPUT, GOAL_DIM, JOINTS, STATE_DIM};
use crate::model::{content_hash, ActionMeta, Activation, DType, Layer, Meta, ModelBody, FORMAT_VERSION, MAGIC};

/// A dense layer in f32, row-major `[outputs][inputs]`.
#[derive(Debug, Clone, PartialEq)]
pub struct DenseF32 {
    /// Input width.
    pub inputs: usize,
    /// Output width.
    pub outputs: usize,
    /// Weights, `outputs × inputs`.
    pub weights: Vec<f32>,
    /// Biases.
    pub bias: Vec<f32>,
    /// Activation.
    pub activation: Activation,
}

/// What `export` writes besides the layers.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportMeta {
    /// Task name.
    pub task: String,
    /// Control rate, Hz.
    pub control_rate_hz: f32,
    /// Steps per episode.
    pub episode_len: u32,
    /// Input normalisation mean, one per input of the actor's row.
    pub input_mean: Vec<f32>,
    /// Input normalisation std.
    pub input_std: Vec<f32>,
    /// Action transform trained with.
    pub action: ActionTransform,
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Serialises an actor as a model file with weights stored as `dtype`.
pub fn write_model(meta: &ExportMeta, layers: &[DenseF32], dtype: DType) -> Result<Vec<u8>, postcard::Error> {
    assert_eq!(meta.input_mean.len(), ACTOR_INPUT, "normalisation over the actor's row");
    let stored: Vec<(Vec<u8>, Vec<u8>, f32)> = layers
        .iter()
        .map(|l| match dtype {
            DType::F32 => (f32_bytes(&l.weights), f32_bytes(&l.bias), 1.0),
            DType::F16 => (
                l.weights
                    .iter()
                    .flat_map(|w| half::f16::from_f32(*w).to_le_bytes())
                    .collect(),
                f32_bytes(&l.bias),
                1.0,
            ),
            DType::I8 => {
                let max = l
                    .weights
                    .iter()
                    .fold(0f32, |m, w| m.max(w.abs()))
                    .max(f32::MIN_POSITIVE);
                let scale = max / 127.0;
                let q = l
                    .weights
                    .iter()
                    .map(|w| (w / scale).round().clamp(-127.0, 127.0) as i8 as u8)
                    .collect();
                (q, f32_bytes(&l.bias), scale)
            }
        })
        .collect();
    let mean = f32_bytes(&meta.input_mean);
    let std = f32_bytes(&meta.input_std);
    let a = &meta.action;
    let action = ActionMeta {
        half_range: a.half_range.map(|x| x as f32),
        min: a.min.map(|x| x as f32),
        max: a.max.map(|x| x as f32),
        max_step: a.max_step as f32,
    };
    let mut body = ModelBody {
        magic: MAGIC,
        version: FORMAT_VERSION,
        meta: Meta {
            task: &meta.task,
            observation_layout: crate::model::OBSERVATION_LAYOUT,
            goal: "valve-cos-sin",
            state_dim: STATE_DIM as u16,
            goal_dim: GOAL_DIM as u16,
            action_dim: JOINTS as u16,
            control_rate_hz: meta.control_rate_hz,
            episode_len: meta.episode_len,
            input_mean: &mean,
            input_std: &std,
            action,
        },
        layers: heapless::Vec::new(),
    };
    for (l, (w, b, scale)) in layers.iter().zip(&stored) {
        let layer = Layer {
            inputs: l.inputs as u16,
            outputs: l.outputs as u16,
            activation: l.activation,
            dtype,
            scale: *scale,
            weights: w,
            bias: b,
        };
        body.layers
            .push(layer)
            .map_err(|_| postcard::Error::SerializeBufferFull)?;
    }
    let mut bytes = postcard::to_allocvec(&body)?;
    let hash = content_hash(&bytes);
    bytes.extend_from_slice(&hash);
    Ok(bytes)
}
