//! Observation and action transform of the D'Claw valve tasks (ROBEL's definitions,
//! `docs/dclaw.md`).

use core::f64::consts::{FRAC_PI_2, FRAC_PI_3, PI};

/// Finger joints: three fingers × (base, middle, distal), qpos order 0..8.
pub const JOINTS: usize = 9;
/// Length of the goal-free state a goal-conditioned policy sees: joint angles (9),
/// cos θ and sin θ of the valve (2), last action (9).
pub const STATE_DIM: usize = 20;
/// Length of a goal: (cos θ_g, sin θ_g).
pub const GOAL_DIM: usize = 2;
/// Where (cos θ, sin θ) of the valve sits in the state: after the joints.
pub const VALVE_IN_STATE: usize = JOINTS;
/// Length of ROBEL's own observation: the state plus wrap(θ_g − θ).
pub const ROBEL_OBS_DIM: usize = 21;
/// Control period of the tasks, s (10 Hz).
pub const CONTROL_PERIOD_S: f64 = 0.1;

/// Half-range of each finger's joints: action ±1 maps to ± this, rad.
pub const HALF_RANGE: [f64; 3] = [0.48, FRAC_PI_3, FRAC_PI_2];
/// ROBEL's joint-velocity limit used by the rate limit, rad/s.
pub const MAX_JOINT_SPEED: f64 = 2.0 * PI / 3.0;

/// ROBEL's two valve task families, and their rules: one definition for the simulator's tasks
/// and the controller's episodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TaskKind {
    /// Turn the valve to a fixed goal and hold it.
    Turn,
    /// Follow a goal that advances at a constant speed.
    Screw,
}

impl TaskKind {
    /// Control steps per episode at the tasks' 10 Hz: 40 (4 s) for Turn, 80 (8 s) for Screw.
    pub const fn episode_len(self) -> u32 {
        match self {
            TaskKind::Turn => 40,
            TaskKind::Screw => 80,
        }
    }

    /// ROBEL's success threshold on the final-step |wrap(goal − valve)|, rad.
    pub const fn success_threshold(self) -> f64 {
        match self {
            TaskKind::Turn => 0.1,
            TaskKind::Screw => 0.2,
        }
    }

    /// The goal's speed in a fixed-speed episode (Screw's `fixed` variant, and the robot's
    /// Screw episodes), rad/s.
    pub const fn goal_speed(self) -> f64 {
        match self {
            TaskKind::Turn => 0.0,
            TaskKind::Screw => 0.5,
        }
    }

    /// The family a model's task name belongs to (`dclaw-turn-…`, `dclaw-screw-…`).
    pub fn from_task_name(name: &str) -> Option<TaskKind> {
        if name.starts_with("dclaw-turn") {
            Some(TaskKind::Turn)
        } else if name.starts_with("dclaw-screw") {
            Some(TaskKind::Screw)
        } else {
            None
        }
    }
}

/// Why an action was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ActionError {
    /// A component is NaN or infinite.
    #[error("action component {index} is not finite")]
    NotFinite {
        /// Which component.
        index: usize,
    },
    /// A component is outside [−1, 1] (beyond rounding slack).
    #[error("action component {index} is outside [-1, 1]")]
    OutOfRange {
        /// Which component.
        index: usize,
    },
    /// A joint reading is NaN or infinite.
    #[error("joint reading {index} is not finite")]
    BadReading {
        /// Which joint.
        index: usize,
    },
}

/// ROBEL's reset pose: (0, −π/3, π/3) for each finger. Episodes start here, and the runtime
/// drives the claw back here between them.
pub const RESET_POSE: [f64; JOINTS] = [
    0.0, -FRAC_PI_3, FRAC_PI_3, 0.0, -FRAC_PI_3, FRAC_PI_3, 0.0, -FRAC_PI_3, FRAC_PI_3,
];

/// `x` wrapped into (−π, π].
pub fn wrap_angle(x: f64) -> f64 {
    let tau = 2.0 * PI;
    let r = libm::fmod(x + PI, tau);
    let y = if r < 0.0 { r + tau } else { r } - PI;
    if y == -PI {
        PI
    } else {
        y
    }
}

