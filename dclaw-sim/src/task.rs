//! The Turn and Screw tasks (ROBEL's definitions), plus the paper's uniform Turn setting.

use core::f64::consts::{FRAC_PI_3, PI};
use std::fmt;
use std::str::FromStr;

use rand::Rng;
use visa_runtime::contract::{wrap_angle, TaskKind};

/// ROBEL's reset pose, from the runtime's contract: the simulator starts episodes where the
/// robot does.
pub use visa_runtime::contract::RESET_POSE;

/// The tasks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Task {
    /// Valve at 0, target π.
    TurnFixed,
    /// Valve U(−π/3, π/3), target π + U(−π/3, π/3).
    TurnRandom,
    /// The paper's Turn setting: valve angle, goal and finger pose uniformly random.
    TurnUniform,
    /// Valve at 0, target from 0 advancing at +0.5 rad/s.
    ScrewFixed,
    /// Valve U(−π, π), target from the valve angle advancing at U(−0.75, 0.75) rad/s.
    ScrewRandom,
}

impl Task {
    /// Every task.
    pub const ALL: [Task; 5] = [
        Task::TurnFixed,
        Task::TurnRandom,
        Task::TurnUniform,
        Task::ScrewFixed,
        Task::ScrewRandom,
    ];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Task::TurnFixed => "dclaw-turn-fixed",
            Task::TurnRandom => "dclaw-turn-random",
            Task::TurnUniform => "dclaw-turn-uniform",
            Task::ScrewFixed => "dclaw-screw-fixed",
            Task::ScrewRandom => "dclaw-screw-random",
        }
    }

    /// Whether this is a Screw task (moving target).
    pub fn is_screw(self) -> bool {
        matches!(self, Task::ScrewFixed | Task::ScrewRandom)
    }

    /// The task family, whose rules (episode length, success threshold, Screw's speed) the
    /// runtime's contract defines for the simulator and the robot alike.
    pub fn kind(self) -> TaskKind {
        if self.is_screw() {
            TaskKind::Screw
        } else {
            TaskKind::Turn
        }
    }

    /// Control steps per episode: 40 (4 s) for Turn, 80 (8 s) for Screw.
    pub fn episode_len(self) -> usize {
        self.kind().episode_len() as usize
    }

    /// ROBEL's success threshold on the final-step angle error, rad.
    pub fn success_threshold(self) -> f64 {
        self.kind().success_threshold()
    }

    /// Draws an episode's start: finger pose, valve angle, goal angle and goal velocity.
    pub fn sample_start(self, rng: &mut impl Rng, limits: &[(f64, f64); 9]) -> Start {
        let u = |rng: &mut dyn rand::RngCore, lo: f64, hi: f64| lo + (hi - lo) * rng.random::<f64>();
        let mut s = Start {
            joints: RESET_POSE,
            valve: 0.0,
            goal: PI,
            goal_velocity: 0.0,
        };
        match self {
            Task::TurnFixed => {}
            Task::TurnRandom => {
                s.valve = u(rng, -FRAC_PI_3, FRAC_PI_3);
                s.goal = PI + u(rng, -FRAC_PI_3, FRAC_PI_3);
            }
            Task::TurnUniform => {
                s.valve = u(rng, -PI, PI);
                s.goal = u(rng, -PI, PI);
                for (q, (lo, hi)) in s.joints.iter_mut().zip(limits) {
                    *q = u(rng, *lo, *hi);
                }
            }
            Task::ScrewFixed => {
                s.goal = 0.0;
                s.goal_velocity = TaskKind::Screw.goal_speed();
            }
            Task::ScrewRandom => {
                s.valve = u(rng, -PI, PI);
                s.goal = s.valve;
                s.goal_velocity = u(rng, -0.75, 0.75);
            }
        }
        s
    }
}

