//! The environment API the trainer and the HIL share: `reset(seed)`, `step(action)`, and a
//! batch stepped in parallel. Observation and action transform come from the runtime's
//! `no_std` contract, so simulated and real episodes are built by the same code.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use visa_runtime::contract::{
    wrap_angle, ActionError, ActionTransform, ObservationInput, CONTROL_PERIOD_S, GOAL_DIM, JOINTS, ROBEL_OBS_DIM,
    STATE_DIM,
};

use crate::deadtime::DeadTime;
use crate::gaps::{EpisodeGaps, Gaps};
use crate::model::DClawModel;
use crate::sim::{Params, Sim};
use crate::task::{dense_reward, robel_success, unit_circle_success, Task};

/// How an environment is set up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnvConfig {
    /// The task.
    pub task: Task,
    /// Draw new dynamics (damping, friction, gains, mount, observation noise) at each reset.
    pub random_dynamics: bool,
    /// Physics step, s (ROBEL: 2.5 ms).
    pub dt: f64,
    /// Physics steps per control step (ROBEL: 40, i.e. 10 Hz).
    pub substeps: usize,
    /// Control steps per episode: the task's (ROBEL's) by default. Training may collect
    /// longer episodes than it is evaluated on; success is always judged on the last step.
    pub horizon: usize,
    /// The plant's nominal servo gain and valve hinge (a `calib` plant file, or ROBEL's):
    /// the dynamics of every episode without `random_dynamics`, and the centre of the draws
    /// with it.
    pub plant: PlantCentre,
    /// The sim-to-real gaps drawn at each reset, on top of the plant (and of
    /// `random_dynamics`); none by default.
    pub gaps: Gaps,
    /// Where every episode's finger joints start, rad, in place of the task's draw (None: the
    /// task's). The robot's runtime starts every episode at the reset pose, where the
    /// simulator's Turn draws the fingers uniformly; this puts a simulated episode where the
    /// robot's would be. The task still makes its draw, so the valve, the goal and the gaps
    /// are those of the same seed either way: episodes stay paired. (`9` rather than `JOINTS`:
    /// rustc 1.95 reports broken MIR for the named length in this field; the assertion below
    /// keeps the two equal.)
    pub finger_start: Option<[f64; 9]>,
}

const _: () = assert!(JOINTS == 9, "EnvConfig::finger_start holds one angle per joint");

/// The identified (or nominal) plant parameters an environment is centred on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantCentre {
    /// Position-servo gain, N·m/rad (ROBEL: 2).
    pub kp: f64,
    /// Valve hinge damping, N·m·s/rad (ROBEL: 0.1).
    pub valve_damping: f64,
    /// Valve hinge friction loss, N·m (ROBEL: 0).
    pub valve_friction: f64,
    /// Servo dead time, s (ROBEL: 0): each target acts this long after it is sent, rounded to
    /// physics steps; up to [`MAX_DELAY_S`].
    pub delay: f64,
}

/// The longest servo dead time the simulator takes, s: three control periods, the longest
/// `visa-calib sysid` looks for. Longer would be a broken bus, not a plant to train for.
pub const MAX_DELAY_S: f64 = 3.0 * CONTROL_PERIOD_S;

impl Default for PlantCentre {
    fn default() -> Self {
        let p = Params::default();
        PlantCentre {
            kp: p.kp[0],
            valve_damping: p.valve_damping,
            valve_friction: p.valve_friction,
            delay: 0.0,
        }
    }
}

impl PlantCentre {
    /// The centre a `calib` plant block describes; parameters it leaves out stay ROBEL's.
    pub fn from_plant(p: &calib::PlantParams) -> PlantCentre {
        let d = PlantCentre::default();
        PlantCentre {
            kp: p.kp.unwrap_or(d.kp),
            valve_damping: p.valve_damping.unwrap_or(d.valve_damping),
            valve_friction: p.valve_friction.unwrap_or(d.valve_friction),
            delay: p.delay.unwrap_or(d.delay),
        }
    }

    /// `Err` naming the dead time when it is longer than the simulator models.
    pub fn check(&self) -> Result<(), String> {
        if self.delay > MAX_DELAY_S + 1e-9 {
            return Err(format!(
                "plant.delay {:.0} ms: the simulator models servo dead times of up to {:.0} ms",
                1000.0 * self.delay,
                1000.0 * MAX_DELAY_S
            ));
        }
        Ok(())
    }

