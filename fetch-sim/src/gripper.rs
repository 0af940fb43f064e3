//! The grip under gymnasium-robotics' mocap weld: the first piece of a Fetch plant.
//!
//! How gymnasium-robotics drives it: before every action the mocap body is put back on the
//! gripper link, then moved by Δ = 0.05·a, and 20 physics steps of 2 ms follow while the weld
//! (`solref="0.02 1"`, `solimp="0.9 0.95 0.001"`) pulls the link toward it. The target is
//! reset to where the grip got to, so whatever part of Δ a step does not cover is lost, and
//! the velocity the arm has at the end of a step carries into the next.
//!
//! The model here: the grip as a point whose acceleration is what MuJoCo's soft constraint
//! gives it, the arm's own dynamics left out. MuJoCo (the "solref" section of its docs): the
//! constrained acceleration is a = (1 − d)·a₀ + d·a_ref with a_ref = −b·v − k·r,
//! b = 2/(d_max·τ) and k = d/(d_max²·τ²·ζ²), for time constant τ, damping ratio ζ and
//! impedance d (`solimp`; d = d_max = 0.95 once the error passes its 1 mm width). Dropping
//! the unconstrained a₀'s 5 % share leaves a = −(2/τ)·v − r/(τ·ζ)²: a critically damped
//! spring of ω = 1/(τ·ζ) = 50 rad/s, whatever d is. These are the model file's numbers, not
//! fitted ones. From rest, one step of T = 40 ms covers 1 − e^{−ωT}(1 + ωT) ≈ 59 % of Δ.
//! Measured against MuJoCo over the first four actions of every scripted episode (the arm in
//! free motion, no contact yet): 2.9 / 1.5 / 1.2 mm RMS (x, y, z) on the shipped traces,
//! 2.6 / 1.7 / 1.4 mm on the held-out set (`PERF.md`).
//!
//!
//! The fingers ([`Fingers`]) are the model's two slide joints under its position actuators
//! (kp 30000, `ctrlrange` 0–0.2), which gymnasium-robotics commands relative to where they
//! are: ctrl = q + g for gripper command g, set once an action. Each finger moves its body's
//! 4 kg plus the joint's armature of 100 against the joint's damping of 1000, within the
//! joint's range of 0–0.05 m. Again the model file's numbers: 4.1 / 2.4 mm RMS (left, right)
//! against MuJoCo until a finger first touches the block, 4.5 / 5.3 mm on the held-out set
//! (`PERF.md`).
//!
//! Not modelled yet, and what it costs over whole episodes: the arm's reach and its links'
//! collisions with the table's far edge (MuJoCo's grip stops there while ours flies on), the
//! palm's mesh touching the block.

use crate::task::{ACTION_SCALE, PHYSICS_DT, SUBSTEPS};

/// The table's top, m (the scenes' `table0`: a 0.5 × 0.7 m box centred at (1.3, 0.75) whose
/// top is 0.4 m high).
pub const TABLE_TOP: f64 = 0.4;
/// The table top's extent in x and y, m.
pub const TABLE_X: (f64, f64) = (1.05, 1.55);
/// See [`TABLE_X`].
pub const TABLE_Y: (f64, f64) = (0.4, 1.1);
/// How far the fingertips reach below the grip site, m: the finger boxes (half-height
/// 0.0385 m along the gripper's x axis, which points down) are centred on the gripper link,
/// 0.02 m above the grip site.
pub const FINGERTIP_BELOW_GRIP: f64 = 0.0385 - 0.02;

/// The mocap weld, as the acceleration it gives the grip.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Weld {
    /// Natural frequency, rad/s.
    pub omega: f64,
    /// Damping ratio.
    pub zeta: f64,
}

impl Weld {
    /// The weld of MuJoCo's `solref = (timeconst, dampratio)` once its impedance has
    /// reached `solimp`'s d_max (which cancels).
    pub fn from_solref(timeconst: f64, dampratio: f64) -> Weld {
        Weld {
            omega: 1.0 / (timeconst * dampratio),
            zeta: dampratio,
        }
    }