impl fmt::Display for Task {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A task name that is not one of ours.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown task `{0}`; tasks: dclaw-turn-fixed, dclaw-turn-random, dclaw-turn-uniform, dclaw-screw-fixed, dclaw-screw-random")]
pub struct UnknownTask(pub String);

impl FromStr for Task {
    type Err = UnknownTask;
    fn from_str(s: &str) -> Result<Task, UnknownTask> {
        Task::ALL
            .into_iter()
            .find(|t| t.name() == s)
            .ok_or_else(|| UnknownTask(s.to_string()))
    }
}

/// How an episode starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Start {
    /// Finger joint angles.
    pub joints: [f64; 9],
    /// Valve angle.
    pub valve: f64,
    /// Goal angle at the first step.
    pub goal: f64,
    /// Goal velocity (Screw), rad/s.
    pub goal_velocity: f64,
}

/// ROBEL's dense reward (for the baselines that need one): −5|err| − ‖q − reset‖ −
/// ‖v where |v| ≥ 0.5‖ + 10·[|err| < 0.25] + 50·[|err| < 0.10].
pub fn dense_reward(err: f64, joints: &[f64; 9], velocities: &[f64; 9]) -> f64 {
    let pose: f64 = joints
        .iter()
        .zip(RESET_POSE)
        .map(|(q, r)| (q - r).powi(2))
        .sum::<f64>()
        .sqrt();
    let fast: f64 = velocities
        .iter()
        .filter(|v| v.abs() >= 0.5)
        .map(|v| v * v)
        .sum::<f64>()
        .sqrt();
    let e = err.abs();
    -5.0 * e - pose - fast + if e < 0.25 { 10.0 } else { 0.0 } + if e < 0.10 { 50.0 } else { 0.0 }
}

/// The paper's success test: the final state within 0.35 of the goal on the unit circle.
pub fn unit_circle_success(valve: f64, goal: f64) -> bool {
    let (dc, ds) = (valve.cos() - goal.cos(), valve.sin() - goal.sin());
    (dc * dc + ds * ds).sqrt() < 0.35
}

/// ROBEL's success test: |wrap(goal − valve)| below the task's threshold.
pub fn robel_success(task: Task, valve: f64, goal: f64) -> bool {
    wrap_angle(goal - valve).abs() < task.success_threshold()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn names_round_trip_and_lengths() {
        for t in Task::ALL {
            assert_eq!(t.name().parse::<Task>().unwrap(), t);
        }
        assert!("dclaw-spin"
            .parse::<Task>()
            .unwrap_err()
            .to_string()
            .contains("unknown task"));
        assert_eq!(Task::TurnFixed.episode_len(), 40);
        assert_eq!(Task::ScrewRandom.episode_len(), 80);
    }

    #[test]
    fn start_distributions() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let limits = [(-0.48, 0.48), (-FRAC_PI_3, FRAC_PI_3), (-1.57, 1.57)]
            .repeat(3)
            .try_into()
            .unwrap();
        for _ in 0..200 {
            let s = Task::TurnRandom.sample_start(&mut rng, &limits);
            assert!(s.valve.abs() <= FRAC_PI_3 && (s.goal - PI).abs() <= FRAC_PI_3);
            let s = Task::ScrewRandom.sample_start(&mut rng, &limits);
            assert_eq!(s.goal, s.valve);
            assert!(s.goal_velocity.abs() <= 0.75);
            let s = Task::TurnUniform.sample_start(&mut rng, &limits);
            assert!(s.joints.iter().zip(&limits).all(|(q, (lo, hi))| q >= lo && q <= hi));
        }
        let s = Task::ScrewFixed.sample_start(&mut rng, &limits);
        assert_eq!((s.valve, s.goal, s.goal_velocity), (0.0, 0.0, 0.5));
    }

    #[test]
    fn success_and_reward() {
        assert!(robel_success(Task::TurnFixed, PI - 0.05, PI));
        assert!(robel_success(Task::TurnFixed, -PI + 0.05, PI), "wraps");
        assert!(!robel_success(Task::TurnFixed, PI - 0.15, PI));
        assert!(robel_success(Task::ScrewFixed, 0.15, 0.0));
        assert!(unit_circle_success(0.3, 0.0) && !unit_circle_success(0.4, 0.0));
        let r = dense_reward(0.05, &RESET_POSE, &[0.0; 9]);
        assert!((r - (-0.25 + 60.0)).abs() < 1e-12);
    }
}
