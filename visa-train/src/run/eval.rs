//! Evaluation: the deterministic policy on episodes whose seeds training never uses, overall
//! and by how far the goal starts from the valve.

use anyhow::Result;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::collect::{run_episodes, Acting};
use crate::env::Sim;
use crate::learners::Agent;

/// One evaluation: the deterministic policy on fresh episodes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    /// ROBEL's final-step success rate.
    pub success: f64,
    /// The paper's unit-circle (< 0.35) success rate.
    pub success_unit_circle: f64,
    /// Mean final |angle error|, rad.
    pub final_error: f64,
    /// Episodes evaluated.
    pub episodes: usize,
}

/// How one evaluated episode ended, for looking at where a policy fails (`eval --episodes-csv`).
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeOutcome {
    /// Seed of the episode's reset.
    pub seed: u64,
    /// goal(s_0), the achieved goal at reset: the valve's (cos θ, sin θ), or the block's
    /// position (m).
    pub achieved_start: Vec<f32>,
    /// The goal at reset.
    pub goal_start: Vec<f32>,
    /// The goal at the final step (Screw's target moves).
    pub goal_final: Vec<f32>,
    /// The achieved goal at the final step: with the goal, whether a miss stopped short or
    /// overshot.
    pub achieved_final: Vec<f32>,
    /// How far the goal started from the achieved goal, in the task's units (rad wrapped to
    /// [0, π] for the claw, m for Fetch).
    pub goal_distance: f64,
    /// Its goal-distance bin.
    pub distance_bin: DistanceBin,
    /// Final distance to the goal: |angle error| (rad; π for an episode the simulator gave up
    /// on), or |block − goal| (m).
    pub final_error: f64,
    /// The task's success at the final step (ROBEL's for the claw).
    pub success: bool,
    /// The paper's unit-circle success (the claw; Fetch's is its success).
    pub success_unit_circle: bool,
    /// The simulator diverged and ended the episode early.
    pub diverged: bool,
}

/// How far an episode's goal starts from what it has achieved, in thirds: of π for the
/// claw (|goal − initial valve angle|, wrapped), of 0.3 m for Fetch (the block's distance
/// from the goal, [`crate::env::Sim::distance_edges`]). The paper's claim is about the
/// hard-to-visit goals, and the far ones are the rarely visited.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DistanceBin {
    /// Below the first edge.
    Near,
    /// Between the edges.
    Middle,
    /// From the second edge on.
    Far,
}

impl DistanceBin {
    /// The bins, nearest first.
    pub const ALL: [DistanceBin; 3] = [DistanceBin::Near, DistanceBin::Middle, DistanceBin::Far];

    /// The bin of a goal distance, given where the bins split.
    pub fn of(distance: f64, [near, far]: [f64; 2]) -> DistanceBin {
        if distance < near {
            DistanceBin::Near
        } else if distance < far {
            DistanceBin::Middle
        } else {
            DistanceBin::Far
        }
    }

    /// Its name in printouts, JSON and CSV.
    pub fn name(self) -> &'static str {
        match self {
            DistanceBin::Near => "near",
            DistanceBin::Middle => "middle",
            DistanceBin::Far => "far",
        }
    }
}

/// The angle (rad) of a claw goal (cos θ, sin θ).
pub fn claw_angle(g: &[f32]) -> f64 {
    f64::from(g[1]).atan2(f64::from(g[0]))
}

impl Evaluation {
    /// [`Evaluation::of`] for the episodes of each goal-distance bin, nearest first (a bin
    /// with no episodes has `episodes` 0 and zero rates).
    pub fn by_distance(outcomes: &[EpisodeOutcome]) -> [(DistanceBin, Evaluation); 3] {
        DistanceBin::ALL.map(|bin| {
            let of_bin: Vec<EpisodeOutcome> = outcomes.iter().filter(|o| o.distance_bin == bin).cloned().collect();
            (bin, Evaluation::of(&of_bin))
        })
    }

    /// Success rates and mean final error over `outcomes`.
    pub fn of(outcomes: &[EpisodeOutcome]) -> Evaluation {
        if outcomes.is_empty() {
            return Evaluation::default();
        }
        let n = outcomes.len().max(1) as f64;
        Evaluation {
            success: outcomes.iter().filter(|o| o.success).count() as f64 / n,
            success_unit_circle: outcomes.iter().filter(|o| o.success_unit_circle).count() as f64 / n,
            final_error: outcomes.iter().map(|o| o.final_error).sum::<f64>() / n,
            episodes: outcomes.len(),
        }
    }
}

/// Seeds of evaluation episodes: disjoint from the training seeds.
pub(crate) fn eval_seeds(seed: u64, n: usize) -> Vec<u64> {
    (0..n as u64)
        .map(|i| (seed << 32) ^ (0xE0A1_0000_0000_0000 | i))
        .collect()
}

