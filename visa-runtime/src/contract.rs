//! Observation and action transform of the D'Claw valve tasks (ROBEL's definitions,
//! `docs/dclaw.md`).

use core::f64::consts::{FRAC_PI_2, FRAC_PI_3, PI};
use core::ops::Neg;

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

/// How the actor's input row is built from the state and the goal. One definition: the
/// trainer's actor, the exported model (its observation layout names the choice) and the
/// controller all build the row here, so the robot feeds the network what it was trained on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum ActorInput {
    /// `[state, goal]`: the paper's (and CRL's) actor.
    #[default]
    Absolute,
    /// `[state, goal, cos(θ_g − θ), sin(θ_g − θ)]`: also the goal as seen from the valve, so
    /// which way to turn is the sign of one input rather than a product of four that the
    /// network must learn (`sin θ_g cos θ − cos θ_g sin θ`). Arithmetic on the cos/sin pairs,
    /// no trigonometry.
    Relative,
}

/// The widest actor input of any [`ActorInput`].
pub const MAX_ACTOR_INPUT: usize = STATE_DIM + GOAL_DIM + 2;

impl ActorInput {
    /// Every choice, for parsing and tests.
    pub const ALL: [ActorInput; 2] = [ActorInput::Absolute, ActorInput::Relative];

    /// Width of the actor's input row.
    pub const fn width(self) -> usize {
        match self {
            ActorInput::Absolute => STATE_DIM + GOAL_DIM,
            ActorInput::Relative => STATE_DIM + GOAL_DIM + 2,
        }
    }

    /// The model file's observation layout for this input.
    pub const fn layout(self) -> &'static str {
        match self {
            ActorInput::Absolute => "dclaw-state20-goal2-v1",
            ActorInput::Relative => "dclaw-state20-goal2-rel2-v1",
        }
    }

    /// The input a model's observation layout names, if this build knows it.
    pub fn from_layout(layout: &str) -> Option<ActorInput> {
        Self::ALL.into_iter().find(|a| a.layout() == layout)
    }

    /// Writes the row for `state` and `goal` into `out[..self.width()]`.
    ///
    /// # Panics
    /// If `state`, `goal` or `out` is shorter than the contract's widths (a caller's bug).
    pub fn write(self, state: &[f32], goal: &[f32], out: &mut [f32]) {
        out[..STATE_DIM].copy_from_slice(&state[..STATE_DIM]);
        out[STATE_DIM..STATE_DIM + GOAL_DIM].copy_from_slice(&goal[..GOAL_DIM]);
        if self == ActorInput::Relative {
            let (c, s) = (state[VALVE_IN_STATE], state[VALVE_IN_STATE + 1]);
            let (cg, sg) = (goal[0], goal[1]);
            out[STATE_DIM + GOAL_DIM] = cg * c + sg * s;
            out[STATE_DIM + GOAL_DIM + 1] = sg * c - cg * s;
        }
    }

    /// [`ActorInput::write`] for `rows` rows of states and goals, one after another.
    pub fn write_rows(self, states: &[f32], goals: &[f32], rows: usize, out: &mut [f32]) {
        let w = self.width();
        for r in 0..rows {
            self.write(
                &states[r * STATE_DIM..(r + 1) * STATE_DIM],
                &goals[r * GOAL_DIM..(r + 1) * GOAL_DIM],
                &mut out[r * w..(r + 1) * w],
            );
        }
    }
}

