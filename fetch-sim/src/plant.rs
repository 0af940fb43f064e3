//! The whole Fetch plant: the grip and fingers of [`crate::gripper`] and a block that the
//! fingers push, rest on and grasp. Quasi-static contact: a finger whose box overlaps the
//! block's pushes it in the table's plane ([`crate::planar`]: along the separating axis of
//! least overlap, turning it about the vertical as the table's friction allows and dragging
//! it sideways with the finger as their friction allows), the block's top holds the
//! fingertips up, and two fingers closing on its sides hold it. The block slides only while
//! pushed (the table's friction, μ = 1 on a 2 kg block, stops one pushed at 0.4 m/s in about
//! 40 ms, one action) and never tilts; the arm is a point at the grip (no reach limit, no
//! links to collide). [`replay`] runs MuJoCo's recorded actions through it, which is how
//! `PERF.md`'s fidelity figures are measured: pushes within the 1 cm, grasps all
//! matched, impacts (the `knock` episodes, the block tipped over) not followed.

use crate::gripper::{Fingers, Grip, Weld};
use crate::planar;
use crate::task::{Scene, ACTION_DIM, PHYSICS_DT, SUBSTEPS};
use crate::traces::TraceEpisode;

/// Half the block's side, m (`object0`: a 5 cm cube).
pub const BLOCK_HALF: f64 = 0.025;
/// How far the resting block sinks into what holds it up, m: MuJoCo's soft contact settles
/// it 0.3 mm into the table top ([`crate::task::BLOCK_REST_HEIGHT`] against the table top
/// plus half the block).
pub const BLOCK_SINK: f64 = crate::gripper::TABLE_TOP + BLOCK_HALF - crate::task::BLOCK_REST_HEIGHT;
/// A finger box's half extents in the world (x, y, z), m: the model's 0.0385 × 0.007 × 0.0135
/// box, turned with the gripper (its x axis points down).
pub const FINGER_HALF: [f64; 3] = [0.0135, 0.007, 0.0385];
/// How far a closed finger box's centre sits beside the grip site, m: the finger body's
/// 0.0159 less the geom's 0.008 inward offset.
pub const FINGER_CENTRE_Y: f64 = 0.0159 - 0.008;
/// How far above the grip site the finger boxes are centred, m.
pub const FINGER_CENTRE_Z: f64 = 0.02;
/// Gravity, m/s².
const GRAVITY: f64 = 9.81;

/// The block.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Block {
    /// Centre, m.
    pub pos: [f64; 3],
    /// Vertical velocity while falling, m/s.
    pub vz: f64,
    /// Turn about the vertical, rad (pushes off its centre turn it; nothing tilts it).
    pub yaw: f64,
    /// While grasped: its centre less the grip's.
    pub held: Option<[f64; 3]>,
}

/// The scene's state: grip, fingers (left, right, as the traces order them) and block.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plant {
    /// Which scene: Push holds the fingers closed.
    pub scene: Scene,
    /// The weld that drives the grip.
    pub weld: Weld,
    /// The grip site.
    pub grip: Grip,
    /// The finger joints (left, right).
    pub fingers: Fingers,
    /// The block.
    pub block: Block,
    /// Whether each finger (left, right) touched the block in the last physics step.
    pub touch: [bool; 2],
}

impl Plant {
    /// At rest: the grip at `grip`, the fingers at `fingers` (left, right), the block at
    /// `block`.
    pub fn new(scene: Scene, grip: [f64; 3], fingers: [f64; 2], block: [f64; 3]) -> Plant {
        Plant {
            scene,
            weld: Weld::fetch(),
            grip: Grip::at_rest(grip),
            fingers: Fingers::at_rest(fingers),
            block: Block {
                pos: block,
                vz: 0.0,
                yaw: 0.0,
                held: None,
            },
            touch: [false; 2],
        }
    }

    /// One action (Δx, Δy, Δz, gripper), [`SUBSTEPS`] physics steps.
    pub fn step(&mut self, action: [f64; ACTION_DIM]) {
        let target = self.grip.target([action[0], action[1], action[2]]);
        let g = match self.scene {
            Scene::Push => 0.0,
            Scene::PickAndPlace => action[3],
        };
        let ctrl = self.fingers.setpoints(g);
        for _ in 0..SUBSTEPS {
            self.substep(&target, &ctrl, g);
        }
    }

