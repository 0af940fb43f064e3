//! The environments the trainer collects in and evaluates on, behind one face: the claw's
//! simulator (`dclaw_sim`) and the Fetch scenes (`fetch_sim`). A learner is sized by
//! [`Dims`] alone; [`Sim`] names the environment of a run and steps a batch of its episodes.
//!
//! The claw's shapes and actor input are the runtime's contract (`visa_runtime::contract`),
//! which the robot runs; Fetch has no robot here, so its input is gymnasium-robotics'
//! observation followed by the goal, the same concatenation.

use dclaw_sim::{EnvConfig, VecEnv};
use fetch_sim::FetchTask;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use visa_runtime::contract::{GOAL_DIM, JOINTS, STATE_DIM, VALVE_IN_STATE};

/// The widths of a task family's state, goal and action, which every network, minibatch and
/// replay row is sized by; stored in the learner's settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Dims {
    /// State (the goal-free observation) width.
    pub state: usize,
    /// Goal width.
    pub goal: usize,
    /// Action width.
    pub action: usize,
    /// Column of the state's (cos θ, sin θ) whose angle the goal also is, as (cos, sin) in its
    /// first two columns: the claw's valve. The critic's angle harmonics and the claw's turn
    /// symmetry need it; `None` where the goal is not an angle.
    pub angle_in_state: Option<usize>,
}

impl Default for Dims {
    /// The claw's, which every checkpoint from before the trainer took other tasks holds.
    fn default() -> Dims {
        Dims::CLAW
    }
}

impl Dims {
    /// The D'Claw's contract: 20-d state, the valve's (cos, sin) goal, nine joint actions.
    pub const CLAW: Dims = Dims {
        state: STATE_DIM,
        goal: GOAL_DIM,
        action: JOINTS,
        angle_in_state: Some(VALVE_IN_STATE),
    };

    /// gymnasium-robotics' Fetch: 25-d observation, the block's position as the goal, Δxyz and
    /// the gripper command.
    pub const FETCH: Dims = Dims {
        state: fetch_sim::task::OBS_DIM,
        goal: fetch_sim::task::GOAL_DIM,
        action: fetch_sim::task::ACTION_DIM,
        angle_in_state: None,
    };

    /// The actor's input width: state then goal.
    pub fn actor_input(&self) -> usize {
        self.state + self.goal
    }

    /// Writes one actor input row `[s, g]` (for the claw, exactly the runtime's
    /// `contract::actor_input`, which a test pins).
    pub fn actor_input_row(&self, state: &[f32], goal: &[f32], out: &mut [f32]) {
        out[..self.state].copy_from_slice(&state[..self.state]);
        out[self.state..self.state + self.goal].copy_from_slice(&goal[..self.goal]);
    }

    /// [`Dims::actor_input_row`] for `rows` rows of states and goals, one after another.
    pub fn actor_input_rows(&self, states: &[f32], goals: &[f32], rows: usize, out: &mut [f32]) {
        let (s, g, w) = (self.state, self.goal, self.actor_input());
        for r in 0..rows {
            self.actor_input_row(
                &states[r * s..(r + 1) * s],
                &goals[r * g..(r + 1) * g],
                &mut out[r * w..(r + 1) * w],
            );
        }
    }
}

/// A task by name: the claw's or a Fetch task.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AnyTask {
    /// A D'Claw task.
    Claw(dclaw_sim::Task),
    /// A Fetch task.
    Fetch(FetchTask),
}

impl From<dclaw_sim::Task> for AnyTask {
    fn from(t: dclaw_sim::Task) -> AnyTask {
        AnyTask::Claw(t)
    }
}

impl From<FetchTask> for AnyTask {
    fn from(t: FetchTask) -> AnyTask {
        AnyTask::Fetch(t)
    }
}

impl AnyTask {
    /// Its `--task` name.
    pub fn name(self) -> &'static str {
        match self {
            AnyTask::Claw(t) => t.name(),
            AnyTask::Fetch(t) => t.name(),
        }
    }

    /// The shapes of its spaces.
    pub fn dims(self) -> Dims {
        match self {
            AnyTask::Claw(_) => Dims::CLAW,
            AnyTask::Fetch(_) => Dims::FETCH,
        }
    }

    /// Steps per episode.
    pub fn episode_len(self) -> usize {
        match self {
            AnyTask::Claw(t) => t.episode_len(),
            AnyTask::Fetch(_) => fetch_sim::task::HORIZON,
        }
    }
}

/// A `--task` that is neither a claw task nor a Fetch task.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}; or a Fetch task: fetch-push, fetch-push-hard, fetch-pick-place, fetch-pick-place-hard")]
pub struct UnknownAnyTask(String);

