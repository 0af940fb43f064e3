//! `cargo bench -p visa-runtime --bench inference`: policy inference time for the default
//! 256×256 actor (median and p99 over single calls). Prints figures; asserts nothing.

use std::hint::black_box;
use std::time::Instant;

use visa_runtime::contract::ActionTransform;
use visa_runtime::export::{write_model, DenseF32, ExportMeta};
use visa_runtime::model::{Activation, DType, Policy, Sampling, Scratch};

fn layer(seed: &mut u64, inputs: usize, outputs: usize, activation: Activation) -> DenseF32 {
    let mut next = || {
        *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((*seed >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 0.2
    };
    DenseF32 {
        inputs,
        outputs,
        weights: (0..inputs * outputs).map(|_| next()).collect(),
        bias: (0..outputs).map(|_| next()).collect(),
        activation,
    }
}

fn main() {
    let mut seed = 1;
    let layers = vec![
        layer(&mut seed, 22, 256, Activation::Relu),
        layer(&mut seed, 256, 256, Activation::Relu),
        layer(&mut seed, 256, 18, Activation::Linear),
    ];
    let meta = ExportMeta {
        task: "dclaw-turn-uniform".into(),
        control_rate_hz: 10.0,
        episode_len: 40,
        input_mean: vec![0.0; 22],
        input_std: vec![1.0; 22],
        action: ActionTransform::dclaw(),
    };
    for dtype in [DType::F32, DType::F16, DType::I8] {
        let file = write_model(&meta, &layers, dtype).unwrap();
        let mut storage = vec![0f32; 80_000];
        let policy = Policy::load(&file, &mut storage).unwrap();
        let mut scratch = Scratch::default();
        let state = [0.1f32; 20];
        let goal = [1.0f32, 0.0];
        for _ in 0..2000 {
            black_box(policy.act(&state, &goal, &mut scratch, Sampling::Deterministic));
        }
        let mut times: Vec<u128> = (0..20_000)
            .map(|_| {
                let t = Instant::now();
                black_box(policy.act(black_box(&state), &goal, &mut scratch, Sampling::Deterministic));
                t.elapsed().as_nanos()
            })
            .collect();
        times.sort_unstable();
        println!(
            "22-256-256-18 actor ({dtype:?} file, {} bytes): median {:.2} µs, p99 {:.2} µs (target p99 <= 20 µs)",
            file.len(),
            times[times.len() / 2] as f64 / 1e3,
            times[times.len() * 99 / 100] as f64 / 1e3
        );
    }
}
