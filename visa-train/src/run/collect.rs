//! Collection: one episode in each of several simulated environments, stepped together, with
//! the policy's actions (or uniform ones in the warm-up).

use anyhow::{Context, Result};
use dclaw_sim::{EnvConfig, VecEnv};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use visa_runtime::contract::{actor_input, ACTOR_INPUT, GOAL_DIM, JOINTS};

use super::eval::EpisodeOutcome;
use crate::losses;
use crate::nn::{Mlp, Tape};
use crate::replay::Episode;

fn angle(g: &[f32; GOAL_DIM]) -> f64 {
    f64::from(g[1]).atan2(f64::from(g[0]))
}

/// How actions are chosen while collecting.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Acting<'a> {
    /// Uniform actions (the warm-up).
    Random,
    /// Sampled actions, tanh(μ + σε).
    Stochastic {
        /// The policy.
        actor: &'a Mlp,
    },
    /// The mean action, tanh(μ).
    Deterministic {
        /// The policy.
        actor: &'a Mlp,
    },
    /// The mean action of an exported model, through the runtime's own inference: the file
    /// that is deployed, evaluated as the robot runs it.
    Exported {
        /// The loaded model.
        policy: &'a visa_runtime::model::Policy<'a>,
    },
}

/// Runs one episode in each environment with `seeds`, in parallel; returns the episodes and
/// how each ended.
pub(crate) fn run_episodes(
    env: EnvConfig,
    seeds: &[u64],
    acting: Acting<'_>,
    rng: &mut ChaCha8Rng,
) -> Result<(Vec<Episode>, Vec<EpisodeOutcome>)> {
    let n = seeds.len();
    let mut envs = VecEnv::new(env, n);
    let obs = envs.reset_all(seeds);
    let mut episodes: Vec<Episode> = obs
        .iter()
        .map(|o| Episode {
            states: vec![o.state],
            achieved: vec![o.achieved_goal],
            actions: Vec::new(),
        })
        .collect();
    // The policy sees the environment's current target, as the controller feeds it on the
    // robot: constant on Turn, advancing every step on Screw.
    let mut goals: Vec<[f32; GOAL_DIM]> = obs.iter().map(|o| o.desired_goal).collect();
    let mut done = vec![false; n];
    let mut outcomes: Vec<EpisodeOutcome> = seeds
        .iter()
        .zip(&obs)
        .map(|(&seed, o)| EpisodeOutcome {
            seed,
            start: angle(&o.achieved_goal),
            goal_start: angle(&o.desired_goal),
            goal_final: angle(&o.desired_goal),
            final_error: 0.0,
            final_angle: angle(&o.achieved_goal),
            success: false,
            success_unit_circle: false,
            diverged: false,
        })
        .collect();
    let mut tape = Tape::default();
    let mut x = Vec::new();
    while !done.iter().all(|d| *d) {
        let actions: Vec<[f32; JOINTS]> = match acting {
            Acting::Random => (0..n)
                .map(|_| core::array::from_fn(|_| rng.random_range(-1.0..=1.0)))
                .collect(),
            Acting::Exported { policy } => {
                let mut scratch = visa_runtime::model::Scratch::default();
                episodes
                    .iter()
                    .zip(&goals)
                    .map(|(e, g)| {
                        let state = e.states.last().expect("reset state");
                        policy.act(state, g, &mut scratch, visa_runtime::model::Sampling::Deterministic)
                    })
                    .collect()
            }
            Acting::Stochastic { actor } | Acting::Deterministic { actor } => {
                x.resize(n * ACTOR_INPUT, 0.0);
                for (i, e) in episodes.iter().enumerate() {
                    let state = e.states.last().expect("reset state");
                    actor_input(state, &goals[i], &mut x[i * ACTOR_INPUT..(i + 1) * ACTOR_INPUT]);
                }
                let out = actor.forward(&x, n, &mut tape);
                let sample = matches!(acting, Acting::Stochastic { .. });
                (0..n)
                    .map(|i| {
                        let o = &out[i * 2 * JOINTS..(i + 1) * 2 * JOINTS];
                        core::array::from_fn(|k| {
                            if !sample {
                                o[k].tanh()
                            } else {
                                let eps = normal(rng);
                                losses::tanh_gaussian(o[k], o[JOINTS + k], eps).action
                            }
                        })
                    })
                    .collect()
            }
        };
        let results = envs.step(&actions);
        for (i, r) in results.into_iter().enumerate() {
            if done[i] {
                continue;
            }
            let r = r.context("environment step")?;
            let e = &mut episodes[i];
            e.actions.push(actions[i]);
            e.states.push(r.observation.state);
            e.achieved.push(r.observation.achieved_goal);
            goals[i] = r.observation.desired_goal;
            if r.done {
                done[i] = true;
                let o = &mut outcomes[i];
                o.goal_final = angle(&r.observation.desired_goal);
                o.final_angle = angle(&r.observation.achieved_goal);
                o.diverged = r.diverged;
                o.success = r.success && !r.diverged;
                o.success_unit_circle = r.success_unit_circle && !r.diverged;
                o.final_error = if r.diverged {
                    std::f64::consts::PI
                } else {
                    r.angle_error
                };
            }
        }
        // A finished environment (a diverged one ends early) refuses further steps; its
        // results are skipped above.
    }
    Ok((episodes, outcomes))
}

fn normal(rng: &mut ChaCha8Rng) -> f32 {
    rng.sample(StandardNormal)
}

#[cfg(test)]
mod tests {
    use super::*;
    use dclaw_sim::{Env, Task};
    use rand::SeedableRng;

    /// On Screw the target moves every step; the collected actions must be the policy's
    /// response to the target the environment shows at that step (what the controller feeds on
    /// the robot), not to the one it showed at reset.
    #[test]
    fn the_policy_sees_the_moving_screw_target() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let actor = Mlp::new(&[ACTOR_INPUT, 16, 2 * JOINTS], &mut rng);
        let config = EnvConfig::new(Task::ScrewRandom);
        let seeds = [11, 12];
        let (episodes, _) = run_episodes(config, &seeds, Acting::Deterministic { actor: &actor }, &mut rng).unwrap();

        let mut tape = Tape::default();
        let mut moved = false;
        for (episode, &seed) in episodes.iter().zip(&seeds) {
            let mut env = Env::new(config);
            let first = env.reset(seed);
            let mut obs = first;
            for (t, recorded) in episode.actions.iter().enumerate() {
                moved |= obs.desired_goal != first.desired_goal;
                let x: Vec<f32> = obs.state.iter().chain(&obs.desired_goal).copied().collect();
                let out = actor.forward(&x, 1, &mut tape);
                let expected: Vec<f32> = out[..JOINTS].iter().map(|v| v.tanh()).collect();
                assert_eq!(recorded.as_slice(), expected.as_slice(), "episode {seed}, step {t}");
                obs = env.step(recorded).unwrap().observation;
            }
        }
        assert!(moved, "the Screw target should advance during the episode");
    }
}