/// Evaluates `agent`'s deterministic policy for `episodes` episodes of `env`.
pub fn evaluate(agent: &Agent, env: Sim, episodes: usize, seed: u64) -> Result<Evaluation> {
    Ok(Evaluation::of(&evaluate_episodes(agent, env, episodes, seed)?))
}

/// [`evaluate`], episode by episode.
pub fn evaluate_episodes(agent: &Agent, env: Sim, episodes: usize, seed: u64) -> Result<Vec<EpisodeOutcome>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (_, outcomes) = run_episodes(
        env,
        &eval_seeds(seed, episodes),
        Acting::Deterministic { actor: &agent.actor },
        &mut rng,
    )?;
    Ok(outcomes)
}

/// A policy-free baseline on the evaluation episodes of [`evaluate_episodes`] (the same
/// seeds): uniform random actions, or zero actions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Baseline {
    /// Uniform actions in [−1, 1].
    Random,
    /// All-zero actions.
    Zero,
}

/// [`evaluate_episodes`] with `baseline`'s actions instead of a policy.
pub fn evaluate_baseline(baseline: Baseline, env: Sim, episodes: usize, seed: u64) -> Result<Vec<EpisodeOutcome>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let acting = match baseline {
        Baseline::Random => Acting::Random,
        Baseline::Zero => Acting::Zero,
    };
    let (_, outcomes) = run_episodes(env, &eval_seeds(seed, episodes), acting, &mut rng)?;
    Ok(outcomes)
}

/// [`evaluate_episodes`] for an exported model (`policy.visa`), acting through the runtime's
/// inference: the same episodes (seeds) as a checkpoint's evaluation.
pub fn evaluate_model(
    policy: &visa_runtime::model::Policy<'_>,
    env: dclaw_sim::EnvConfig,
    episodes: usize,
    seed: u64,
) -> Result<Vec<EpisodeOutcome>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (_, outcomes) = run_episodes(
        Sim::Claw(env),
        &eval_seeds(seed, episodes),
        Acting::Exported { policy },
        &mut rng,
    )?;
    Ok(outcomes)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The claw's bins are thirds of a half turn of the wrapped angle; Fetch's thirds of
    /// 0.3 m; the per-bin evaluation counts each episode in its own bin.
    #[test]
    fn goal_distances_fall_in_thirds() {
        use dclaw_sim::{EnvConfig, Task};
        use std::f64::consts::PI;
        let claw = Sim::Claw(EnvConfig::new(Task::TurnUniform));
        let cs = |a: f64| vec![a.cos() as f32, a.sin() as f32];
        let at = |start: f64, goal: f64| {
            let d = claw.goal_distance(&cs(start), &cs(goal));
            EpisodeOutcome {
                seed: 0,
                achieved_start: cs(start),
                goal_start: cs(goal),
                goal_final: cs(goal),
                achieved_final: cs(goal),
                goal_distance: d,
                distance_bin: DistanceBin::of(d, claw.distance_edges()),
                final_error: 0.0,
                success: true,
                success_unit_circle: true,
                diverged: false,
            }
        };
        assert_eq!(at(0.0, 0.5).distance_bin, DistanceBin::Near);
        assert_eq!(at(0.0, PI / 3.0 + 1e-6).distance_bin, DistanceBin::Middle);
        assert_eq!(at(0.0, 2.0 * PI / 3.0 + 1e-6).distance_bin, DistanceBin::Far);
        // Wrapped: 3 rad on from −3 rad is 0.28 rad away, not 6.
        assert_eq!(at(-3.0, 3.0).distance_bin, DistanceBin::Near);
        assert!((at(-3.0, 3.0).goal_distance - (2.0 * PI - 6.0)).abs() < 1e-6);
        let outcomes = [
            at(0.0, 0.1),
            at(0.0, 3.0),
            at(0.0, -3.0),
            EpisodeOutcome {
                success: false,
                ..at(0.0, 2.5)
            },
        ];
        let bins = Evaluation::by_distance(&outcomes);
        assert_eq!(
            bins.map(|(b, e)| (b, e.episodes)),
            [(DistanceBin::Near, 1), (DistanceBin::Middle, 0), (DistanceBin::Far, 3)]
        );
        assert!((bins[2].1.success - 2.0 / 3.0).abs() < 1e-12);
        let fetch = Sim::Fetch(fetch_sim::FetchTask::Push);
        let d = fetch.goal_distance(&[1.3, 0.7, 0.42], &[1.3, 0.85, 0.42]);
        assert!((d - 0.15).abs() < 1e-6);
        assert_eq!(DistanceBin::of(d, fetch.distance_edges()), DistanceBin::Middle);
    }
}