/// The action transform: scale, clip to the joint limits, then rate-limit against the
/// measured position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActionTransform {
    /// Half-range per joint, rad.
    pub half_range: [f64; JOINTS],
    /// Lower joint limit, rad.
    pub min: [f64; JOINTS],
    /// Upper joint limit, rad.
    pub max: [f64; JOINTS],
    /// Largest change of target per control step, rad (speed × period).
    pub max_step: f64,
}

impl ActionTransform {
    /// ROBEL's D'Claw transform: half-ranges (0.48, π/3, π/2), limits equal to them, and
    /// 2π/3 rad/s over a 0.1 s step (0.209 rad).
    pub fn dclaw() -> ActionTransform {
        let half_range: [f64; JOINTS] = core::array::from_fn(|i| HALF_RANGE[i % 3]);
        ActionTransform {
            half_range,
            min: core::array::from_fn(|i| -half_range[i]),
            max: half_range,
            max_step: MAX_JOINT_SPEED * CONTROL_PERIOD_S,
        }
    }

    /// This transform at `rate_hz`, with the joints' speed capped at `speed_limit` rad/s:
    /// the per-step bound is the trained speed (`max_step` × `trained_rate_hz`) or the limit,
    /// whichever is lower, over one period at the new rate. A policy run at 100 Hz then moves
    /// the joints no faster than at the 10 Hz it was trained at.
    pub fn at_rate(&self, trained_rate_hz: f64, rate_hz: f64, speed_limit: f64) -> ActionTransform {
        let speed = (self.max_step * trained_rate_hz).min(speed_limit);
        ActionTransform {
            max_step: speed / rate_hz,
            ..*self
        }
    }

    /// Whether the transform is usable: finite, positive half-ranges and per-step bound, and
    /// `min < max` for every joint (`clamp` would panic otherwise). `Err` names the field.
    pub fn check(&self) -> Result<(), &'static str> {
        if !(self.max_step.is_finite() && self.max_step > 0.0) {
            return Err("max_step must be finite and positive");
        }
        for i in 0..JOINTS {
            if !(self.half_range[i].is_finite() && self.half_range[i] > 0.0) {
                return Err("half_range must be finite and positive");
            }
            if !(self.min[i].is_finite() && self.max[i].is_finite()) {
                return Err("joint limits must be finite");
            }
            if self.min[i] >= self.max[i] {
                return Err("joint limit min must be below max");
            }
        }
        Ok(())
    }

    /// The joint targets for `action` given the measured joint angles `current`.
    ///
    /// Components a hair outside [−1, 1] (float rounding in a tanh) are clipped; beyond
    /// 1e-6 they are an error, as is anything non-finite.
    pub fn apply(&self, action: &[f32; JOINTS], current: &[f64; JOINTS]) -> Result<[f64; JOINTS], ActionError> {
        for (index, &a) in action.iter().enumerate() {
            if !a.is_finite() {
                return Err(ActionError::NotFinite { index });
            }
            if a.abs() > 1.0 + 1e-6 {
                return Err(ActionError::OutOfRange { index });
            }
        }
        for (index, c) in current.iter().enumerate() {
            if !c.is_finite() {
                return Err(ActionError::BadReading { index });
            }
        }
        Ok(core::array::from_fn(|i| {
            let a = (action[i] as f64).clamp(-1.0, 1.0);
            let target = (a * self.half_range[i]).clamp(self.min[i], self.max[i]);
            current[i] + (target - current[i]).clamp(-self.max_step, self.max_step)
        }))
    }
}

/// Width of the actor's input row, `[state, goal]`: the paper's (and CRL's) actor.
pub const ACTOR_INPUT: usize = STATE_DIM + GOAL_DIM;

/// The model file's name for the actor's input row ([`actor_input`]); a model that names
/// another was trained on another observation and is refused.
pub const ACTOR_INPUT_LAYOUT: &str = "dclaw-state20-goal2-v1";

