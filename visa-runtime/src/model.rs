//! The compact policy model: one definition, written by `visa-train export` and read here on
//! the robot, `no_std` and without allocation.
//!
//! A file is postcard: magic `VISA`, format version, metadata (task, observation layout,
//! normalisation, action scaling, timing), the layers, then a SHA-256 of every byte before it.
//! Loading checks each of those and decodes the weights — f32, f16 or int8 with a scale —
//! into caller-owned f32 storage, so inference runs over contiguous floats.

use heapless::Vec as HVec;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::contract::{actor_input, ACTOR_INPUT, ACTOR_INPUT_LAYOUT, GOAL_DIM, JOINTS, STATE_DIM};

/// The file magic.
pub const MAGIC: [u8; 4] = *b"VISA";
/// The format version this build reads and writes.
pub const FORMAT_VERSION: u16 = 1;
/// The observation layout of the D'Claw contract ([`crate::contract`]): state (20) then goal
/// (2), what the controller logs, fine-tuning reads, and the actor's input row is.
pub const OBSERVATION_LAYOUT: &str = ACTOR_INPUT_LAYOUT;
/// Lower clip of the actor's log σ, as the trainer applies it (CRL's bounds).
pub const LOG_STD_MIN: f32 = -5.0;
/// Upper clip of the actor's log σ.
pub const LOG_STD_MAX: f32 = 2.0;
/// Most layers a model may have.
pub const MAX_LAYERS: usize = 8;
/// Widest layer a model may have (inference scratch is sized by it).
pub const MAX_WIDTH: usize = 1024;

/// Activation after a layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Activation {
    /// max(0, x).
    Relu,
    /// Identity (the output layer).
    Linear,
}

/// How a layer's weights are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum DType {
    /// 4-byte little-endian floats.
    F32,
    /// IEEE half floats.
    F16,
    /// Signed bytes times the layer's scale.
    I8,
}

impl DType {
    fn size(self) -> usize {
        match self {
            DType::F32 => 4,
            DType::F16 => 2,
            DType::I8 => 1,
        }
    }
}

/// One dense layer: `y = act(W x + b)`, W row-major `[outputs][inputs]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Layer<'a> {
    /// Input width.
    pub inputs: u16,
    /// Output width.
    pub outputs: u16,
    /// Activation.
    pub activation: Activation,
    /// Weight storage.
    pub dtype: DType,
    /// Dequantisation scale (int8 only; 1 otherwise).
    pub scale: f32,
    /// Weights, `outputs × inputs` values in `dtype`.
    #[serde(borrow)]
    pub weights: &'a [u8],
    /// Biases, `outputs` f32 values.
    #[serde(borrow)]
    pub bias: &'a [u8],
}

/// The action transform the policy was trained with.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ActionMeta {
    /// Half-range per joint, rad.
    pub half_range: [f32; JOINTS],
    /// Lower joint limits, rad.
    pub min: [f32; JOINTS],
    /// Upper joint limits, rad.
    pub max: [f32; JOINTS],
    /// Largest target change per control step, rad.
    pub max_step: f32,
}

impl ActionMeta {
    /// The transform in the contract's terms (f64).
    pub fn transform(&self) -> crate::contract::ActionTransform {
        crate::contract::ActionTransform {
            half_range: self.half_range.map(f64::from),
            min: self.min.map(f64::from),
            max: self.max.map(f64::from),
            max_step: self.max_step as f64,
        }
    }
}

/// What the model was trained on and how to feed it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Meta<'a> {
    /// Task name (`dclaw-turn-uniform`, ...).
    pub task: &'a str,
    /// How the actor's input is built from the observation: [`OBSERVATION_LAYOUT`].
    pub observation_layout: &'a str,
    /// Goal definition (`valve-cos-sin`).
    pub goal: &'a str,
    /// State width.
    pub state_dim: u16,
    /// Goal width.
    pub goal_dim: u16,
    /// Action width.
    pub action_dim: u16,
    /// Control rate, Hz.
    pub control_rate_hz: f32,
    /// Control steps per episode.
    pub episode_len: u32,
    /// Input normalisation: (x − mean) / std, f32 per input of the actor's row.
    #[serde(borrow)]
    pub input_mean: &'a [u8],
    /// See `input_mean`.
    #[serde(borrow)]
    pub input_std: &'a [u8],
    /// Action scaling.
    pub action: ActionMeta,
}

