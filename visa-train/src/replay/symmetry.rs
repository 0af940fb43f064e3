//! The claw's turn symmetry, a training augmentation (`train`'s default; `--no-symmetry`).
//!
//! The three fingers are identical and mounted 120° apart, and the valve's three spokes are
//! 120° apart, so turning everything by −120° (finger 2 where finger 0 was, 0 where 1 was,
//! 1 where 2 was, and the valve at θ − 2π/3) gives the same scene seen from another side.
//! Kinematically exact up to the model's rounded mounting angles (0.52 and 2.6 rad for π/6
//! and 5π/6: up to 4 mm at the fingertips, `tests/symmetry.rs`). The dynamics are not exactly
//! symmetric: over one control step the valve's motion in a turned scene differs from the
//! turned motion of the original by a few mrad typically and up to about 0.1 rad in hard
//! contact, so a turned transition is one a claw with slightly different contacts could have
//! made. The map acts on the contract's rows (states, goals, actions).
//!
//! The claw's mirror and the valve's spoke shifts were measured as augmentations too and did
//! not help (`results/main-job/summary.md`); they were removed.

use visa_runtime::contract::{GOAL_DIM, JOINTS, STATE_DIM, VALVE_IN_STATE};

/// `k` turns of the whole scene by −120° about the valve axis, k = 0, 1, 2.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ClawTurn {
    turns: u8,
}

impl ClawTurn {
    /// The three: none, one and two turns.
    pub const ALL: [ClawTurn; 3] = [ClawTurn::new(0), ClawTurn::new(1), ClawTurn::new(2)];

    /// `k` turns of −120° (taken mod 3).
    pub const fn new(k: usize) -> ClawTurn {
        ClawTurn { turns: (k % 3) as u8 }
    }

    /// How far the turn turns the scene, rad.
    pub fn radians(self) -> f64 {
        -2.0 * std::f64::consts::PI / 3.0 * self.turns as f64
    }

    /// A valve (or goal) angle after the turn, rad.
    pub fn valve(self, theta: f64) -> f64 {
        theta + self.radians()
    }

    /// Per-finger values (joint angles, actions) after the turn: finger f gets the values of
    /// finger f − k (mod 3), the finger whose place it now occupies.
    pub fn joints<T: Copy>(self, x: &[T; JOINTS]) -> [T; JOINTS] {
        let k = self.turns as usize;
        core::array::from_fn(|i| x[((i / 3 + 3 - k) % 3) * 3 + i % 3])
    }

    /// A (cos θ, sin θ) pair after the turn.
    pub fn angle(self, cs: [f32; 2]) -> [f32; 2] {
        rotate(cs, (3 - self.turns) % 3)
    }

    /// A state after the turn: fingers moved, valve turned, last action moved.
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

    /// A goal (cos θ_g, sin θ_g) after the turn.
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

#[cfg(test)]
mod tests {
    use super::*;
    use visa_runtime::contract::ObservationInput;

    /// Turning an observation's inputs (fingers moved, valve and goal turned) and then
    /// building its rows gives the turned rows; three turns are none, and the three differ.
    #[test]
    fn a_turn_commutes_with_building_the_observation() {
        let o = ObservationInput {
            joints: core::array::from_fn(|i| 0.1 * i as f64 - 0.4),
            valve: 2.7,
            last_action: core::array::from_fn(|i| 0.05 * i as f32 - 0.3),
            goal: -1.9,
        };
        for sym in ClawTurn::ALL {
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
        assert_eq!(ClawTurn::new(1).joints(&o.joints)[..3], o.joints[6..]);
        let s = o.state();
        let close = |a: [f32; STATE_DIM], b: [f32; STATE_DIM]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6);
        let turn = |s: [f32; STATE_DIM]| ClawTurn::new(1).state(&s);
        assert!(close(turn(turn(turn(s))), s));
        for (i, a) in ClawTurn::ALL.iter().enumerate() {
            for b in &ClawTurn::ALL[i + 1..] {
                assert!(!close(a.state(&s), b.state(&s)), "{a:?} and {b:?} agree");
            }
        }
        assert_eq!(ClawTurn::new(4), ClawTurn::new(1));
    }
}
