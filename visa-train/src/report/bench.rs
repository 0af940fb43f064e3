//! `visa-train bench-sim`: environment steps per second, one core and all cores.

use std::time::{Duration, Instant};

use dclaw_sim::{Env, EnvConfig, VecEnv};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Steps per second of one environment on the calling thread, random actions, for `budget`.
pub fn one_core(config: EnvConfig, budget: Duration) -> f64 {
    let mut env = Env::new(config);
    let mut rng = StdRng::seed_from_u64(0);
    let mut seed = 0;
    env.reset(seed);
    let (mut n, t) = (0u64, Instant::now());
    while t.elapsed() < budget {
        let a: [f32; 9] = core::array::from_fn(|_| rng.random_range(-1.0..=1.0));
        if env.step(&a).expect("valid action").done {
            seed += 1;
            env.reset(seed);
        }
        n += 1;
    }
    n as f64 / t.elapsed().as_secs_f64()
}

/// Steps per second of a batch stepped on `threads` threads.
pub fn all_cores(config: EnvConfig, threads: usize, budget: Duration) -> f64 {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool");
    pool.install(|| {
        let n_envs = threads * 8;
        let mut batch = VecEnv::new(config, n_envs);
        let mut next_seed = n_envs as u64;
        batch.reset_all(&(0..n_envs as u64).collect::<Vec<_>>());
        let mut rng = StdRng::seed_from_u64(1);
        let (mut n, t) = (0u64, Instant::now());
        while t.elapsed() < budget {
            let actions: Vec<[f32; 9]> = (0..n_envs)
                .map(|_| core::array::from_fn(|_| rng.random_range(-1.0..=1.0)))
                .collect();
            for (i, r) in batch.step(&actions).into_iter().enumerate() {
                if r.expect("valid action").done {
                    batch.reset(i, next_seed);
                    next_seed += 1;
                }
            }
            n += n_envs as u64;
        }
        n as f64 / t.elapsed().as_secs_f64()
    })
}

/// Steps per second of one Fetch environment on the calling thread, random actions (the
/// gripper command included), for `budget`.
pub fn fetch_one_core(task: fetch_sim::FetchTask, budget: Duration) -> f64 {
    let mut rng = StdRng::seed_from_u64(0);
    let mut env = fetch_sim::FetchEnv::new(task, &mut rng);
    let (mut n, t) = (0u64, Instant::now());
    while t.elapsed() < budget {
        let a: [f64; 4] = core::array::from_fn(|_| rng.random_range(-1.0..=1.0));
        if env.step(a).done {
            env.reset(&mut rng);
        }
        n += 1;
    }
    n as f64 / t.elapsed().as_secs_f64()
}

/// Steps per second of `threads` Fetch environments, one a thread, for `budget`.
pub fn fetch_all_cores(task: fetch_sim::FetchTask, threads: usize, budget: Duration) -> f64 {
    let t = Instant::now();
    let n: u64 = std::thread::scope(|s| {
        let runs: Vec<_> = (0..threads)
            .map(|i| {
                s.spawn(move || {
                    let mut rng = StdRng::seed_from_u64(i as u64);
                    let mut env = fetch_sim::FetchEnv::new(task, &mut rng);
                    let mut n = 0u64;
                    while t.elapsed() < budget {
                        let a: [f64; 4] = core::array::from_fn(|_| rng.random_range(-1.0..=1.0));
                        if env.step(a).done {
                            env.reset(&mut rng);
                        }
                        n += 1;
                    }
                    n
                })
            })
            .collect();
        runs.into_iter().map(|h| h.join().expect("bench thread")).sum()
    });
    n as f64 / t.elapsed().as_secs_f64()
}

/// Full learner updates (critic, actor, entropy, optimisers) per second at `batch` rows, on a
/// fixed random batch, after `warmup` untimed updates; runs for about `budget`.
pub fn updates(config: crate::learners::LearnerConfig, budget: Duration) -> Result<f64, crate::learners::UpdateError> {
    let mut rng = StdRng::seed_from_u64(3);
    let batch = crate::learners::Batch::random(config.sampling.batch, config.dims, &mut rng);
    let mut agent = crate::learners::Agent::new(config, 0);
    for _ in 0..10 {
        agent.update(&batch)?;
    }
    let (mut n, t) = (0u64, Instant::now());
    while t.elapsed() < budget {
        agent.update(&batch)?;
        n += 1;
    }
    Ok(n as f64 / t.elapsed().as_secs_f64())
}

/// Multiply-accumulates of one contrastive update per batch row, counted from the shapes
/// (see `PERF.md`): forward `F(net)` is Σ in·out; a backward with weight and input gradients is
/// `2F`; the actor's pass through ψ is a forward and an input-gradient backward.
pub fn macs_per_row(config: &crate::learners::LearnerConfig) -> f64 {
    use visa_runtime::contract::{GOAL_DIM, JOINTS, STATE_DIM};
    let f = |i: usize, hidden: &[usize], o: usize| {
        let w = crate::learners::config::widths(i, hidden, o);
        w.windows(2).map(|p| (p[0] * p[1]) as f64).sum::<f64>()
    };
    let critic = config.critic_hidden();
    let psi = f(STATE_DIM + JOINTS, critic, config.networks.repr);
    let phi = f(GOAL_DIM, critic, config.networks.repr);
    let hat = f(2 * GOAL_DIM, critic, config.networks.repr);
    let actor = f(visa_runtime::contract::ACTOR_INPUT, &config.networks.hidden, 2 * JOINTS);
    let b = config.sampling.batch as f64;
    let r = config.networks.repr as f64;
    // `conditional`: one more φ̂ forward; `factorcl`: c_ω's two MLPs forward, the fit's backward
    // (2F), the encoders' input-gradient backward (F), and L_c with its two gradient products.
    let club = 2.0
        * f(
            config.networks.repr,
            &[crate::learners::CLUB_CRITIC_HIDDEN],
            config.networks.repr,
        );
    let reading = match config.objective.safe {
        crate::learners::SafeObjective::Conditional => hat,
        crate::learners::SafeObjective::FactorCl => 4.0 * club + 5.0 * b * r,
        _ => 0.0,
    };
    match config.algo {
        crate::learners::Algo::Visa => 3.0 * (psi + phi + hat + actor) + 2.0 * psi + 6.0 * b * r + reading,
        crate::learners::Algo::CrlCpc | crate::learners::Algo::CrlNce => {
            3.0 * (psi + phi + actor) + 2.0 * psi + 3.0 * b * r
        }
        _ => f64::NAN,
    }
}
