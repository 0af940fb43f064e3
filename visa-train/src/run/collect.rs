//! Collection: one episode in each of several simulated environments, stepped together, with
//! the policy's actions (or uniform ones in the warm-up).

use anyhow::{Context, Result};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::eval::{DistanceBin, EpisodeOutcome};
use crate::env::Sim;
use crate::losses;
use crate::nn::{Mlp, Tape};
use crate::replay::Episode;

/// How actions are chosen while collecting.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Acting<'a> {
    /// Uniform actions (the warm-up, and `eval --baseline random`).
    Random,
    /// All-zero actions (`eval --baseline zero`): what a task's success is when nothing moves.
    Zero,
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

/// Runs one episode in each environment of `sim` with `seeds`; returns the episodes and how
/// each ended.
pub(crate) fn run_episodes(
    sim: Sim,
    seeds: &[u64],
    acting: Acting<'_>,
    rng: &mut ChaCha8Rng,
) -> Result<(Vec<Episode>, Vec<EpisodeOutcome>)> {
    let n = seeds.len();
    let dims = sim.dims();
    if let Acting::Exported { .. } = acting {
        anyhow::ensure!(matches!(sim, Sim::Claw(_)), "an exported model runs on the claw only");
    }
    let mut envs = sim.envs(n);
    let obs = envs.reset_all(seeds);
    let mut episodes: Vec<Episode> = obs
        .iter()
        .map(|o| Episode::start(dims, &o.state, &o.achieved))
        .collect();
    // The policy sees the environment's current target, as the controller feeds it on the
    // robot: constant on Turn, advancing every step on Screw.
    let mut goals: Vec<Vec<f32>> = obs.iter().map(|o| o.desired.clone()).collect();
    let mut done = vec![false; n];
    let mut outcomes: Vec<EpisodeOutcome> = seeds
        .iter()
        .zip(&obs)
        .map(|(&seed, o)| {
            let goal_distance = sim.goal_distance(&o.desired, &o.achieved);
            EpisodeOutcome {
                seed,
                achieved_start: o.achieved.clone(),
                goal_start: o.desired.clone(),
                goal_final: o.desired.clone(),
                achieved_final: o.achieved.clone(),
                goal_distance,
                distance_bin: DistanceBin::of(goal_distance, sim.distance_edges()),
                final_error: goal_distance,
                success: false,
                success_unit_circle: false,
                diverged: false,
            }
        })
        .collect();
    let mut tape = Tape::default();
    let mut x = Vec::new();
    let (a, w) = (dims.action, dims.actor_input());
    while !done.iter().all(|d| *d) {
        let actions: Vec<Vec<f32>> = match acting {
            Acting::Random => (0..n)
                .map(|_| (0..a).map(|_| rng.random_range(-1.0..=1.0)).collect())
                .collect(),
            Acting::Zero => vec![vec![0.0; a]; n],
            Acting::Exported { policy } => {
                let mut scratch = visa_runtime::model::Scratch::default();
                episodes
                    .iter()
                    .zip(&goals)
                    .map(|(e, g)| {
                        use visa_runtime::contract::{GOAL_DIM, STATE_DIM};
                        let state: &[f32; STATE_DIM] = e.last_state().try_into().expect("a claw state");
                        let goal: &[f32; GOAL_DIM] = g.as_slice().try_into().expect("a claw goal");
                        policy
                            .act(state, goal, &mut scratch, visa_runtime::model::Sampling::Deterministic)
                            .to_vec()
                    })
                    .collect()
            }
            Acting::Stochastic { actor } | Acting::Deterministic { actor } => {
                x.resize(n * w, 0.0);
                for (i, e) in episodes.iter().enumerate() {
                    dims.actor_input_row(e.last_state(), &goals[i], &mut x[i * w..(i + 1) * w]);
                }
                let out = actor.forward(&x, n, &mut tape);
                let sample = matches!(acting, Acting::Stochastic { .. });
                (0..n)
                    .map(|i| {
                        let o = &out[i * 2 * a..(i + 1) * 2 * a];
                        (0..a)
                            .map(|k| {
                                if !sample {
                                    o[k].tanh()
                                } else {
                                    let eps = normal(rng);
                                    losses::tanh_gaussian(o[k], o[a + k], eps).action
                                }
                            })
                            .collect()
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
            e.step(&actions[i], &r.observed.state, &r.observed.achieved);
            goals[i] = r.observed.desired.clone();
            if r.done {
                done[i] = true;
                let o = &mut outcomes[i];
                o.goal_final = r.observed.desired;
                o.achieved_final = r.observed.achieved;
                o.diverged = r.diverged;
                o.success = r.success;
                o.success_unit_circle = r.success_unit_circle;
                o.final_error = r.error;
            }
        }
        // A finished environment (a diverged claw ends early) refuses further steps, or
        // steps on; its results are skipped above.
    }
    Ok((episodes, outcomes))
}

fn normal(rng: &mut ChaCha8Rng) -> f32 {
    rng.sample(StandardNormal)
}

#[cfg(test)]
mod tests {
    use super::*;
    use dclaw_sim::{Env, EnvConfig, Task};
    use rand::SeedableRng;
    use visa_runtime::contract::{ACTOR_INPUT, JOINTS};

    /// On Screw the target moves every step; the collected actions must be the policy's
    /// response to the target the environment shows at that step (what the controller feeds on
    /// the robot), not to the one it showed at reset.
    #[test]
    fn the_policy_sees_the_moving_screw_target() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let actor = Mlp::new(&[ACTOR_INPUT, 16, 2 * JOINTS], &mut rng);
        let config = EnvConfig::new(Task::ScrewRandom);
        let seeds = [11, 12];
        let (episodes, _) = run_episodes(
            Sim::Claw(config),
            &seeds,
            Acting::Deterministic { actor: &actor },
            &mut rng,
        )
        .unwrap();

        let mut tape = Tape::default();
        let mut moved = false;
        for (episode, &seed) in episodes.iter().zip(&seeds) {
            let mut env = Env::new(config);
            let first = env.reset(seed);
            let mut obs = first;
            for (t, recorded) in episode.actions().enumerate() {
                moved |= obs.desired_goal != first.desired_goal;
                let x: Vec<f32> = obs.state.iter().chain(&obs.desired_goal).copied().collect();
                let out = actor.forward(&x, 1, &mut tape);
                let expected: Vec<f32> = out[..JOINTS].iter().map(|v| v.tanh()).collect();
                assert_eq!(recorded, expected.as_slice(), "episode {seed}, step {t}");
                obs = env.step(recorded).unwrap().observation;
            }
        }
        assert!(moved, "the Screw target should advance during the episode");
    }
}