/// Writes the actor's input row `[state, goal]` into `out[..ACTOR_INPUT]`. One definition:
/// the trainer's actor, the exported model and the controller all build the row here, so the
/// robot feeds the network what it was trained on.
///
/// # Panics
/// If `state`, `goal` or `out` is shorter than the contract's widths (a caller's bug).
pub fn actor_input(state: &[f32], goal: &[f32], out: &mut [f32]) {
    out[..STATE_DIM].copy_from_slice(&state[..STATE_DIM]);
    out[STATE_DIM..ACTOR_INPUT].copy_from_slice(&goal[..GOAL_DIM]);
}

/// [`actor_input`] for `rows` rows of states and goals, one after another.
pub fn actor_input_rows(states: &[f32], goals: &[f32], rows: usize, out: &mut [f32]) {
    for r in 0..rows {
        actor_input(
            &states[r * STATE_DIM..(r + 1) * STATE_DIM],
            &goals[r * GOAL_DIM..(r + 1) * GOAL_DIM],
            &mut out[r * ACTOR_INPUT..(r + 1) * ACTOR_INPUT],
        );
    }
}

/// What the observation is built from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObservationInput {
    /// Finger joint angles, rad.
    pub joints: [f64; JOINTS],
    /// Valve angle, rad (any number of turns).
    pub valve: f64,
    /// The previous action (zeros at the start of an episode).
    pub last_action: [f32; JOINTS],
    /// Goal valve angle, rad.
    pub goal: f64,
}

impl ObservationInput {
    /// The goal-free state: joints, cos θ, sin θ, last action.
    pub fn state(&self) -> [f32; STATE_DIM] {
        let mut s = [0f32; STATE_DIM];
        for (dst, q) in s.iter_mut().zip(self.joints) {
            *dst = q as f32;
        }
        s[VALVE_IN_STATE] = libm_cos(self.valve) as f32;
        s[VALVE_IN_STATE + 1] = libm_sin(self.valve) as f32;
        s[VALVE_IN_STATE + 2..].copy_from_slice(&self.last_action);
        s
    }

    /// The goal a goal-conditioned policy is given: (cos θ_g, sin θ_g).
    pub fn goal(&self) -> [f32; GOAL_DIM] {
        [libm_cos(self.goal) as f32, libm_sin(self.goal) as f32]
    }

    /// The achieved goal of this state: (cos θ, sin θ).
    pub fn achieved_goal(&self) -> [f32; GOAL_DIM] {
        [libm_cos(self.valve) as f32, libm_sin(self.valve) as f32]
    }

    /// ROBEL's 21-value observation: the state, then wrap(θ_g − θ).
    pub fn robel(&self) -> [f32; ROBEL_OBS_DIM] {
        let mut o = [0f32; ROBEL_OBS_DIM];
        o[..STATE_DIM].copy_from_slice(&self.state());
        o[STATE_DIM] = wrap_angle(self.goal - self.valve) as f32;
        o
    }
}