impl std::str::FromStr for AnyTask {
    type Err = UnknownAnyTask;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if let Ok(t) = s.parse::<FetchTask>() {
            return Ok(AnyTask::Fetch(t));
        }
        s.parse::<dclaw_sim::Task>()
            .map(AnyTask::Claw)
            .map_err(|e| UnknownAnyTask(e.to_string()))
    }
}

impl std::fmt::Display for AnyTask {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The environment of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
#[allow(
    clippy::large_enum_variant,
    reason = "a run's description, copied a few times per run, never in a loop; boxing would lose Copy"
)]
pub enum Sim {
    /// The claw's simulator, as set up by the run (plant, gaps, random dynamics).
    Claw(EnvConfig),
    /// A Fetch task in `fetch_sim`'s plant.
    Fetch(FetchTask),
}

/// The first observation of an episode, or the one after a step.
#[derive(Debug, Clone, PartialEq)]
pub struct Observed {
    /// The state, `Dims::state` wide.
    pub state: Vec<f32>,
    /// goal(s), `Dims::goal` wide.
    pub achieved: Vec<f32>,
    /// The goal the policy is asked for now (Screw's moves every step).
    pub desired: Vec<f32>,
}

/// What one step led to.
#[derive(Debug, Clone, PartialEq)]
pub struct Stepped {
    /// The observation after it.
    pub observed: Observed,
    /// The episode is over.
    pub done: bool,
    /// At the end: the task's success (ROBEL's for the claw; at the goal with no Hard rule
    /// broken for Fetch).
    pub success: bool,
    /// The paper's unit-circle success (claw); the same as `success` for Fetch.
    pub success_unit_circle: bool,
    /// The simulator gave up on the episode (claw).
    pub diverged: bool,
    /// Distance to the goal now: |angle error| (rad) for the claw, |block − goal| (m) for
    /// Fetch.
    pub error: f64,
}

/// A batch of episodes of one [`Sim`], stepped together.
pub enum Envs {
    /// The claw's, stepped in parallel.
    Claw(VecEnv),
    /// Fetch's, stepped one after another (a step costs microseconds).
    Fetch(Vec<fetch_sim::FetchEnv>),
}

impl Sim {
    /// The shapes of its spaces.
    pub fn dims(&self) -> Dims {
        match self {
            Sim::Claw(_) => Dims::CLAW,
            Sim::Fetch(_) => Dims::FETCH,
        }
    }

    /// Steps per episode.
    pub fn horizon(&self) -> usize {
        match self {
            Sim::Claw(c) => c.horizon,
            Sim::Fetch(_) => fetch_sim::task::HORIZON,
        }
    }

    /// The task's name.
    pub fn task_name(&self) -> &'static str {
        match self {
            Sim::Claw(c) => c.task.name(),
            Sim::Fetch(t) => t.name(),
        }
    }

    /// Where the goal-distance bins split (near | middle | far), in the units of
    /// [`Stepped::error`]: thirds of π for the claw's angles; for Fetch, thirds of the
    /// farthest a Push goal usually starts from its block (0.3 m: both are drawn within
    /// 0.15 m of the same point in each axis).
    pub fn distance_edges(&self) -> [f64; 2] {
        match self {
            Sim::Claw(_) => [std::f64::consts::FRAC_PI_3, 2.0 * std::f64::consts::FRAC_PI_3],
            Sim::Fetch(_) => [0.1, 0.2],
        }
    }

    /// Distance between two goals: the wrapped angle (rad) for the claw, Euclidean (m) for
    /// Fetch.
    pub fn goal_distance(&self, a: &[f32], b: &[f32]) -> f64 {
        match self {
            Sim::Claw(_) => {
                let angle = |g: &[f32]| f64::from(g[1]).atan2(f64::from(g[0]));
                visa_runtime::contract::wrap_angle(angle(a) - angle(b)).abs()
            }
            Sim::Fetch(_) => a
                .iter()
                .zip(b)
                .map(|(x, y)| f64::from(x - y).powi(2))
                .sum::<f64>()
                .sqrt(),
        }
    }

    /// `n` environments of it.
    pub fn envs(&self, n: usize) -> Envs {
        match *self {
            Sim::Claw(c) => Envs::Claw(VecEnv::new(c, n)),
            Sim::Fetch(t) => {
                let mut rng = ChaCha8Rng::seed_from_u64(0);
                Envs::Fetch((0..n).map(|_| fetch_sim::FetchEnv::new(t, &mut rng)).collect())
            }
        }
    }
}