    /// Simulator parameters with this centre and ROBEL's other values.
    pub fn params(&self) -> Params {
        Params {
            kp: [self.kp; JOINTS],
            valve_damping: self.valve_damping,
            valve_friction: self.valve_friction,
            ..Params::default()
        }
    }
}

impl EnvConfig {
    /// `task` with ROBEL's timing and nominal dynamics.
    pub fn new(task: Task) -> EnvConfig {
        EnvConfig {
            task,
            random_dynamics: false,
            dt: 0.0025,
            substeps: 40,
            horizon: task.episode_len(),
            plant: PlantCentre::default(),
            gaps: Gaps::NONE,
            finger_start: None,
        }
    }
}

/// What the agent sees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// The goal-free state (joints, cos θ, sin θ, last action).
    pub state: [f32; STATE_DIM],
    /// ROBEL's 21-value observation (the state and wrap(θ_g − θ)).
    pub robel: [f32; ROBEL_OBS_DIM],
    /// (cos θ, sin θ) of the valve.
    pub achieved_goal: [f32; GOAL_DIM],
    /// (cos θ_g, sin θ_g).
    pub desired_goal: [f32; GOAL_DIM],
}

/// The outcome of one control step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepResult {
    /// The observation after the step.
    pub observation: Observation,
    /// ROBEL's dense reward.
    pub reward: f64,
    /// |wrap(θ_g − θ)| after the step, rad.
    pub angle_error: f64,
    /// ROBEL's success test at this step (meaningful at the final step).
    pub success: bool,
    /// The paper's unit-circle test (< 0.35) at this step.
    pub success_unit_circle: bool,
    /// The episode is over (length reached, or the physics diverged).
    pub done: bool,
    /// The physics diverged; the episode was abandoned and counted.
    pub diverged: bool,
}

/// A step the environment refuses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum EnvError {
    /// The action vector has the wrong length.
    #[error("action has {actual} components, the D'Claw takes {expected}")]
    WrongLength {
        /// Components expected.
        expected: usize,
        /// Components given.
        actual: usize,
    },
    /// NaN, infinite or out-of-range action.
    #[error(transparent)]
    Action(#[from] ActionError),
    /// `step` after the episode ended, or before the first `reset`.
    #[error("the episode is over: call reset first")]
    NeedsReset,
}

/// One simulated D'Claw task.
#[derive(Debug, Clone)]
pub struct Env {
    config: EnvConfig,
    sim: Sim,
    transform: ActionTransform,
    rng: StdRng,
    t: usize,
    goal: f64,
    goal_velocity: f64,
    last_action: [f32; JOINTS],
    noise: [f64; JOINTS + 1],
    /// This episode's draw of `config.gaps`.
    gaps: EpisodeGaps,
    /// The servo targets in flight and in force (what a latency keeps applying), in the true
    /// joint frame.
    dead: DeadTime,
    /// The joints as last read through the encoders: with gaps on, the action transform sees
    /// these, as the controller on the robot does.
    seen_joints: [f64; JOINTS],
    active: bool,
    diverged: u64,
    calib: calib::Calibration,
}

impl Env {
    /// A new environment; call [`Env::reset`] before stepping.
    pub fn new(config: EnvConfig) -> Env {
        Env {
            config,
            sim: Sim::new(DClawModel::robel(), Params::default(), config.dt),
            transform: ActionTransform::dclaw(),
            rng: StdRng::seed_from_u64(0),
            t: 0,
            goal: 0.0,
            goal_velocity: 0.0,
            last_action: [0.0; JOINTS],
            noise: [0.0; JOINTS + 1],
            gaps: EpisodeGaps::default(),
            dead: DeadTime::new(0, [0.0; JOINTS]),
            seen_joints: [0.0; JOINTS],
            active: false,
            diverged: 0,
            calib: calib::Calibration::dclaw_default(),
        }
    }

    /// The same environment observed through `calib`: joint and valve angles are reported as
    /// the robot's encoders would, through ticks and back with that calibration's map.
    pub fn with_calibration(config: EnvConfig, calib: calib::Calibration) -> Env {
        Env {
            calib,
            ..Env::new(config)
        }
    }

    /// The configuration.
    pub fn config(&self) -> &EnvConfig {
        &self.config
    }

    /// The simulator (for rendering and inspection).
    pub fn sim(&self) -> &Sim {
        &self.sim
    }