/// A symmetry of the D'Claw's scene: an optional shift of the valve by whole spokes, an
/// optional mirror, then a turn by a multiple of −120° about the valve axis (the six
/// elements of the claw's dihedral group D₃, each with one of the valve's three shifts).
///
/// The three fingers are identical and mounted 120° apart, and the valve's three spokes are
/// 120° apart, so turning everything by −120° (finger 2 where finger 0 was, 0 where 1 was,
/// 1 where 2 was, and the valve at θ − 2π/3) gives the same scene seen from another side.
/// Each finger is also its own mirror image across the vertical plane through its axis, and
/// the plane through finger 2 and the valve's zero spoke is the claw's mirror plane: the
/// mirror swaps fingers 0 and 1, negates every finger's base (abduction) joint and keeps
/// the flexion joints, and takes the valve (and the goal) from θ to −θ, so that turning
/// clockwise becomes turning anticlockwise.
///
/// Kinematically exact up to the model's rounded mounting angles (0.52 and 2.6 rad for π/6
/// and 5π/6: up to 4 mm at the fingertips, 6 mm for a mirrored turn). The dynamics are not
/// exactly symmetric: over one control step the valve's motion in a mapped scene differs
/// from the mapped motion of the original by a few mrad typically and up to about 0.1 rad in
/// hard contact, for the turns and the mirror alike; and the mirror is broken further
/// by the base joint's one-sided hard limit (−0.45, 1.35) rad, which the ±0.48 rad targets
/// can press on only at the negative end, and by the servo housing's offset from the finger
/// axis. A transformed transition is therefore one a claw with slightly different contacts
/// could have made. Training may show the critic each stored transition in any of the poses
/// (`visa-train train` turns by default, `--no-symmetry` turns it off; `--mirror` adds the
/// mirror, `--spokes` the valve's spoke shift below).
///
/// The valve has a symmetry of its own: its three spokes are identical capsules 120° apart
/// (only a painted mark tells them apart), so a valve at θ + 2π/3 with the goal at θ_g + 2π/3
/// and the fingers where they were is the same scene for the fingers and the same task — the
/// physics sees the same spokes and success depends on θ_g − θ alone. [`ClawSymmetry::with_spokes`]
/// adds such a shift before the rest of the map; unlike the claw's turns it needs no rounded
/// mounting angles (the model's spokes agree to 1 mm), and it tells the learner something the
/// turns do not: that the fingers in one pose face the same valve at θ and at θ ± 2π/3.
///
/// The map acts on the contract's own rows (states, goals, actions), so it lives beside them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ClawSymmetry {
    turns: u8,
    mirror: bool,
    spokes: u8,
}

impl ClawSymmetry {
    /// All six: the three turns, then the three mirrored turns.
    pub const ALL: [ClawSymmetry; 6] = [
        ClawSymmetry::turn(0),
        ClawSymmetry::turn(1),
        ClawSymmetry::turn(2),
        ClawSymmetry::new(0, true),
        ClawSymmetry::new(1, true),
        ClawSymmetry::new(2, true),
    ];

    /// `k` turns of −120° (taken mod 3), after the mirror when `mirror`.
    pub const fn new(k: usize, mirror: bool) -> ClawSymmetry {
        ClawSymmetry {
            turns: (k % 3) as u8,
            mirror,
            spokes: 0,
        }
    }

    /// The same map after first turning the valve and the goal (not the fingers) by `j`
    /// spokes, +2π/3 each (taken mod 3).
    pub const fn with_spokes(self, j: usize) -> ClawSymmetry {
        ClawSymmetry {
            spokes: (j % 3) as u8,
            ..self
        }
    }

    /// `k` turns of −120°, no mirror.
    pub const fn turn(k: usize) -> ClawSymmetry {
        ClawSymmetry::new(k, false)
    }

    /// The mirror alone.
    pub const fn mirror() -> ClawSymmetry {
        ClawSymmetry::new(0, true)
    }

    /// How far the turn turns the scene, rad.
    pub fn turn_radians(self) -> f64 {
        -2.0 * PI / 3.0 * self.turns as f64
    }

    /// Whether the mirror comes first.
    pub fn mirrors(self) -> bool {
        self.mirror
    }

    /// A valve (or goal) angle after the map, rad.
    pub fn valve(self, theta: f64) -> f64 {
        let theta = theta + 2.0 * PI / 3.0 * self.spokes as f64;
        let theta = if self.mirror { -theta } else { theta };
        theta + self.turn_radians()
    }

    /// Per-finger values (joint angles, actions) after the map. The mirror swaps fingers 0
    /// and 1 and negates base joints; the turn then gives finger f the values of finger
    /// f − k (mod 3), the finger whose place it now occupies.
    pub fn joints<T: Copy + Neg<Output = T>>(self, x: &[T; JOINTS]) -> [T; JOINTS] {
        let mirrored: [T; JOINTS] = if self.mirror {
            core::array::from_fn(|i| {
                let v = x[[1, 0, 2][i / 3] * 3 + i % 3];
                if i % 3 == 0 {
                    -v
                } else {
                    v
                }
            })
        } else {
            *x
        };
        let k = self.turns as usize;
        core::array::from_fn(|i| mirrored[((i / 3 + 3 - k) % 3) * 3 + i % 3])
    }