/// The serialised body (everything the hash covers).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelBody<'a> {
    /// [`MAGIC`].
    pub magic: [u8; 4],
    /// [`FORMAT_VERSION`].
    pub version: u16,
    /// Metadata.
    #[serde(borrow)]
    pub meta: Meta<'a>,
    /// The actor's layers; the last outputs the Gaussian mean then log-std per action.
    #[serde(borrow)]
    pub layers: HVec<Layer<'a>, MAX_LAYERS>,
}

/// Why a model file was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ModelError {
    /// Shorter than magic, version and hash.
    #[error("model file truncated ({0} bytes)")]
    Truncated(usize),
    /// Not a model file.
    #[error("not a visa model file (bad magic)")]
    BadMagic,
    /// Another format version.
    #[error("model format version {found}, this build reads version {expected}")]
    Version {
        /// In the file.
        found: u16,
        /// Supported.
        expected: u16,
    },
    /// The content hash does not match: the file is corrupted.
    #[error("model content hash mismatch: the file is corrupted")]
    Hash,
    /// The body does not decode.
    #[error("model body does not decode: {0}")]
    Decode(&'static str),
    /// The layers do not chain, or do not fit the contract.
    #[error("model shape mismatch: {0}")]
    Shape(&'static str),
    /// The observation layout is not the one this build builds the actor's input for.
    #[error("model observation layout is not {OBSERVATION_LAYOUT}, the only one this build reads")]
    Layout,
    /// The action block cannot drive a claw: the field is named.
    #[error("model action transform: {0}")]
    Action(&'static str),
    /// A weight, bias or normalisation value is not finite.
    #[error("model holds non-finite values")]
    NotFinite,
    /// The caller's weight storage is too small.
    #[error("model needs {needed} weights of storage, {available} given")]
    Storage {
        /// Values needed.
        needed: usize,
        /// Values available.
        available: usize,
    },
}

/// The SHA-256 of `body`.
pub fn content_hash(body: &[u8]) -> [u8; 32] {
    Sha256::digest(body).into()
}

fn f32_at(bytes: &[u8], i: usize) -> f32 {
    f32::from_le_bytes([bytes[4 * i], bytes[4 * i + 1], bytes[4 * i + 2], bytes[4 * i + 3]])
}

/// A layer's place in the storage.
#[derive(Debug, Clone, Copy, PartialEq)]
struct LayerView {
    inputs: usize,
    outputs: usize,
    activation: Activation,
    weights: usize,
    bias: usize,
}

/// A loaded policy: metadata plus weights decoded into f32 storage.
#[derive(Debug)]
pub struct Policy<'s> {
    storage: &'s [f32],
    layers: HVec<LayerView, MAX_LAYERS>,
    mean: usize,
    std: usize,
    /// The model's metadata, copied out of the file (strings dropped).
    pub action: ActionMeta,
    /// Control rate, Hz.
    pub control_rate_hz: f32,
    /// Control steps per episode.
    pub episode_len: u32,
    /// The task it was trained on (`dclaw-turn-uniform`, ...), copied out of the file.
    pub task: heapless::String<MAX_TASK_NAME>,
    /// The content hash.
    pub hash: [u8; 32],
}

/// The longest task name a model file may carry, bytes.
pub const MAX_TASK_NAME: usize = 64;

/// Scratch space for one inference.
#[derive(Debug, Clone)]
pub struct Scratch {
    a: [f32; MAX_WIDTH],
    b: [f32; MAX_WIDTH],
}

impl Default for Scratch {
    fn default() -> Self {
        Scratch {
            a: [0.0; MAX_WIDTH],
            b: [0.0; MAX_WIDTH],
        }
    }
}

/// The seeded generator of exploration noise: `rand_xoshiro`'s xoshiro128++ (small, `no_std`)
/// with `rand_distr`'s normal samples, so collection runs on the robot are reproducible.
#[derive(Debug, Clone)]
pub struct NoiseRng(rand_xoshiro::Xoshiro128PlusPlus);

impl NoiseRng {
    /// Seeded generator.
    pub fn new(seed: u64) -> NoiseRng {
        use rand::SeedableRng;
        NoiseRng(rand_xoshiro::Xoshiro128PlusPlus::seed_from_u64(seed))
    }

    /// Uniform in (0, 1].
    pub fn uniform(&mut self) -> f32 {
        use rand::Rng;
        1.0 - self.0.random::<f32>()
    }

    /// Standard normal.
    pub fn normal(&mut self) -> f32 {
        use rand::Rng;
        self.0.sample(rand_distr::StandardNormal)
    }
}

/// How to turn the Gaussian into an action.
#[derive(Debug)]
pub enum Sampling<'r> {
    /// tanh(μ).
    Deterministic,
    /// tanh(μ + σ·ε): σ from the policy's log-std times `scale`, or a fixed `std` if given.
    Stochastic {
        /// The noise source.
        rng: &'r mut NoiseRng,
        /// Multiplies the policy's own σ.
        scale: f32,
    },
}

