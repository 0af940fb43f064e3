//! The model format and inference core: round trips, an independent f64 forward pass,
//! quantisation error, and refusal of every kind of bad file.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use visa_runtime::contract::ActionTransform;
use visa_runtime::export::{write_model, DenseF32, ExportMeta};
use visa_runtime::model::{Activation, DType, ModelError, NoiseRng, Policy, Sampling, Scratch};

fn layer(rng: &mut StdRng, inputs: usize, outputs: usize, activation: Activation) -> DenseF32 {
    let bound = (6.0 / (inputs + outputs) as f32).sqrt();
    DenseF32 {
        inputs,
        outputs,
        weights: (0..inputs * outputs).map(|_| rng.random_range(-bound..bound)).collect(),
        bias: (0..outputs).map(|_| rng.random_range(-0.1..0.1)).collect(),
        activation,
    }
}

fn actor(seed: u64) -> (ExportMeta, Vec<DenseF32>) {
    let mut rng = StdRng::seed_from_u64(seed);
    let layers = vec![
        layer(&mut rng, 22, 256, Activation::Relu),
        layer(&mut rng, 256, 256, Activation::Relu),
        layer(&mut rng, 256, 18, Activation::Linear),
    ];
    let meta = ExportMeta {
        task: "dclaw-turn-uniform".into(),
        control_rate_hz: 10.0,
        episode_len: 40,
        input_mean: (0..22).map(|_| rng.random_range(-0.2..0.2)).collect(),
        input_std: (0..22).map(|_| rng.random_range(0.5..1.5)).collect(),
        action: ActionTransform::dclaw(),
    };
    (meta, layers)
}

/// The forward pass written out again in f64, as the reference.
fn reference(meta: &ExportMeta, layers: &[DenseF32], state: &[f32; 20], goal: &[f32; 2]) -> [f64; 9] {
    let row: Vec<f64> = state.iter().chain(goal).map(|&v| v as f64).collect();
    let mut x: Vec<f64> = row
        .iter()
        .enumerate()
        .map(|(i, &v)| (v - meta.input_mean[i] as f64) / meta.input_std[i] as f64)
        .collect();
    for l in layers {
        x = (0..l.outputs)
            .map(|o| {
                let v: f64 = (0..l.inputs)
                    .map(|i| l.weights[o * l.inputs + i] as f64 * x[i])
                    .sum::<f64>()
                    + l.bias[o] as f64;
                if l.activation == Activation::Relu {
                    v.max(0.0)
                } else {
                    v
                }
            })
            .collect();
    }
    core::array::from_fn(|i| x[i].tanh())
}

fn random_input(rng: &mut StdRng) -> ([f32; 20], [f32; 2]) {
    let a: f32 = rng.random_range(-3.2..3.2);
    let v: f32 = rng.random_range(-3.2..3.2);
    let mut s: [f32; 20] = core::array::from_fn(|_| rng.random_range(-1.5..1.5));
    (s[9], s[10]) = (v.cos(), v.sin());
    (s, [a.cos(), a.sin()])
}

/// Largest |action − reference| of `policy` over 500 random inputs.
fn worst_error(policy: &Policy<'_>, meta: &ExportMeta, layers: &[DenseF32], rng: &mut StdRng) -> f64 {
    let mut scratch = Scratch::default();
    let mut worst = 0f64;
    for _ in 0..500 {
        let (s, g) = random_input(rng);
        let a = policy.act(&s, &g, &mut scratch, Sampling::Deterministic);
        let r = reference(meta, layers, &s, &g);
        for i in 0..9 {
            worst = worst.max((a[i] as f64 - r[i]).abs());
        }
    }
    worst
}

#[test]
fn inference_matches_an_independent_forward_pass() {
    let (meta, layers) = actor(1);
    let file = write_model(&meta, &layers, DType::F32).unwrap();
    let mut storage = vec![0f32; 100_000];
    let policy = Policy::load(&file, &mut storage).unwrap();
    assert_eq!(policy.parameters(), 22 * 256 + 256 + 256 * 256 + 256 + 256 * 18 + 18);
    assert_eq!((policy.control_rate_hz, policy.episode_len), (10.0, 40));
    let worst = worst_error(&policy, &meta, &layers, &mut StdRng::seed_from_u64(2));
    assert!(worst < 1e-5, "max |error| {worst}");
}