    /// A (cos θ, sin θ) pair after the map.
    pub fn angle(self, cs: [f32; 2]) -> [f32; 2] {
        let cs = rotate(cs, self.spokes);
        let cs = if self.mirror { [cs[0], -cs[1]] } else { cs };
        rotate(cs, (3 - self.turns) % 3)
    }

    /// A state after the map: fingers moved, valve turned, last action moved.
    pub fn state(self, state: &[f32; STATE_DIM]) -> [f32; STATE_DIM] {
        let mut out = *state;
        let joints: [f32; JOINTS] = core::array::from_fn(|i| state[i]);
        let last: [f32; JOINTS] = core::array::from_fn(|i| state[VALVE_IN_STATE + 2 + i]);
        out[..JOINTS].copy_from_slice(&self.joints(&joints));
        let v = self.angle([state[VALVE_IN_STATE], state[VALVE_IN_STATE + 1]]);
        out[VALVE_IN_STATE..VALVE_IN_STATE + 2].copy_from_slice(&v);
        out[VALVE_IN_STATE + 2..].copy_from_slice(&self.joints(&last));
        out
    }

    /// A goal (cos θ_g, sin θ_g) after the map.
    pub fn goal(self, goal: &[f32; GOAL_DIM]) -> [f32; GOAL_DIM] {
        self.angle(*goal)
    }
}