    /// A finger box's centre (0 left, 1 right), m.
    fn finger_centre(&self, k: usize) -> [f64; 3] {
        let p = self.grip.pos;
        [
            p[0],
            p[1] + side(k) * (FINGER_CENTRE_Y + self.fingers.q[k]),
            p[2] + FINGER_CENTRE_Z,
        ]
    }

    fn substep(&mut self, target: &[f64; 3], ctrl: &[f64; 2], g: f64) {
        let before: [[f64; 3]; 2] = core::array::from_fn(|k| self.finger_centre(k));
        let table = crate::gripper::table_under(self.grip.pos);
        self.grip.substep(&self.weld, target, table);
        // Fingers: the block between them holds each open at least to its side.
        let least = match self.block.held {
            Some(_) => core::array::from_fn(|k| self.opening_to_block(k)),
            None => [0.0; 2],
        };
        self.fingers.substep(ctrl, least);
        if let Some(offset) = self.block.held {
            if g > 0.0 {
                self.block.held = None;
            } else {
                self.block.pos = core::array::from_fn(|k| self.grip.pos[k] + offset[k]);
                self.touch = [true; 2];
                return;
            }
        }
        self.fall();
        self.touch = [false; 2];
        for (k, was) in before.iter().enumerate() {
            let c = self.finger_centre(k);
            let dz = self.block.pos[2] - c[2];
            let pen_z = FINGER_HALF[2] + BLOCK_HALF - dz.abs();
            let b = [self.block.pos[0], self.block.pos[1]];
            let Some(o) = planar::overlap(
                [c[0], c[1]],
                [FINGER_HALF[0], FINGER_HALF[1]],
                b,
                BLOCK_HALF,
                self.block.yaw,
            ) else {
                continue;
            };
            if pen_z <= 0.0 {
                continue;
            }
            self.touch[k] = true;
            if pen_z < o.depth && dz < 0.0 {
                // From above: the block holds the fingertips up. (Dragging it along by
                // friction as well changed the push figures by less than their spread.)
                let top = self.block.pos[2] + BLOCK_HALF;
                self.grip.stand_on(top);
            } else {
                let moved = [c[0] - was[0], c[1] - was[1]];
                let (slide, turn) = planar::push(&o, b, moved);
                self.block.pos[0] += slide[0];
                self.block.pos[1] += slide[1];
                self.block.yaw += turn;
            }
        }
        // Both fingers on its sides and closing: grasped.
        if self.scene == Scene::PickAndPlace && self.touch == [true; 2] && g < 0.0 {
            // Their inner faces on its sides, not a fingertip on its top.
            let between = (0..2).all(|k| (self.fingers.q[k] - self.opening_to_block(k)).abs() < 0.004);
            if between {
                self.block.held = Some(core::array::from_fn(|i| self.block.pos[i] - self.grip.pos[i]));
            }
        }
    }

    /// How far finger `k` must be open for its inner face to meet the block's side, m.
    fn opening_to_block(&self, k: usize) -> f64 {
        let inner = FINGER_CENTRE_Y - FINGER_HALF[1];
        side(k) * (self.block.pos[1] - self.grip.pos[1]) + BLOCK_HALF - inner
    }

    /// A block in the air falls; it lands on the table, or on the floor beside it.
    fn fall(&mut self) {
        let rest = crate::gripper::table_under(self.block.pos).max(0.0) + BLOCK_HALF - BLOCK_SINK;
        if self.block.pos[2] > rest + 1e-9 || self.block.vz > 0.0 {
            self.block.vz -= GRAVITY * PHYSICS_DT;
            self.block.pos[2] += self.block.vz * PHYSICS_DT;
        }
        if self.block.pos[2] <= rest {
            self.block.pos[2] = rest;
            self.block.vz = 0.0;
        }
    }
}

/// One recorded episode replayed open loop: each of MuJoCo's actions sent to a plant started
/// where MuJoCo's episode started.
#[derive(Debug, Clone, PartialEq)]
pub struct Replay {
    /// The grip after each action, m.
    pub grip: Vec<[f64; 3]>,
    /// The block after each action, m.
    pub block: Vec<[f64; 3]>,
    /// Whether the plant held the block off the table (the traces' grasp detector's rule:
    /// both fingers on it and 2 cm or more above its start, at one step at least).
    pub lifted_in_grasp: bool,
}