    /// Current goal angle, rad.
    pub fn goal(&self) -> f64 {
        self.goal
    }

    /// Control steps taken this episode.
    pub fn steps(&self) -> usize {
        self.t
    }

    /// Episodes abandoned because the physics diverged.
    pub fn diverged_episodes(&self) -> u64 {
        self.diverged
    }

    /// ROBEL's RandomDynamics ranges, scaled to the plant centre (equal to ROBEL's when the
    /// centre is ROBEL's nominal plant).
    fn randomise(&mut self) -> Params {
        let c = self.config.plant;
        let nominal = PlantCentre::default();
        let rng = &mut self.rng;
        let mut u = |lo: f64, hi: f64| lo + (hi - lo) * rng.random::<f64>();
        let mut p = c.params();
        let kp = c.kp / nominal.kp;
        for j in 0..JOINTS {
            p.joint_damping[j] = u(0.005, 0.1);
            p.joint_friction[j] = u(0.001, 0.005);
            p.kp[j] = kp * u(1.0, 3.0);
        }
        let damping = c.valve_damping / nominal.valve_damping;
        p.valve_damping = damping * u(0.005, 0.1);
        p.valve_friction = if c.valve_friction > 0.0 {
            c.valve_friction * u(0.5, 1.5)
        } else {
            u(0.001, 0.005)
        };
        p.tip_friction = u(0.8, 1.2);
        p.mount_offset = nalgebra::Vector3::new(u(-0.01, 0.01), u(-0.01, 0.01), u(-0.01, 0.01));
        p
    }

    /// Starts an episode from `seed`; bit-for-bit reproducible on one machine.
    pub fn reset(&mut self, seed: u64) -> Observation {
        self.rng = StdRng::seed_from_u64(seed);
        let mut params = if self.config.random_dynamics {
            self.randomise()
        } else {
            self.config.plant.params()
        };
        let limits: [(f64, f64); JOINTS] = core::array::from_fn(|i| (self.transform.min[i], self.transform.max[i]));
        let mut start = self.config.task.sample_start(&mut self.rng, &limits);
        if let Some(q) = self.config.finger_start {
            start.joints = q;
        }
        // Drawn after the start, so an episode's start and goal do not depend on the gaps:
        // evaluations with and without them are paired episode for episode.
        self.gaps = if self.config.gaps.any() {
            self.config.gaps.draw(&mut self.rng, &mut params, self.config.substeps)
        } else {
            EpisodeGaps::default()
        };
        // The plant's dead time holds every target back, on top of any drawn latency.
        self.gaps.latency_substeps += (self.config.plant.delay / self.config.dt).round() as usize;
        self.sim.set_params(params);
        self.noise = [0.0; JOINTS + 1];
        if self.config.random_dynamics {
            // 0.05 × range × U(−0.5, 0.5), per joint and for the valve (range 2π).
            for (i, n) in self.noise.iter_mut().enumerate() {
                let range = if i < JOINTS {
                    limits[i].1 - limits[i].0
                } else {
                    2.0 * core::f64::consts::PI
                };
                *n = 0.05 * range;
            }
        }
        self.sim.reset(start.joints, start.valve);
        self.dead = DeadTime::new(self.gaps.latency_substeps, start.joints);
        self.goal = start.goal;
        self.goal_velocity = start.goal_velocity;
        self.last_action = [0.0; JOINTS];
        self.t = 0;
        self.active = true;
        self.observe()
    }

    /// Whether reads and steps go through the bus's imperfections: drawn gaps, or the plant's
    /// dead time, which the gaps' latency path applies.
    fn through_gaps(&self) -> bool {
        self.config.gaps.any() || self.config.plant.delay > 0.0
    }

    fn observe(&mut self) -> Observation {
        // The encoders' view: the one ticks <-> radians map the runtime and the HIL use.
        let q = self.sim.joints();
        let mut joints: [f64; JOINTS] = core::array::from_fn(|i| self.calib.quantize(i, q[i]));
        let v = &self.calib.valve;
        let mut valve = v.quantize(self.sim.valve());
        if self.through_gaps() {
            // Through the episode's miscalibrated, noisy encoders, then quantised as the real
            // ones report.
            for (i, q) in joints.iter_mut().enumerate() {
                *q = self
                    .calib
                    .quantize(i, self.gaps.read(&mut self.rng, i, self.sim.joints()[i]));
            }
            valve = v.quantize(self.gaps.read(&mut self.rng, JOINTS, self.sim.valve()));
            self.seen_joints = joints;
        }
        if self.config.random_dynamics {
            for (q, n) in joints.iter_mut().zip(&self.noise) {
                *q += n * (self.rng.random::<f64>() - 0.5);
            }
            valve += self.noise[JOINTS] * (self.rng.random::<f64>() - 0.5);
        }
        let input = ObservationInput {
            joints,
            valve,
            last_action: self.last_action,
            goal: self.goal,
        };
        Observation {
            state: input.state(),
            robel: input.robel(),
            achieved_goal: input.achieved_goal(),
            desired_goal: input.goal(),
        }
    }