fn fetch_observed(env: &fetch_sim::FetchEnv, obs: &[f64]) -> Observed {
    let f = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
    Observed {
        state: f(obs),
        achieved: f(&obs[fetch_sim::task::obs::BLOCK_POS]),
        desired: f(&env.goal()),
    }
}

fn claw_observed(o: &dclaw_sim::Observation) -> Observed {
    Observed {
        state: o.state.to_vec(),
        achieved: o.achieved_goal.to_vec(),
        desired: o.desired_goal.to_vec(),
    }
}

impl Envs {
    /// Starts episode `i` from `seeds[i]` in every environment (one seed per environment).
    pub fn reset_all(&mut self, seeds: &[u64]) -> Vec<Observed> {
        match self {
            Envs::Claw(v) => v.reset_all(seeds).iter().map(claw_observed).collect(),
            Envs::Fetch(envs) => envs
                .iter_mut()
                .zip(seeds)
                .map(|(e, &seed)| {
                    let obs = e.reset(&mut ChaCha8Rng::seed_from_u64(seed));
                    fetch_observed(e, &obs)
                })
                .collect(),
        }
    }

    /// One action (`Dims::action` wide) in every environment. An environment whose episode
    /// has ended answers with an error (the claw's) or steps on (Fetch's); callers skip both.
    pub fn step(&mut self, actions: &[Vec<f32>]) -> Vec<anyhow::Result<Stepped>> {
        match self {
            Envs::Claw(v) => {
                let arrays: Vec<[f32; JOINTS]> = actions.iter().map(|a| core::array::from_fn(|k| a[k])).collect();
                v.step(&arrays)
                    .into_iter()
                    .map(|r| {
                        let r = r.map_err(anyhow::Error::from)?;
                        Ok(Stepped {
                            observed: claw_observed(&r.observation),
                            done: r.done,
                            success: r.success && !r.diverged,
                            success_unit_circle: r.success_unit_circle && !r.diverged,
                            diverged: r.diverged,
                            error: if r.diverged {
                                std::f64::consts::PI
                            } else {
                                r.angle_error
                            },
                        })
                    })
                    .collect()
            }
            Envs::Fetch(envs) => envs
                .iter_mut()
                .zip(actions)
                .map(|(e, a)| {
                    let s = e.step(core::array::from_fn(|k| f64::from(a[k])));
                    let observed = fetch_observed(e, &s.obs);
                    let block = &s.obs[fetch_sim::task::obs::BLOCK_POS];
                    let goal = e.goal();
                    let error = block.iter().zip(goal).map(|(b, g)| (b - g).powi(2)).sum::<f64>().sqrt();
                    Ok(Stepped {
                        observed,
                        done: s.done,
                        success: s.success,
                        success_unit_circle: s.success,
                        diverged: false,
                        error,
                    })
                })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The claw's actor input is the runtime's contract, the one the robot feeds its model.
    #[test]
    fn claw_actor_input_is_the_runtime_contract() {
        let state: Vec<f32> = (0..STATE_DIM).map(|i| i as f32 * 0.1).collect();
        let goal = [0.6f32, 0.8];
        let mut ours = vec![0.0; Dims::CLAW.actor_input()];
        let mut runtime = [0.0; visa_runtime::contract::ACTOR_INPUT];
        Dims::CLAW.actor_input_row(&state, &goal, &mut ours);
        visa_runtime::contract::actor_input(&state, &goal, &mut runtime);
        assert_eq!(ours, runtime);
    }

    /// A Fetch batch resets to gymnasium's shapes, its achieved goal is the block, and the
    /// same seed gives the same episode.
    #[test]
    fn fetch_envs_reset_by_seed_and_report_the_block_as_achieved() {
        let sim = Sim::Fetch(FetchTask::Push);
        let mut envs = sim.envs(2);
        let a = envs.reset_all(&[7, 8]);
        let b = sim.envs(2).reset_all(&[7, 9]);
        assert_eq!(a[0], b[0]);
        assert_ne!(a[1], b[1]);
        for o in &a {
            assert_eq!(o.state.len(), Dims::FETCH.state);
            assert_eq!(o.achieved, o.state[3..6].to_vec());
            assert_eq!(o.desired.len(), 3);
        }
        let steps = envs.step(&[vec![0.0; 4], vec![0.0; 4]]);
        let s = steps[0].as_ref().unwrap();
        let d = sim.goal_distance(&s.observed.achieved, &s.observed.desired);
        assert!((s.error - d).abs() < 1e-6, "{} vs {d}", s.error);
        assert!(!s.done);
    }
}
