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