/// Replays `e` open loop.
pub fn replay(e: &TraceEpisode) -> Replay {
    let s0 = &e.steps[0];
    let mut p = Plant::new(e.scene, s0.grip, s0.fingers, s0.block);
    let (mut grip, mut block, mut lifted) = (Vec::new(), Vec::new(), false);
    for s in &e.steps[..e.steps.len() - 1] {
        if let Some(a) = s.action {
            p.step(a);
        }
        grip.push(p.grip.pos);
        block.push(p.block.pos);
        lifted |= p.touch == [true; 2] && p.block.pos[2] >= s0.block[2] + 0.02;
    }
    Replay {
        grip,
        block,
        lifted_in_grasp: lifted,
    }
}

/// How far a plant's replays land from MuJoCo's over a set of episodes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fidelity {
    /// Episodes compared.
    pub episodes: usize,
    /// RMS of the grip's position error over every step, m.
    pub grip_rms: f64,
    /// RMS of the block's position error over every step, m.
    pub block_rms: f64,
    /// The median over episodes of each episode's block RMS, m.
    pub block_rms_median: f64,
    /// Episodes where the plant's grasp-and-lift verdict equals MuJoCo's.
    pub grasp_agreement: usize,
}

/// Replays every episode of `eps` and compares.
pub fn fidelity<'a>(eps: impl IntoIterator<Item = &'a TraceEpisode>) -> Fidelity {
    let (mut n, mut gsq, mut bsq, mut steps, mut agree) = (0, 0.0, 0.0, 0usize, 0);
    let mut per_episode = Vec::new();
    for e in eps {
        let r = replay(e);
        let mut ep_sq = 0.0;
        for (t, s) in e.steps[1..].iter().enumerate() {
            gsq += dist2(r.grip[t], s.grip);
            let b = dist2(r.block[t], s.block);
            bsq += b;
            ep_sq += b;
        }
        steps += r.grip.len();
        per_episode.push((ep_sq / r.grip.len() as f64).sqrt());
        agree += usize::from(r.lifted_in_grasp == e.lifted_in_grasp());
        n += 1;
    }
    per_episode.sort_by(f64::total_cmp);
    let steps = steps.max(1) as f64;
    Fidelity {
        episodes: n,
        grip_rms: (gsq / steps).sqrt(),
        block_rms: (bsq / steps).sqrt(),
        block_rms_median: per_episode.get(n / 2).copied().unwrap_or(0.0),
        grasp_agreement: agree,
    }
}

/// Which way finger `k` (0 left, 1 right) sits from the grip along y: the left finger's
/// slide opens toward −y, the right one's toward +y.
fn side(k: usize) -> f64 {
    if k == 0 {
        -1.0
    } else {
        1.0
    }
}