/// Three hidden layers (the main job's actor) and widths that are not multiples of the
/// inference core's 8-wide blocks, so both paths of its dot product (blocks and remainder)
/// are compared with the reference.
#[test]
fn deeper_and_odd_width_models_match_the_reference() {
    let (meta, _) = actor(3);
    let mut rng = StdRng::seed_from_u64(4);
    for widths in [[256, 256, 256], [45, 37, 71], [33, 8, 7]] {
        let layers = vec![
            layer(&mut rng, 22, widths[0], Activation::Relu),
            layer(&mut rng, widths[0], widths[1], Activation::Relu),
            layer(&mut rng, widths[1], widths[2], Activation::Relu),
            layer(&mut rng, widths[2], 18, Activation::Linear),
        ];
        let file = write_model(&meta, &layers, DType::F32).unwrap();
        let mut storage = vec![0f32; 300_000];
        let policy = Policy::load(&file, &mut storage).unwrap();
        let worst = worst_error(&policy, &meta, &layers, &mut StdRng::seed_from_u64(5));
        assert!(worst < 1e-5, "{widths:?}: max |error| {worst}");
    }
}

/// A model whose observation layout is not the contract's (here the relative actor input of
/// earlier builds, removed since) is refused, naming the one layout this build reads.
#[test]
fn a_model_of_another_observation_layout_is_refused() {
    let (meta, layers) = actor(11);
    let file = write_model(&meta, &layers, DType::F32).unwrap();
    let (body, _) = file.split_at(file.len() - 32);
    let (ours, other) = (b"dclaw-state20-goal2-v1", b"dclaw-state20-goal2-v2");
    let at = body
        .windows(ours.len())
        .position(|w| w == ours)
        .expect("the layout in the body");
    let mut body = body.to_vec();
    body[at..at + other.len()].copy_from_slice(other);
    let mut file = body.clone();
    file.extend(visa_runtime::model::content_hash(&body));
    let mut storage = vec![0f32; 100_000];
    let err = Policy::load(&file, &mut storage).unwrap_err();
    assert_eq!(err, ModelError::Layout);
    assert!(err.to_string().contains("dclaw-state20-goal2-v1"), "{err}");
}

#[test]
fn quantised_weights_stay_close() {
    let (meta, layers) = actor(3);
    let mut storage = vec![0f32; 100_000];
    let mut rng = StdRng::seed_from_u64(4);
    let inputs: Vec<_> = (0..200).map(|_| random_input(&mut rng)).collect();
    let mut errors = Vec::new();
    let mut sizes = Vec::new();
    for dtype in [DType::F16, DType::I8] {
        let file = write_model(&meta, &layers, dtype).unwrap();
        sizes.push(file.len());
        let policy = Policy::load(&file, &mut storage).unwrap();
        let mut scratch = Scratch::default();
        let worst = inputs
            .iter()
            .map(|(s, g)| {
                let a = policy.act(s, g, &mut scratch, Sampling::Deterministic);
                let r = reference(&meta, &layers, s, g);
                (0..9).map(|i| (a[i] as f64 - r[i]).abs()).fold(0.0, f64::max)
            })
            .fold(0.0, f64::max);
        errors.push(worst);
    }
    assert!(errors[0] < 5e-3, "f16 action error {}", errors[0]);
    assert!(errors[1] < 0.1, "int8 action error {}", errors[1]);
    let f32_size = write_model(&meta, &layers, DType::F32).unwrap().len();
    assert!(
        sizes[0] < f32_size * 6 / 10 && sizes[1] < f32_size * 4 / 10,
        "{sizes:?} vs {f32_size}"
    );
}