    /// One control step. Screw tasks advance the target first, as ROBEL does.
    pub fn step(&mut self, action: &[f32]) -> Result<StepResult, EnvError> {
        if !self.active {
            return Err(EnvError::NeedsReset);
        }
        let action: [f32; JOINTS] = action.try_into().map_err(|_| EnvError::WrongLength {
            expected: JOINTS,
            actual: action.len(),
        })?;
        if self.config.task.is_screw() {
            self.goal += self.goal_velocity * CONTROL_PERIOD_S;
        }
        let mut diverged = false;
        if self.through_gaps() {
            // The target is computed in the encoders' frame, from what they read; the servo
            // reaches it in the true frame, off by the calibration's error, after the latency.
            let seen = self.transform.apply(&action, &self.seen_joints)?;
            let target: [f64; JOINTS] = core::array::from_fn(|i| seen[i] - self.gaps.offsets[i]);
            let substeps = self.gaps.substeps(&mut self.rng, self.config.substeps);
            self.dead.send(target);
            for _ in 0..substeps {
                self.sim.set_ctrl(self.dead.step());
                self.sim.step();
                if !self.sim.is_sane() {
                    diverged = true;
                    break;
                }
            }
        } else {
            let target = self.transform.apply(&action, &self.sim.joints())?;
            self.sim.set_ctrl(target);
            for _ in 0..self.config.substeps {
                self.sim.step();
                if !self.sim.is_sane() {
                    diverged = true;
                    break;
                }
            }
        }
        self.t += 1;
        self.last_action = action;
        if diverged {
            // Never carry a diverged state on: end the episode and count it.
            self.diverged += 1;
            self.active = false;
            self.sim.reset(crate::task::RESET_POSE, 0.0);
            let observation = self.observe();
            return Ok(StepResult {
                observation,
                reward: 0.0,
                angle_error: f64::NAN,
                success: false,
                success_unit_circle: false,
                done: true,
                diverged: true,
            });
        }
        let valve = self.sim.valve();
        let angle_error = wrap_angle(self.goal - valve).abs();
        let done = self.t >= self.config.horizon;
        self.active = !done;
        Ok(StepResult {
            observation: self.observe(),
            reward: dense_reward(angle_error, &self.sim.joints(), &self.sim.joint_velocities()),
            angle_error,
            success: robel_success(self.config.task, valve, self.goal),
            success_unit_circle: unit_circle_success(valve, self.goal),
            done,
            diverged: false,
        })
    }
}

/// Environments stepped in parallel on all cores (rayon's pool).
#[derive(Debug, Clone)]
pub struct VecEnv {
    envs: Vec<Env>,
}

impl VecEnv {
    /// `n` environments of `config`.
    pub fn new(config: EnvConfig, n: usize) -> VecEnv {
        VecEnv {
            envs: (0..n).map(|_| Env::new(config)).collect(),
        }
    }

    /// The environments.
    pub fn envs(&self) -> &[Env] {
        &self.envs
    }

    /// Number of environments.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// Resets environment `i` with `seed`.
    pub fn reset(&mut self, i: usize, seed: u64) -> Observation {
        self.envs[i].reset(seed)
    }

    /// Resets all, environment `i` with `seeds[i]`.
    pub fn reset_all(&mut self, seeds: &[u64]) -> Vec<Observation> {
        self.envs
            .par_iter_mut()
            .zip(seeds.par_iter())
            .map(|(e, &s)| e.reset(s))
            .collect()
    }

    /// Steps every environment with its action, in parallel.
    pub fn step(&mut self, actions: &[[f32; JOINTS]]) -> Vec<Result<StepResult, EnvError>> {
        self.envs
            .par_iter_mut()
            .zip(actions.par_iter())
            .map(|(e, a)| e.step(a))
            .collect()
    }
}