    /// The Fetch scenes' weld (`shared.xml`: solref 0.02 1).
    pub fn fetch() -> Weld {
        Weld::from_solref(0.02, 1.0)
    }
}

/// The grip site's state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grip {
    /// Position, m.
    pub pos: [f64; 3],
    /// Velocity, m/s.
    pub vel: [f64; 3],
}

impl Grip {
    /// At rest at `pos`.
    pub fn at_rest(pos: [f64; 3]) -> Grip {
        Grip { pos, vel: [0.0; 3] }
    }

    /// The weld's target for an action's `delta`: the grip's position plus
    /// `ACTION_SCALE · delta` (the mocap is put back on the gripper first).
    pub fn target(&self, delta: [f64; 3]) -> [f64; 3] {
        core::array::from_fn(|k| self.pos[k] + ACTION_SCALE * delta[k])
    }

    /// One physics step of [`PHYSICS_DT`] toward `target`, semi-implicit Euler as MuJoCo
    /// integrates; the fingertips stop on `floor` (the height under them, m).
    pub fn substep(&mut self, weld: &Weld, target: &[f64; 3], floor: f64) {
        let (w2, c) = (weld.omega * weld.omega, 2.0 * weld.zeta * weld.omega);
        for ((p, v), t) in self.pos.iter_mut().zip(&mut self.vel).zip(target) {
            *v += PHYSICS_DT * (w2 * (t - *p) - c * *v);
            *p += PHYSICS_DT * *v;
        }
        self.stand_on(floor);
    }

    /// Keeps the fingertips at or above `floor`, m: no lower, and not moving down.
    pub fn stand_on(&mut self, floor: f64) {
        if self.pos[2] - FINGERTIP_BELOW_GRIP < floor {
            self.pos[2] = floor + FINGERTIP_BELOW_GRIP;
            self.vel[2] = self.vel[2].max(0.0);
        }
    }

    /// One action's worth of physics with nothing but the table in the way: the target held
    /// for [`SUBSTEPS`] physics steps.
    pub fn step(&mut self, weld: &Weld, delta: [f64; 3]) {
        let target = self.target(delta);
        for _ in 0..SUBSTEPS {
            let floor = table_under(self.pos);
            self.substep(weld, &target, floor);
        }
    }
}

/// The height of the table's top under `p` (m), or far below where `p` is off the table.
pub fn table_under(p: [f64; 3]) -> f64 {
    let over = (TABLE_X.0..TABLE_X.1).contains(&p[0]) && (TABLE_Y.0..TABLE_Y.1).contains(&p[1]);
    if over {
        TABLE_TOP
    } else {
        f64::NEG_INFINITY
    }
}

/// The Pick & Place gripper's position actuators' gain, N/m.
pub const FINGER_KP: f64 = 30_000.0;
/// The actuators' control range, m.
pub const FINGER_CTRL_RANGE: (f64, f64) = (0.0, 0.2);
/// A finger's inertia along its slide: the body's 4 kg and the joint's armature of 100.
pub const FINGER_INERTIA: f64 = 104.0;
/// The finger joints' damping, N·s/m.
pub const FINGER_DAMPING: f64 = 1000.0;
/// The finger joints' range, m (0 is closed).
pub const FINGER_RANGE: (f64, f64) = (0.0, 0.05);

/// The two finger joints (left, right, as the traces order them), in the scene that moves
/// them (Pick & Place; Push holds them closed).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fingers {
    /// Joint positions, m (0 closed, 0.05 open).
    pub q: [f64; 2],
    /// Joint velocities, m/s.
    pub v: [f64; 2],
}

impl Fingers {
    /// At rest at `q`.
    pub fn at_rest(q: [f64; 2]) -> Fingers {
        Fingers { q, v: [0.0; 2] }
    }

    /// The actuators' setpoints for gripper command `g` (−1 closes, 1 opens): q + g, clipped
    /// to their range, set once an action.
    pub fn setpoints(&self, g: f64) -> [f64; 2] {
        self.q.map(|q| (q + g).clamp(FINGER_CTRL_RANGE.0, FINGER_CTRL_RANGE.1))
    }