fn dist2(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gripper::FINGERTIP_BELOW_GRIP;
    use crate::traces;

    fn resting(scene: Scene) -> Plant {
        let b = [1.3, 0.75, Scene::Push.block_height()];
        Plant::new(scene, [1.3, 0.65, b[2]], [0.0; 2], b)
    }

    #[test]
    fn a_closed_gripper_pushes_the_block_and_leaves_it_where_it_stops() {
        let mut p = resting(Scene::Push);
        for _ in 0..8 {
            p.step([0.0, 1.0, 0.0, 0.0]);
        }
        let pushed = p.block.pos;
        assert!(pushed[1] > 0.76, "{pushed:?}");
        // The grip's side face leads the block's: they stay in contact while pushing.
        assert!((pushed[1] - BLOCK_HALF) - (p.grip.pos[1] + FINGER_CENTRE_Y + FINGER_HALF[1]) < 1e-9);
        // Reversed, the grip coasts on for part of a step, then leaves the block behind.
        p.step([0.0, -1.0, 0.0, 0.0]);
        let left = p.block.pos;
        assert!(left[1] - pushed[1] < 0.01, "{left:?}");
        for _ in 0..3 {
            p.step([0.0, -1.0, 0.0, 0.0]);
        }
        assert_eq!(p.block.pos, left, "pulled back, the grip leaves it");
        assert!((p.block.pos[2] - Scene::Push.block_height()).abs() < 1e-12);
    }

    #[test]
    fn the_block_holds_the_fingertips_up_from_above() {
        let mut p = resting(Scene::Push);
        p.grip = Grip::at_rest([1.3, 0.75, 0.5]);
        for _ in 0..10 {
            p.step([0.0, 0.0, -1.0, 0.0]);
        }
        let top = p.block.pos[2] + BLOCK_HALF;
        assert!(
            (p.grip.pos[2] - FINGERTIP_BELOW_GRIP - top).abs() < 2e-3,
            "{:?}",
            p.grip.pos
        );
        assert_eq!(p.block.pos[..2], [1.3, 0.75]);
    }

    #[test]
    fn open_fingers_close_on_the_block_lift_it_and_let_it_fall_when_opened() {
        let mut p = resting(Scene::PickAndPlace);
        p.grip = Grip::at_rest([1.3, 0.75, 0.55]);
        p.fingers = Fingers::at_rest([0.05; 2]);
        for _ in 0..6 {
            p.step([0.0, 0.0, -1.0, 1.0]);
        }
        for _ in 0..3 {
            p.step([0.0, 0.0, 0.0, -1.0]);
        }
        assert!(p.block.held.is_some(), "{p:?}");
        let inner = FINGER_CENTRE_Y - FINGER_HALF[1];
        assert!(
            p.fingers.q.iter().all(|&q| (q + inner - BLOCK_HALF).abs() < 2e-3),
            "{:?}",
            p.fingers
        );
        for _ in 0..4 {
            p.step([0.0, 0.0, 1.0, -1.0]);
        }
        assert!(p.block.pos[2] > 0.5, "lifted: {:?}", p.block.pos);
        for _ in 0..10 {
            p.step([0.0, 0.0, 0.0, 1.0]);
        }
        assert!(p.block.held.is_none());
        assert!(
            (p.block.pos[2] - Scene::Push.block_height()).abs() < 1e-9,
            "{:?}",
            p.block.pos
        );
    }

    /// The figures `PERF.md` reports, and a guard that they do not get worse unnoticed, on
    /// all three trace sets: the scripted picker's grasp verdicts (measured 20 of 20 on each,
    /// the issue asks 95 %) and the block's error under it (10.2, 9.3 and 10.5 mm RMS), and
    /// the block's error under the scripted pusher over every step (8.9, 9.9 and 7.7 mm; the
    /// issue asks 10 mm). The `knock` episodes (the block tipped over at speed) are not
    /// followed: 55, 44 and 50 mm, median episode; they are guarded only against getting worse.
    #[test]
    fn replays_of_mujocos_scripted_episodes() {
        for path in traces::ALL_SETS {
            let eps = traces::read(path).unwrap();
            let of =
                |scene: Scene, source: &str| fidelity(eps.iter().filter(|e| e.scene == scene && e.source == source));
            let pick = of(Scene::PickAndPlace, "pick");
            let push = of(Scene::Push, "push");
            let knock = of(Scene::Push, "knock");
            assert_eq!((pick.episodes, push.episodes, knock.episodes), (20, 20, 20));
            assert!(pick.grasp_agreement >= 19, "{path}: {pick:?}");
            assert!(pick.block_rms < 0.011, "{path}: {pick:?}");
            assert!(push.block_rms <= 0.010, "{path}: {push:?}");
            assert!(knock.block_rms_median < 0.06, "{path}: {knock:?}");
        }
    }

    /// The `press` sets, the learners' regime (the fingertips pressed on the table, wandering
    /// over it and past its edges): far from the scripted figures, and guarded only against
    /// getting worse. Measured grip / block RMS, mm: Push 61.1 / 25.0 (development set) and
    /// 56.2 / 36.1 (held out); Pick & Place 60.9 / 68.8 and 54.3 / 76.4 (`PERF.md`).
    #[test]
    fn replays_of_mujocos_pressing_episodes() {
        for path in traces::PRESS_SETS {
            let eps = traces::read(path).unwrap();
            for (scene, block_limit) in [(Scene::Push, 0.042), (Scene::PickAndPlace, 0.088)] {
                let f = fidelity(eps.iter().filter(|e| e.scene == scene && e.source == "press"));
                assert_eq!(f.episodes, 20, "{path}: {scene:?}");
                assert!(f.grip_rms < 0.070, "{path}: {scene:?} {f:?}");
                assert!(f.block_rms < block_limit, "{path}: {scene:?} {f:?}");
            }
        }
    }
}