impl<'s> Policy<'s> {
    /// Validates `file` and decodes its weights into `storage`.
    pub fn load(file: &[u8], storage: &'s mut [f32]) -> Result<Policy<'s>, ModelError> {
        if file.len() < 4 + 1 + 32 {
            return Err(ModelError::Truncated(file.len()));
        }
        if file[..4] != MAGIC {
            return Err(ModelError::BadMagic);
        }
        // The version is a varint right after the magic: check it before trusting the rest.
        let (version, _) =
            postcard::take_from_bytes::<u16>(&file[4..]).map_err(|_| ModelError::Truncated(file.len()))?;
        if version != FORMAT_VERSION {
            return Err(ModelError::Version {
                found: version,
                expected: FORMAT_VERSION,
            });
        }
        let (body_bytes, hash) = file.split_at(file.len() - 32);
        if content_hash(body_bytes) != hash {
            return Err(ModelError::Hash);
        }
        let body: ModelBody<'_> = postcard::from_bytes(body_bytes).map_err(|_| ModelError::Decode("postcard"))?;
        let m = &body.meta;
        if m.observation_layout != OBSERVATION_LAYOUT {
            return Err(ModelError::Layout);
        }
        if (m.state_dim as usize, m.goal_dim as usize, m.action_dim as usize) != (STATE_DIM, GOAL_DIM, JOINTS) {
            return Err(ModelError::Shape(
                "state, goal or action width differs from the D'Claw contract",
            ));
        }
        if !(m.control_rate_hz.is_finite() && m.control_rate_hz > 0.0) || m.episode_len == 0 {
            return Err(ModelError::Shape("control rate or episode length"));
        }
        m.action.transform().check().map_err(ModelError::Action)?;
        let n_in = ACTOR_INPUT;
        if m.input_mean.len() != 4 * n_in || m.input_std.len() != 4 * n_in {
            return Err(ModelError::Shape("normalisation vectors"));
        }
        if body.layers.is_empty() {
            return Err(ModelError::Shape("no layers"));
        }
        let mut width = n_in;
        let mut needed = 2 * n_in;
        for (k, l) in body.layers.iter().enumerate() {
            let (i, o) = (l.inputs as usize, l.outputs as usize);
            if i != width || o == 0 || o > MAX_WIDTH || i > MAX_WIDTH {
                return Err(ModelError::Shape("layers do not chain"));
            }
            if l.weights.len() != i * o * l.dtype.size() || l.bias.len() != 4 * o {
                return Err(ModelError::Shape("layer byte lengths"));
            }
            let last = k + 1 == body.layers.len();
            if last && (o != 2 * JOINTS || l.activation != Activation::Linear) {
                return Err(ModelError::Shape(
                    "the output layer must be linear with mean and log-std per action",
                ));
            }
            if !(l.scale.is_finite() && l.scale > 0.0) {
                return Err(ModelError::NotFinite);
            }
            needed += i * o + o;
            width = o;
        }
        if storage.len() < needed {
            return Err(ModelError::Storage {
                needed,
                available: storage.len(),
            });
        }
        // Decode into storage: normalisation first, then each layer's weights and biases.
        let mut at = 0;
        fn put(storage: &mut [f32], at: &mut usize, v: f32) -> Result<(), ModelError> {
            if !v.is_finite() {
                return Err(ModelError::NotFinite);
            }
            storage[*at] = v;
            *at += 1;
            Ok(())
        }
        let mean = at;
        for i in 0..n_in {
            put(storage, &mut at, f32_at(m.input_mean, i))?;
        }
        let std = at;
        for i in 0..n_in {
            let s = f32_at(m.input_std, i);
            if s <= 0.0 {
                return Err(ModelError::Shape("normalisation std must be positive"));
            }
            put(storage, &mut at, s)?;
        }
        let mut layers = HVec::new();
        for l in body.layers.iter() {
            let n = l.inputs as usize * l.outputs as usize;
            let weights = at;
            for j in 0..n {
                let w = match l.dtype {
                    DType::F32 => f32_at(l.weights, j),
                    DType::F16 => half::f16::from_le_bytes([l.weights[2 * j], l.weights[2 * j + 1]]).to_f32(),
                    DType::I8 => l.weights[j] as i8 as f32 * l.scale,
                };
                put(storage, &mut at, w)?;
            }
            let bias = at;
            for j in 0..l.outputs as usize {
                put(storage, &mut at, f32_at(l.bias, j))?;
            }
            let view = LayerView {
                inputs: l.inputs as usize,
                outputs: l.outputs as usize,
                activation: l.activation,
                weights,
                bias,
            };
            layers.push(view).map_err(|_| ModelError::Shape("too many layers"))?;
        }
        let mut h = [0u8; 32];
        h.copy_from_slice(hash);
        let task =
            heapless::String::try_from(m.task).map_err(|_| ModelError::Shape("task name longer than 64 bytes"))?;
        Ok(Policy {
            task,
            storage,
            layers,
            mean,
            std,
            action: m.action,
            control_rate_hz: m.control_rate_hz,
            episode_len: m.episode_len,
            hash: h,
        })
    }

    /// Weights and biases in the model.
    pub fn parameters(&self) -> usize {
        self.layers.iter().map(|l| l.inputs * l.outputs + l.outputs).sum()
    }

    /// The Gaussian's mean and log-std for `state` and `goal`.
    pub fn distribution(
        &self,
        state: &[f32; STATE_DIM],
        goal: &[f32; GOAL_DIM],
        scratch: &mut Scratch,
    ) -> ([f32; JOINTS], [f32; JOINTS]) {
        let s = self.storage;
        let mut row = [0f32; ACTOR_INPUT];
        actor_input(state, goal, &mut row);
        for (i, x) in row.iter().enumerate() {
            scratch.a[i] = (x - s[self.mean + i]) / s[self.std + i];
        }
        let (mut input, mut output) = (&mut scratch.a, &mut scratch.b);
        for l in &self.layers {
            let w = &s[l.weights..l.weights + l.inputs * l.outputs];
            let b = &s[l.bias..l.bias + l.outputs];
            let x = &input[..l.inputs];
            for (o, (row, bias)) in output[..l.outputs].iter_mut().zip(w.chunks_exact(l.inputs).zip(b)) {
                let v = dot(row, x) + bias;
                *o = match l.activation {
                    Activation::Relu => v.max(0.0),
                    Activation::Linear => v,
                };
            }
            core::mem::swap(&mut input, &mut output);
        }
        let mut mean = [0f32; JOINTS];
        let mut log_std = [0f32; JOINTS];
        mean.copy_from_slice(&input[..JOINTS]);
        log_std.copy_from_slice(&input[JOINTS..2 * JOINTS]);
        (mean, log_std)
    }

    /// The action for `state` and `goal`: tanh(μ), or tanh(μ + σ·ε) when sampling.
    pub fn act(
        &self,
        state: &[f32; STATE_DIM],
        goal: &[f32; GOAL_DIM],
        scratch: &mut Scratch,
        sampling: Sampling<'_>,
    ) -> [f32; JOINTS] {
        let (mean, log_std) = self.distribution(state, goal, scratch);
        match sampling {
            Sampling::Deterministic => mean.map(libm::tanhf),
            Sampling::Stochastic { rng, scale } => core::array::from_fn(|i| {
                let sigma = libm::expf(log_std[i].clamp(LOG_STD_MIN, LOG_STD_MAX)) * scale;
                libm::tanhf(mean[i] + sigma * rng.normal())
            }),
        }
    }
}

/// Dot product with eight accumulators, which the compiler keeps in SIMD registers.
#[inline]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; 8];
    let (ac, ar) = a.split_at(a.len() / 8 * 8);
    let (bc, br) = b.split_at(ac.len());
    for (x, y) in ac.chunks_exact(8).zip(bc.chunks_exact(8)) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    let mut s = (acc[0] + acc[4]) + (acc[1] + acc[5]) + (acc[2] + acc[6]) + (acc[3] + acc[7]);
    for (x, y) in ar.iter().zip(br) {
        s += x * y;
    }
    s
}