    /// One physics step toward `ctrl`, each finger kept at or above its `least` opening (m;
    /// what holds it apart: the block between them, or the joint's range).
    pub fn substep(&mut self, ctrl: &[f64; 2], least: [f64; 2]) {
        for (((q, v), c), lo) in self.q.iter_mut().zip(&mut self.v).zip(ctrl).zip(least) {
            *v += PHYSICS_DT * (FINGER_KP * (c - *q) - FINGER_DAMPING * *v) / FINGER_INERTIA;
            *q += PHYSICS_DT * *v;
            let lo = lo.max(FINGER_RANGE.0);
            if *q < lo || *q > FINGER_RANGE.1 {
                *q = q.clamp(lo, FINGER_RANGE.1);
                *v = 0.0;
            }
        }
    }

    /// One action's worth of physics under gripper command `g` with nothing between the
    /// fingers.
    pub fn step(&mut self, g: f64) {
        let ctrl = self.setpoints(g);
        for _ in 0..SUBSTEPS {
            self.substep(&ctrl, [FINGER_RANGE.0; 2]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::traces;

    #[test]
    fn the_fetch_weld_is_critically_damped_at_50_rad_per_s() {
        let w = Weld::fetch();
        assert!((w.omega - 50.0).abs() < 1e-9 && (w.zeta - 1.0).abs() < 1e-12, "{w:?}");
        // A softer, underdamped constraint: ω = 1/(τ·ζ), the damping term 2/τ.
        let soft = Weld::from_solref(0.04, 0.5);
        assert!((soft.omega - 50.0).abs() < 1e-9 && (2.0 * soft.zeta * soft.omega - 50.0).abs() < 1e-9);
    }

    #[test]
    fn one_step_from_rest_covers_sixty_percent_and_the_rest_is_lost() {
        let mut g = Grip::at_rest([1.3, 0.75, 0.6]);
        g.step(&Weld::fetch(), [1.0, 0.0, 0.0]);
        let covered = (g.pos[0] - 1.3) / ACTION_SCALE;
        assert!((0.55..0.65).contains(&covered), "{covered}");
        assert!(g.vel[0] > 0.0, "the arm is still moving");
        // With no command the grip coasts and settles: its target is where it stands.
        let before = g.pos[0];
        for _ in 0..10 {
            g.step(&Weld::fetch(), [0.0; 3]);
        }
        assert!(g.pos[0] > before && g.pos[0] < 1.3 + ACTION_SCALE);
        assert!(g.vel[0].abs() < 1e-3, "{:?}", g.vel);
    }

    #[test]
    fn the_fingertips_stop_on_the_table_and_not_beside_it() {
        let mut g = Grip::at_rest([1.3, 0.75, 0.45]);
        for _ in 0..10 {
            g.step(&Weld::fetch(), [0.0, 0.0, -1.0]);
        }
        assert_eq!(g.pos[2], TABLE_TOP + FINGERTIP_BELOW_GRIP);
        let mut off = Grip::at_rest([1.6, 0.75, 0.45]);
        for _ in 0..10 {
            off.step(&Weld::fetch(), [0.0, 0.0, -1.0]);
        }
        assert!(off.pos[2] < TABLE_TOP);
    }

    #[test]
    fn fingers_open_within_two_actions_and_close_on_a_negative_command() {
        let mut f = Fingers::at_rest([0.0; 2]);
        f.step(1.0);
        assert!(f.q[0] > 0.03, "{f:?}");
        f.step(1.0);
        assert_eq!(f.q, [FINGER_RANGE.1; 2]);
        for _ in 0..3 {
            f.step(-1.0);
        }
        assert!(f.q.iter().all(|&q| q < 0.005), "{f:?}");
        // No command: the setpoint is where they are, and they stay.
        let mut still = Fingers::at_rest([0.02; 2]);
        still.step(0.0);
        assert_eq!(still.q, [0.02; 2]);
    }

    /// RMS error (left, right), m, of the fingers in every Pick & Place episode up to the
    /// first step where either touches the block.
    fn finger_rms_before_contact(path: &str) -> ([f64; 2], usize) {
        let eps = traces::read(path).unwrap();
        let (mut sq, mut n) = ([0.0; 2], 0usize);
        for e in eps.iter().filter(|e| e.scene == crate::Scene::PickAndPlace) {
            let mut f = Fingers::at_rest(e.steps[0].fingers);
            for t in 0..crate::task::HORIZON {
                if e.steps[t + 1].touch.iter().any(|&c| c) {
                    break;
                }
                f.step(e.steps[t].action.unwrap()[3]);
                for (s, (ours, theirs)) in sq.iter_mut().zip(f.q.iter().zip(&e.steps[t + 1].fingers)) {
                    *s += (ours - theirs).powi(2);
                }
                n += 1;
            }
        }
        (sq.map(|s| (s / n as f64).sqrt()), n)
    }

    /// The fingers from the model file's numbers follow MuJoCo's to 6 mm RMS until they
    /// touch the block, on all three trace sets (measured 3.7 / 2.2 mm on the shipped set,
    /// 4.1 / 4.8 mm on the held-out one, 3.3 / 3.2 mm on the validation set).
    #[test]
    fn free_fingers_match_mujoco_on_every_trace_set() {
        for path in traces::ALL_SETS {
            let (rms, n) = finger_rms_before_contact(path);
            assert!(n > 1000, "{path}: {n} steps");
            assert!(rms.iter().all(|&r| r < 0.006), "{path}: {rms:?} m");
        }
    }

    /// RMS error per axis, m, of the grip over the first `n` actions of every scripted
    /// episode (pushers and picker: the arm moves freely toward the block first).
    fn free_motion_rms(path: &str, n: usize) -> [f64; 3] {
        let eps = traces::read(path).unwrap();
        let (mut sq, mut count) = ([0.0; 3], 0usize);
        for e in eps.iter().filter(|e| e.source != "random") {
            let mut g = Grip::at_rest(e.steps[0].grip);
            for t in 0..n {
                let a = e.steps[t].action.unwrap();
                g.step(&Weld::fetch(), [a[0], a[1], a[2]]);
                for (k, s) in sq.iter_mut().enumerate() {
                    *s += (g.pos[k] - e.steps[t + 1].grip[k]).powi(2);
                }
                count += 1;
            }
        }
        sq.map(|s| (s / count as f64).sqrt())
    }

    /// The weld from the model file's numbers matches MuJoCo's free motion to 3 mm RMS on
    /// each axis, on all three trace sets alike (measured 2.8 / 1.5 / 1.4, 2.5 / 1.7 / 1.5
    /// and 2.5 / 1.5 / 1.4 mm on the shipped, held-out and validation sets).
    #[test]
    fn free_motion_matches_mujoco_on_every_trace_set() {
        for path in traces::ALL_SETS {
            let rms = free_motion_rms(path, 4);
            assert!(rms.iter().all(|&r| r < 0.0031), "{path}: {rms:?} m");
            // And it is the dynamics that match, not a lucky constant: a weld twice as
            // stiff misses by more.
            let eps = traces::read(path).unwrap();
            let e = eps.iter().find(|e| e.source == "pick").unwrap();
            let (mut ours, mut stiff) = (Grip::at_rest(e.steps[0].grip), Grip::at_rest(e.steps[0].grip));
            let two = Weld {
                omega: 2.0 * Weld::fetch().omega,
                ..Weld::fetch()
            };
            let (mut e_ours, mut e_stiff) = (0.0, 0.0);
            for t in 0..4 {
                let a = e.steps[t].action.unwrap();
                ours.step(&Weld::fetch(), [a[0], a[1], a[2]]);
                stiff.step(&two, [a[0], a[1], a[2]]);
                let truth = e.steps[t + 1].grip;
                e_ours += (0..3).map(|k| (ours.pos[k] - truth[k]).powi(2)).sum::<f64>();
                e_stiff += (0..3).map(|k| (stiff.pos[k] - truth[k]).powi(2)).sum::<f64>();
            }
            assert!(e_stiff > 4.0 * e_ours, "{e_stiff} vs {e_ours}");
        }
    }
}