#[test]
fn stochastic_actions_are_seeded_and_bounded() {
    let (meta, layers) = actor(5);
    let file = write_model(&meta, &layers, DType::F32).unwrap();
    let mut storage = vec![0f32; 100_000];
    let policy = Policy::load(&file, &mut storage).unwrap();
    let mut scratch = Scratch::default();
    let (s, g) = random_input(&mut StdRng::seed_from_u64(6));
    let run = |seed| {
        let mut rng = NoiseRng::new(seed);
        let mut scratch = Scratch::default();
        (0..20)
            .map(|_| {
                policy.act(
                    &s,
                    &g,
                    &mut scratch,
                    Sampling::Stochastic {
                        rng: &mut rng,
                        scale: 1.0,
                    },
                )
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(run(1), run(1));
    assert_ne!(run(1), run(2));
    assert!(run(3).iter().flatten().all(|a| a.abs() <= 1.0));
    // Zero noise scale is the deterministic action.
    let mut rng = NoiseRng::new(0);
    let det = policy.act(&s, &g, &mut scratch, Sampling::Deterministic);
    assert_eq!(
        policy.act(
            &s,
            &g,
            &mut scratch,
            Sampling::Stochastic {
                rng: &mut rng,
                scale: 0.0
            }
        ),
        det
    );
    // The noise is standard normal.
    let mut rng = NoiseRng::new(9);
    let xs: Vec<f32> = (0..20000).map(|_| rng.normal()).collect();
    let mean = xs.iter().sum::<f32>() / xs.len() as f32;
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / xs.len() as f32;
    assert!(mean.abs() < 0.03 && (var - 1.0).abs() < 0.05, "{mean} {var}");
}

#[test]
fn bad_files_are_refused_with_the_reason() {
    let (meta, layers) = actor(7);
    let good = write_model(&meta, &layers, DType::F32).unwrap();
    let mut storage = vec![0f32; 100_000];
    let load = |bytes: &[u8], storage: &mut [f32]| Policy::load(bytes, storage).map(|_| ()).unwrap_err();
    assert_eq!(load(&good[..10], &mut storage), ModelError::Truncated(10));
    assert_eq!(load(&good[..good.len() - 1], &mut storage), ModelError::Hash);
    let mut bad = good.clone();
    bad[0] = b'X';
    assert_eq!(load(&bad, &mut storage), ModelError::BadMagic);
    let mut flipped = good.clone();
    flipped[500] ^= 0x40;
    assert_eq!(load(&flipped, &mut storage), ModelError::Hash);
    // A newer format version, correctly hashed.
    let mut newer = good[..good.len() - 32].to_vec();
    newer[4] = 2;
    let h = visa_runtime::model::content_hash(&newer);
    newer.extend_from_slice(&h);
    assert_eq!(
        load(&newer, &mut storage),
        ModelError::Version { found: 2, expected: 1 }
    );
    // A layout this build does not know, correctly hashed.
    let body_bytes = &good[..good.len() - 32];
    let mut body: visa_runtime::model::ModelBody<'_> = postcard::from_bytes(body_bytes).unwrap();
    body.meta.observation_layout = "dclaw-state21-v9";
    let mut unknown = postcard::to_allocvec(&body).unwrap();
    let h = visa_runtime::model::content_hash(&unknown);
    unknown.extend_from_slice(&h);
    let e = load(&unknown, &mut storage);
    assert!(
        matches!(e, ModelError::Layout) && e.to_string().contains("dclaw-state20-goal2-v1"),
        "{e}"
    );
    // Layers that do not chain, and an output layer of the wrong width.
    let mut broken = layers.clone();
    broken[1].inputs = 128;
    broken[1].weights.truncate(128 * 256);
    assert!(matches!(
        load(&write_model(&meta, &broken, DType::F32).unwrap(), &mut storage),
        ModelError::Shape(_)
    ));
    let mut narrow = layers.clone();
    narrow[2].outputs = 9;
    narrow[2].weights.truncate(9 * 256);
    narrow[2].bias.truncate(9);
    assert!(matches!(
        load(&write_model(&meta, &narrow, DType::F32).unwrap(), &mut storage),
        ModelError::Shape(_)
    ));
    // A NaN weight.
    let mut nan = layers.clone();
    nan[0].weights[17] = f32::NAN;
    assert_eq!(
        load(&write_model(&meta, &nan, DType::F32).unwrap(), &mut storage),
        ModelError::NotFinite
    );
    // Too little storage.
    let e = load(&good, &mut storage[..1000]);
    assert!(matches!(e, ModelError::Storage { available: 1000, .. }), "{e}");
    assert!(e.to_string().contains("storage"));
}

#[test]
fn an_action_block_that_cannot_drive_a_claw_is_refused_at_load() {
    let (meta, layers) = actor(11);
    let mut storage = vec![0f32; 100_000];
    type Edit = fn(&mut ActionTransform);
    let cases: [(&str, Edit); 4] = [
        ("joint limit min must be below max", |a| {
            a.min[2] = 0.5;
            a.max[2] = -0.5;
        }),
        ("max_step must be finite and positive", |a| a.max_step = 0.0),
        ("max_step must be finite and positive", |a| a.max_step = f64::NAN),
        ("half_range must be finite and positive", |a| a.half_range[4] = -1.0),
    ];
    for (why, edit) in cases {
        let mut m = meta.clone();
        edit(&mut m.action);
        let bytes = write_model(&m, &layers, DType::F32).unwrap();
        let e = Policy::load(&bytes, &mut storage).map(|_| ()).unwrap_err();
        assert_eq!(e, ModelError::Action(why));
        assert!(e.to_string().contains(why));
    }
}

#[test]
fn random_corruption_never_panics() {
    let (meta, layers) = actor(8);
    let good = write_model(&meta, &layers, DType::I8).unwrap();
    let mut storage = vec![0f32; 100_000];
    let mut rng = StdRng::seed_from_u64(9);
    for _ in 0..20_000 {
        let mut b = good.clone();
        match rng.random_range(0..3) {
            0 => {
                let n = rng.random_range(0..b.len());
                b.truncate(n)
            }
            1 => {
                let i = rng.random_range(0..b.len());
                b[i] = rng.random()
            }
            _ => {
                // Corrupt the body and re-hash, so the decoder itself is exercised.
                let body_len = b.len() - 32;
                for _ in 0..rng.random_range(1..4) {
                    let i = rng.random_range(0..body_len);
                    b[i] = rng.random();
                }
                let h = visa_runtime::model::content_hash(&b[..body_len]);
                b[body_len..].copy_from_slice(&h);
            }
        }
        let _ = Policy::load(&b, &mut storage);
    }
}