/// (cos θ, sin θ) turned by +120° `k` times.
fn rotate([c0, s0]: [f32; 2], k: u8) -> [f32; 2] {
    // cos and sin of ±120°, exact in f32 to half an ulp.
    let (c, s) = match k % 3 {
        0 => return [c0, s0],
        1 => (-0.5f32, 0.866_025_4f32),
        _ => (-0.5f32, -0.866_025_4f32),
    };
    [c * c0 - s * s0, s * c0 + c * s0]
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

    /// Mapping an observation's inputs (fingers moved, base joints negated under the mirror,
    /// valve and goal mapped) and then building its rows gives the mapped rows; three turns
    /// are none, two mirrors are none, and the six maps are distinct.
    #[test]
    fn a_claw_symmetry_commutes_with_building_the_observation() {
        let o = ObservationInput {
            joints: core::array::from_fn(|i| 0.1 * i as f64 - 0.4),
            valve: 2.7,
            last_action: core::array::from_fn(|i| 0.05 * i as f32 - 0.3),
            goal: -1.9,
        };
        let with_spokes = ClawSymmetry::ALL.iter().flat_map(|s| (0..3).map(|j| s.with_spokes(j)));
        for sym in with_spokes.clone() {
            let moved = ObservationInput {
                joints: sym.joints(&o.joints),
                valve: sym.valve(o.valve),
                last_action: sym.joints(&o.last_action),
                goal: sym.valve(o.goal),
            };
            for (a, b) in sym.state(&o.state()).iter().zip(moved.state()) {
                assert!((a - b).abs() < 1e-6, "{sym:?}: {a} vs {b}");
            }
            for (a, b) in sym.goal(&o.goal()).iter().zip(moved.goal()) {
                assert!((a - b).abs() < 1e-6, "{sym:?}: {a} vs {b}");
            }
        }
        // Finger 0 of the −120° turn is finger 2 of the original.
        assert_eq!(ClawSymmetry::turn(1).joints(&o.joints)[..3], o.joints[6..]);
        // The mirror: finger 0 is finger 1 with its base negated, finger 2 keeps its place.
        let m = ClawSymmetry::mirror().joints(&o.joints);
        assert_eq!(m[..3], [-o.joints[3], o.joints[4], o.joints[5]]);
        assert_eq!(m[6..], [-o.joints[6], o.joints[7], o.joints[8]]);
        assert_eq!(ClawSymmetry::mirror().valve(0.4), -0.4);
        let s = o.state();
        let close = |a: [f32; STATE_DIM], b: [f32; STATE_DIM]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6);
        let turn = |s: [f32; STATE_DIM]| ClawSymmetry::turn(1).state(&s);
        assert!(close(turn(turn(turn(s))), s));
        let mirror = |s: [f32; STATE_DIM]| ClawSymmetry::mirror().state(&s);
        assert!(close(mirror(mirror(s)), s));
        // Mirror then turn is the composition of the two.
        assert!(close(ClawSymmetry::new(1, true).state(&s), turn(mirror(s))));
        for (i, a) in ClawSymmetry::ALL.iter().enumerate() {
            for b in &ClawSymmetry::ALL[i + 1..] {
                assert!(!close(a.state(&s), b.state(&s)), "{a:?} and {b:?} agree");
            }
        }
        assert_eq!(ClawSymmetry::turn(4), ClawSymmetry::turn(1));
        // A spoke shift turns the valve and the goal by +120° and leaves the fingers, the last
        // action and the goal as seen from the valve alone; three shifts are none.
        let spoke = ClawSymmetry::default().with_spokes(1);
        let shifted = spoke.state(&s);
        assert_eq!(shifted[..JOINTS], s[..JOINTS]);
        assert_eq!(shifted[VALVE_IN_STATE + 2..], s[VALVE_IN_STATE + 2..]);
        let v = shifted[VALVE_IN_STATE + 1].atan2(shifted[VALVE_IN_STATE]) as f64;
        assert!(wrap_angle(v - o.valve - 2.0 * PI / 3.0).abs() < 1e-6);
        let rel = |s: &[f32; STATE_DIM], g: &[f32; GOAL_DIM]| {
            let mut x = [0f32; STATE_DIM + GOAL_DIM + 2];
            ActorInput::Relative.write(s, g, &mut x);
            [x[STATE_DIM + GOAL_DIM], x[STATE_DIM + GOAL_DIM + 1]]
        };
        let (a, b) = (rel(&s, &o.goal()), rel(&shifted, &spoke.goal(&o.goal())));
        assert!((a[0] - b[0]).abs() < 1e-6 && (a[1] - b[1]).abs() < 1e-6);
        let spoke3 = |s: [f32; STATE_DIM]| spoke.state(&spoke.state(&spoke.state(&s)));
        assert!(close(spoke3(s), s));
        let all: Vec<ClawSymmetry> = with_spokes.collect();
        for (i, a) in all.iter().enumerate() {
            for b in &all[i + 1..] {
                assert!(!close(a.state(&s), b.state(&s)), "{a:?} and {b:?} agree");
            }
        }
    }

    /// The relative input is the goal's angle less the valve's, as a unit vector; both
    /// inputs start with the state and the goal; each layout names one input.
    #[test]
    fn the_actor_input_adds_the_goal_seen_from_the_valve() {
        for (valve, goal) in [(0.3, 2.9), (-3.0, 3.0), (1.0, 1.0), (2.0, -2.5)] {
            let o = ObservationInput {
                joints: [0.1; JOINTS],
                valve,
                last_action: [0.0; JOINTS],
                goal,
            };
            let mut row = [9f32; MAX_ACTOR_INPUT];
            ActorInput::Relative.write(&o.state(), &o.goal(), &mut row);
            assert_eq!(&row[..STATE_DIM], &o.state());
            assert_eq!(&row[STATE_DIM..STATE_DIM + GOAL_DIM], &o.goal());
            let d = wrap_angle(goal - valve);
            assert!((f64::from(row[22]) - d.cos()).abs() < 1e-6 && (f64::from(row[23]) - d.sin()).abs() < 1e-6);
            let mut row = [9f32; MAX_ACTOR_INPUT];
            ActorInput::Absolute.write(&o.state(), &o.goal(), &mut row);
            assert_eq!(&row[STATE_DIM + GOAL_DIM..], &[9.0, 9.0], "absolute writes 22 values");
        }
        for a in ActorInput::ALL {
            assert_eq!(ActorInput::from_layout(a.layout()), Some(a));
            assert!(a.width() <= MAX_ACTOR_INPUT);
        }
        assert_eq!(ActorInput::from_layout("dclaw-state21-v9"), None);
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
