//! Evaluation: the deterministic policy on episodes whose seeds training never uses, overall
//! and by how far the goal starts from the valve.

use anyhow::Result;
use dclaw_sim::EnvConfig;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::collect::{run_episodes, Acting};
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
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeOutcome {
    /// Seed of the episode's reset.
    pub seed: u64,
    /// Valve angle at reset, rad.
    pub start: f64,
    /// Target at reset, rad.
    pub goal_start: f64,
    /// Target at the final step (Screw's target moves), rad.
    pub goal_final: f64,
    /// Final |angle error|, rad; π for an episode the simulator gave up on.
    pub final_error: f64,
    /// Valve angle at the final step, rad in (−π, π]: with the target, whether a miss
    /// stopped short or overshot.
    pub final_angle: f64,
    /// ROBEL's final-step success.
    pub success: bool,
    /// The paper's unit-circle success.
    pub success_unit_circle: bool,
    /// The simulator diverged and ended the episode early.
    pub diverged: bool,
}

/// How far an episode's goal starts from the valve, |goal − initial angle| wrapped to
/// [0, π], in thirds of π: the paper's claim is about the hard-to-visit goals, and on Turn the
/// far ones are the rarely visited.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DistanceBin {
    /// [0, π/3).
    Near,
    /// [π/3, 2π/3).
    Middle,
    /// [2π/3, π].
    Far,
}

impl DistanceBin {
    /// The bins, nearest first.
    pub const ALL: [DistanceBin; 3] = [DistanceBin::Near, DistanceBin::Middle, DistanceBin::Far];

    /// The bin of a goal distance in [0, π] (rad).
    pub fn of(distance: f64) -> DistanceBin {
        let third = std::f64::consts::PI / 3.0;
        if distance < third {
            DistanceBin::Near
        } else if distance < 2.0 * third {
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

impl EpisodeOutcome {
    /// |goal at reset − valve at reset|, wrapped to [0, π], rad.
    pub fn goal_distance(&self) -> f64 {
        visa_runtime::contract::wrap_angle(self.goal_start - self.start).abs()
    }

    /// The goal-distance bin of the episode.
    pub fn distance_bin(&self) -> DistanceBin {
        DistanceBin::of(self.goal_distance())
    }
}

impl Evaluation {
    /// [`Evaluation::of`] for the episodes of each goal-distance bin, nearest first (a bin
    /// with no episodes has `episodes` 0 and zero rates).
    pub fn by_distance(outcomes: &[EpisodeOutcome]) -> [(DistanceBin, Evaluation); 3] {
        DistanceBin::ALL.map(|bin| {
            let of_bin: Vec<EpisodeOutcome> = outcomes.iter().filter(|o| o.distance_bin() == bin).copied().collect();
            (bin, Evaluation::of(&of_bin))
        })
    }

    /// Success rates and mean final error over `outcomes`.
    pub fn of(outcomes: &[EpisodeOutcome]) -> Evaluation {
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
pub fn evaluate(agent: &Agent, env: EnvConfig, episodes: usize, seed: u64) -> Result<Evaluation> {
    Ok(Evaluation::of(&evaluate_episodes(agent, env, episodes, seed)?))
}

/// [`evaluate`], episode by episode.
pub fn evaluate_episodes(agent: &Agent, env: EnvConfig, episodes: usize, seed: u64) -> Result<Vec<EpisodeOutcome>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (_, outcomes) = run_episodes(
        env,
        &eval_seeds(seed, episodes),
        Acting::Deterministic { actor: &agent.actor },
        &mut rng,
    )?;
    Ok(outcomes)
}

/// [`evaluate_episodes`] for an exported model (`policy.visa`), acting through the runtime's
/// inference: the same episodes (seeds) as a checkpoint's evaluation.
pub fn evaluate_model(
    policy: &visa_runtime::model::Policy<'_>,
    env: EnvConfig,
    episodes: usize,
    seed: u64,
) -> Result<Vec<EpisodeOutcome>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (_, outcomes) = run_episodes(env, &eval_seeds(seed, episodes), Acting::Exported { policy }, &mut rng)?;
    Ok(outcomes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn goal_distances_fall_in_thirds_of_a_half_turn() {
        use std::f64::consts::PI;
        let at = |start: f64, goal: f64| EpisodeOutcome {
            seed: 0,
            start,
            goal_start: goal,
            goal_final: goal,
            final_error: 0.0,
            final_angle: goal,
            success: true,
            success_unit_circle: true,
            diverged: false,
        };
        assert_eq!(at(0.0, 0.5).distance_bin(), DistanceBin::Near);
        assert_eq!(at(0.0, PI / 3.0 + 1e-9).distance_bin(), DistanceBin::Middle);
        assert_eq!(at(0.0, 2.0 * PI / 3.0 + 1e-9).distance_bin(), DistanceBin::Far);
        // Wrapped: 3 rad on from −3 rad is 0.28 rad away, not 6.
        assert_eq!(at(-3.0, 3.0).distance_bin(), DistanceBin::Near);
        assert!((at(-3.0, 3.0).goal_distance() - (2.0 * PI - 6.0)).abs() < 1e-12);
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
    }
}