// `libm` on every target, std or not: the trainer and the robot compute bit-identical
// observations.
fn libm_cos(x: f64) -> f64 {
    libm::cos(x)
}
fn libm_sin(x: f64) -> f64 {
    libm::sin(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The actor's row is the state, then the goal, and nothing after.
    #[test]
    fn the_actor_input_is_the_state_then_the_goal() {
        let o = ObservationInput {
            joints: [0.1; JOINTS],
            valve: 0.3,
            last_action: [0.0; JOINTS],
            goal: 2.9,
        };
        let mut row = [9f32; ACTOR_INPUT + 2];
        actor_input(&o.state(), &o.goal(), &mut row);
        assert_eq!(&row[..STATE_DIM], &o.state());
        assert_eq!(&row[STATE_DIM..ACTOR_INPUT], &o.goal());
        assert_eq!(&row[ACTOR_INPUT..], &[9.0, 9.0]);
    }

    #[test]
    fn at_another_rate_the_speed_limit_holds_in_rad_per_second() {
        let t = ActionTransform::dclaw();
        let fast = t.at_rate(10.0, 100.0, f64::INFINITY);
        assert!((fast.max_step - MAX_JOINT_SPEED / 100.0).abs() < 1e-12);
        // A slower calibrated limit wins; a faster one does not raise the trained speed.
        assert!((t.at_rate(10.0, 10.0, 1.0).max_step - 0.1).abs() < 1e-12);
        assert!((t.at_rate(10.0, 10.0, 50.0).max_step - t.max_step).abs() < 1e-12);
        // 100 Hz from rest toward a far target: one tick moves a tenth of a 10 Hz tick.
        let q = [0.0; JOINTS];
        let out = fast.apply(&[1.0; JOINTS], &q).unwrap();
        assert!(
            out.iter().all(|x| (x - MAX_JOINT_SPEED / 100.0).abs() < 1e-12),
            "{out:?}"
        );
    }

    #[test]
    fn a_transform_that_cannot_drive_a_claw_is_named() {
        let good = ActionTransform::dclaw();
        assert_eq!(good.check(), Ok(()));
        let mut t = good;
        t.min[3] = 1.0;
        t.max[3] = -1.0;
        assert_eq!(t.check(), Err("joint limit min must be below max"));
        let mut t = good;
        t.half_range[0] = f64::NAN;
        assert_eq!(t.check(), Err("half_range must be finite and positive"));
        for bad in [0.0, -0.1, f64::INFINITY, f64::NAN] {
            let t = ActionTransform { max_step: bad, ..good };
            assert_eq!(t.check(), Err("max_step must be finite and positive"), "{bad}");
        }
        let mut t = good;
        t.max[8] = f64::INFINITY;
        assert_eq!(t.check(), Err("joint limits must be finite"));
    }

    #[test]
    fn transform_scales_clips_and_rate_limits() {
        let t = ActionTransform::dclaw();
        let reset = [
            0.0, -FRAC_PI_3, FRAC_PI_3, 0.0, -FRAC_PI_3, FRAC_PI_3, 0.0, -FRAC_PI_3, FRAC_PI_3,
        ];
        // ROBEL's rule: at most 2π/3 × 0.1 = 0.209 rad per step.
        let a = [-0.46, -0.918, -0.967, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0];
        let g = t.apply(&a, &reset).unwrap();
        assert!((g[0] - (-0.2094395)).abs() < 1e-6, "{}", g[0]);
        assert!(
            (g[1] - (-0.918 * FRAC_PI_3)).abs() < 1e-6,
            "small moves are not limited"
        );
        assert!((g[2] - (FRAC_PI_3 - 0.2094395)).abs() < 1e-6);
        assert!((g[7] - (-FRAC_PI_3 + 0.2094395)).abs() < 1e-6);
        // A tanh that rounds to 1.0000001 is fine; 1.1 is not; NaN is not.
        assert!(t.apply(&[1.000_000_1; 9], &reset).is_ok());
        assert_eq!(
            t.apply(&[0.0, 1.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], &reset),
            Err(ActionError::OutOfRange { index: 1 })
        );
        assert_eq!(
            t.apply(&[f32::NAN; 9], &reset),
            Err(ActionError::NotFinite { index: 0 })
        );
        let mut bad = reset;
        bad[4] = f64::NAN;
        assert_eq!(t.apply(&[0.0; 9], &bad), Err(ActionError::BadReading { index: 4 }));
    }

    #[test]
    fn observation_layout() {
        let input = ObservationInput {
            joints: [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9],
            valve: 2.0 * PI + 0.5,
            last_action: [0.5; 9],
            goal: PI,
        };
        let s = input.state();
        assert_eq!(s[0], 0.1);
        assert!((s[9] - 0.5f32.cos()).abs() < 1e-6 && (s[10] - 0.5f32.sin()).abs() < 1e-6);
        assert_eq!(&s[11..], &[0.5; 9]);
        assert!((input.goal()[0] + 1.0).abs() < 1e-6);
        assert!((input.robel()[20] - (PI - 0.5) as f32).abs() < 1e-5);
        assert_eq!(wrap_angle(3.0 * PI), PI);
        assert!((wrap_angle(-3.5 * PI) - 0.5 * PI).abs() < 1e-12);
    }
}
