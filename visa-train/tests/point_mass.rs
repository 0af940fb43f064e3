//! Smoke test of the learners on a task small enough for CI: a point mass on a plane, steered
//! by two of the action components toward a goal position. ViSA (and CRL) must learn it to
//! high success from goal-conditioned contrastive learning alone: no reward is ever seen.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use visa_runtime::contract::{GOAL_DIM, JOINTS, STATE_DIM};
use visa_train::env::Dims;
use visa_train::learners::{Agent, Algo, Batch, LearnerConfig, SafeObjective, UpdateStats};
use visa_train::losses::tanh_gaussian;
use visa_train::nn::gemm::Precision;
use visa_train::nn::Tape;
use visa_train::replay::{Episode, ReplayBuffer};

const LEN: usize = 25;
const STEP: f32 = 0.15;
const SUCCESS: f32 = 0.15;

fn state(p: [f32; 2]) -> [f32; STATE_DIM] {
    let mut s = [0.0; STATE_DIM];
    s[0] = p[0];
    s[1] = p[1];
    s
}

/// One episode; `None` policy acts at random. Returns the episode and the final distance.
fn episode(agent: Option<&Agent>, deterministic: bool, rng: &mut ChaCha8Rng) -> (Episode, f32) {
    let mut p = [rng.random_range(-1.0..1.0f32), rng.random_range(-1.0..1.0f32)];
    let goal = [rng.random_range(-1.0..1.0f32), rng.random_range(-1.0..1.0f32)];
    // The claw's widths (the plane in the state's first two columns, the rest zero), the
    // shapes the figures below were measured at.
    let mut e = Episode::start(Dims::CLAW, &state(p), &p);
    let mut tape = Tape::default();
    for _ in 0..LEN {
        let a: [f32; JOINTS] = match agent {
            None => core::array::from_fn(|_| rng.random_range(-1.0..1.0)),
            Some(agent) => {
                let mut x = [0.0; STATE_DIM + GOAL_DIM];
                x[..STATE_DIM].copy_from_slice(&state(p));
                x[STATE_DIM..].copy_from_slice(&goal);
                let out = agent.actor.forward(&x, 1, &mut tape).to_vec();
                core::array::from_fn(|k| {
                    if deterministic {
                        out[k].tanh()
                    } else {
                        let eps: f32 = rng.sample(StandardNormal);
                        tanh_gaussian(out[k], out[JOINTS + k], eps).action
                    }
                })
            }
        };
        p = [
            (p[0] + STEP * a[0]).clamp(-1.0, 1.0),
            (p[1] + STEP * a[1]).clamp(-1.0, 1.0),
        ];
        e.step(&a, &state(p), &p);
    }
    let d = ((p[0] - goal[0]).powi(2) + (p[1] - goal[1]).powi(2)).sqrt();
    (e, d)
}

fn success_after_training(algo: Algo, precision: Precision, seed: u64) -> f64 {
    train(algo, LearnerConfig::new(algo).objective.safe, precision, seed).0
}

/// Success of the deterministic policy after training, and the last update's statistics.
fn train(algo: Algo, safe: SafeObjective, precision: Precision, seed: u64) -> (f64, UpdateStats) {
    let config = {
        let mut c = LearnerConfig::new(algo);
        c.objective.safe = safe;
        c.precision = precision;
        c.sampling.batch = 64;
        c.networks.hidden = vec![64, 64];
        c.networks.repr = 16;
        c.optimiser.lr_critic = 1e-3;
        c.optimiser.lr_actor = 1e-3;
        c.optimiser.lr_alpha = 1e-3;
        c
    };
    let (batch, gamma, aug) = (config.sampling.batch, config.sampling.gamma, config.sampling.aug);
    let mut agent = Agent::new(config, seed);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut buffer = ReplayBuffer::new(100_000);
    for _ in 0..160 {
        buffer.push(episode(None, false, &mut rng).0);
    }
    let mut last = UpdateStats::default();
    for _ in 0..160 {
        for _ in 0..50 {
            let mut rows = buffer.sample(&mut rng, batch, gamma, aug).expect("enough episodes");
            if agent.config.needs_alt_augmented() {
                buffer.redraw_augmented(&mut rows, &mut rng, gamma, aug);
            }
            last = agent
                .update(&Batch::from_rows(&rows, Dims::CLAW))
                .expect("finite update");
        }
        for _ in 0..4 {
            buffer.push(episode(Some(&agent), false, &mut rng).0);
        }
    }
    let n = 100;
    let hits = (0..n)
        .filter(|_| episode(Some(&agent), true, &mut rng).1 < SUCCESS)
        .count();
    (hits as f64 / n as f64, last)
}

/// The check in miniature: the default reading keeps I_BO(L_va) clearly above −log B
/// once learning has started, where `ours` leaves it flat at −log B.
#[test]
fn the_default_visa_keeps_its_boosted_critic_informative() {
    let log_b = 64f32.ln();
    let default = LearnerConfig::new(Algo::Visa).objective.safe;
    assert!(default.is_sound(), "{default}");
    let (_, st) = train(Algo::Visa, default, Precision::F32, 2);
    assert!(
        st.i_bo > -log_b + 1.0,
        "{default} I_BO {} vs −log B {}",
        st.i_bo,
        -log_b
    );
    let (_, ours) = train(Algo::Visa, SafeObjective::Ours, Precision::F32, 2);
    assert!(ours.i_bo < -log_b + 0.3, "ours I_BO {} vs −log B {}", ours.i_bo, -log_b);
}

#[test]
fn visa_learns_to_reach_goals_on_a_plane() {
    // A random policy ends within 0.15 of the goal about 2% of the time. The sound readings
    // learn this plane less well than the degenerate `ours` (which is CRL): `boosted` at seeds
    // 1–4 gave 0.77, 0.84, 0.89, 0.65 against 0.94, 0.99, 0.95, 0.89, and `conditional` 0.78,
    // 0.63, 0.74, 0.92 (measured when the readings came in), so the bar is learning, not CRL's.
    let s = success_after_training(Algo::Visa, Precision::F32, 1);
    assert!(s >= 0.6, "ViSA success {s}");
}

#[test]
fn crl_learns_to_reach_goals_on_a_plane() {
    let s = success_after_training(Algo::CrlCpc, Precision::F32, 1);
    assert!(s >= 0.8, "CRL (CPC) success {s}");
}

#[test]
fn visa_learns_with_bf16_products() {
    // The same run with every product's inputs rounded to bfloat16 (on AMX tiles where the CPU
    // has them, emulated elsewhere), held to the f32 run's bar: the rounding differs by machine,
    // and `boosted`'s spread over seeds (0.65–0.89, above) is what a machine's rounding draws
    // from (0.77 on an AMD EPYC without AMX).
    let s = success_after_training(Algo::Visa, Precision::Bf16, 1);
    assert!(s >= 0.6, "ViSA (bf16) success {s}");
}
