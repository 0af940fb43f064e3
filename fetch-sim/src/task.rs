//! The Fetch tasks' rules, as gymnasium-robotics 1.4.2 defines them (`envs/fetch/`), and the
//! paper's Hard variants, which the paper describes in one sentence each and this module
//! defines precisely.
//!
//! Every task: a 4-d action in [−1, 1] (Δx, Δy, Δz of the grip, 0.05 m per unit, and the
//! gripper command), 20 physics steps of 2 ms per action (25 Hz), 50 actions an episode, the
//! goal space the block's position, success when the block ends within 0.05 m of the goal.
//! Resets: the block at the initial grip's xy plus U(−0.15, 0.15)², redrawn until it is at
//! least 0.1 m from the grip's xy; the goal at the initial grip plus U(−0.15, 0.15)³ with its
//! height set to the block's resting height, and for Pick & Place raised by U(0, 0.45) half
//! of the time.
//!
//! The Hard variants (ours; the paper: "the block must follow the shortest path" and "must be
//! carried at a height"), both judged on every step of the episode, not only the last:
//! - `fetch-push-hard`: the block's xy must stay within [`CORRIDOR_HALF_WIDTH`] (0.05 m, the
//!   success radius) of the straight segment from its start to the goal's xy.
//! - `fetch-pick-place-hard`: once the block is more than [`ZONE_RADIUS`] (0.05 m) away
//!   horizontally from both its start and the goal (in transit), its height must be within
//!   [`BAND_HALF_HEIGHT`] (0.03 m) of [`CARRY_HEIGHT`] (0.15 m above its resting height): it is
//!   carried, not pushed along the table, nor thrown.
//!
//! Either rule, once broken, fails the episode whatever its end.
//! The rules only judge: they end no episode early and give no reward, so what a learner sees
//! on a Hard variant is what it sees on the plain task, and training on one is training on the
//! other (`visa-train`'s CLI tests check it bit for bit); a Hard result is the plain task's
//! policies judged more strictly.

use std::fmt;
use std::str::FromStr;

use rand::Rng;

/// Physics step, s.
pub const PHYSICS_DT: f64 = 0.002;
/// Physics steps per action.
pub const SUBSTEPS: usize = 20;
/// Actions per episode.
pub const HORIZON: usize = 50;
/// Grip displacement per unit of action, m.
pub const ACTION_SCALE: f64 = 0.05;
/// Success radius, m.
pub const DISTANCE_THRESHOLD: f64 = 0.05;
/// Half the side of the block's xy reset square, and of the goal's reset cube, m.
pub const RANGE: f64 = 0.15;
/// The block starts at least this far from the grip's xy, m.
pub const MIN_BLOCK_GRIP_DISTANCE: f64 = 0.1;
/// Pick & Place goals in the air: with this probability, raised by up to [`MAX_AIR_HEIGHT`].
pub const AIR_PROBABILITY: f64 = 0.5;
/// The highest a Pick & Place goal is raised above the table, m.
pub const MAX_AIR_HEIGHT: f64 = 0.45;
/// Push Hard: how far the block may stray from the start–goal segment, m.
pub const CORRIDOR_HALF_WIDTH: f64 = 0.05;
/// Pick & Place Hard: the carrying height above the block's resting height, m.
pub const CARRY_HEIGHT: f64 = 0.15;
/// Pick & Place Hard: how far from the carrying height the block may be in transit, m.
pub const BAND_HALF_HEIGHT: f64 = 0.03;
/// Pick & Place Hard: within this horizontal distance of its start or of the goal, the block
/// is picking up or putting down, not in transit, m.
pub const ZONE_RADIUS: f64 = 0.05;

/// The block's centre at rest on the table, m: gymnasium's reset height, where MuJoCo's
/// soft contact settles a 5 cm cube on the 0.4 m table top, the same in both scenes.
pub const BLOCK_REST_HEIGHT: f64 = 0.424_699_749_029_993_4;

/// The observation's length (gymnasium-robotics' `observation`).
pub const OBS_DIM: usize = 25;
/// The goal's length (the block's position).
pub const GOAL_DIM: usize = 3;
/// The action's length.
pub const ACTION_DIM: usize = 4;

/// Where each quantity sits in the observation: grip position, block position, block minus
/// grip, the two finger joints (right, left), the block's XYZ Euler angles, the block's
/// velocity relative to the grip, the block's angular velocity, the grip's velocity, the
/// fingers' velocities. Velocities are per step (multiplied by 0.04 s), as gymnasium's are.
pub mod obs {
    use core::ops::Range;
    /// Grip position, m.
    pub const GRIP_POS: Range<usize> = 0..3;
    /// Block position, m.
    pub const BLOCK_POS: Range<usize> = 3..6;
    /// Block minus grip, m.
    pub const BLOCK_REL_POS: Range<usize> = 6..9;
    /// Finger joints, m.
    pub const FINGERS: Range<usize> = 9..11;
    /// Block orientation, XYZ Euler, rad.
    pub const BLOCK_ROT: Range<usize> = 11..14;
    /// Block velocity relative to the grip, m per step.
    pub const BLOCK_REL_VEL: Range<usize> = 14..17;
    /// Block angular velocity, rad per step.
    pub const BLOCK_ANG_VEL: Range<usize> = 17..20;
    /// Grip velocity, m per step.
    pub const GRIP_VEL: Range<usize> = 20..23;
    /// Finger velocities, m per step.
    pub const FINGER_VEL: Range<usize> = 23..25;
}

/// The two scenes, which differ in the grip's start and whether the gripper moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Scene {
    /// `FetchPush-v4`: the gripper is held closed.
    Push,
    /// `FetchPickAndPlace-v4`: the gripper opens and closes; the grip starts 0.2 m higher.
    PickAndPlace,
}

impl Scene {
    /// The grip site's position after the scene's set-up (resets start within 0.03 mm of it;
    /// the draws are centred on it), m, as
    /// gymnasium-robotics 1.4.2 on MuJoCo 3.3.7 computes it.
    pub fn initial_grip(self) -> [f64; 3] {
        match self {
            Scene::Push => [1.345_540_63, 0.749_024_34, 0.413_616_71],
            Scene::PickAndPlace => [1.341_935_02, 0.749_101_05, 0.534_723_96],
        }
    }

    /// The block's resting height (its centre on the table), m.
    pub fn block_height(self) -> f64 {
        BLOCK_REST_HEIGHT
    }
}

/// The tasks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FetchTask {
    /// Push the block to a goal on the table.
    Push,
    /// Push it there along the straight line.
    PushHard,
    /// Move it to a goal on the table or in the air.
    PickPlace,
    /// Carry it there at the carrying height.
    PickPlaceHard,
}

impl FetchTask {
    /// Every task.
    pub const ALL: [FetchTask; 4] = [
        FetchTask::Push,
        FetchTask::PushHard,
        FetchTask::PickPlace,
        FetchTask::PickPlaceHard,
    ];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            FetchTask::Push => "fetch-push",
            FetchTask::PushHard => "fetch-push-hard",
            FetchTask::PickPlace => "fetch-pick-place",
            FetchTask::PickPlaceHard => "fetch-pick-place-hard",
        }
    }

    /// The scene it is played in.
    pub fn scene(self) -> Scene {
        match self {
            FetchTask::Push | FetchTask::PushHard => Scene::Push,
            FetchTask::PickPlace | FetchTask::PickPlaceHard => Scene::PickAndPlace,
        }
    }

    /// Draws an episode's start: the block's xy and the goal.
    pub fn draw_reset<R: Rng + ?Sized>(self, rng: &mut R) -> Reset {
        let scene = self.scene();
        let g = scene.initial_grip();
        let block_xy = loop {
            let xy = [
                g[0] + rng.random_range(-RANGE..RANGE),
                g[1] + rng.random_range(-RANGE..RANGE),
            ];
            if (xy[0] - g[0]).hypot(xy[1] - g[1]) >= MIN_BLOCK_GRIP_DISTANCE {
                break xy;
            }
        };
        let mut goal = [
            g[0] + rng.random_range(-RANGE..RANGE),
            g[1] + rng.random_range(-RANGE..RANGE),
            scene.block_height(),
        ];
        if scene == Scene::PickAndPlace && rng.random_bool(AIR_PROBABILITY) {
            goal[2] += rng.random_range(0.0..MAX_AIR_HEIGHT);
        }
        Reset { block_xy, goal }
    }

    /// A judge of one episode that starts with the block at `start` and the goal at `goal`.
    pub fn judge(self, start: [f64; 3], goal: [f64; 3]) -> Judge {
        Judge {
            task: self,
            start,
            goal,
            rest_height: self.scene().block_height(),
            broken_at: None,
            steps: 0,
        }
    }

    /// The judge of a recorded episode: the block at the reset (`path[0]`), then after each
    /// step, as [`crate::FetchEnv`] feeds its judge; another simulator's episodes are judged by
    /// these rules this way. `None` for an empty path.
    pub fn judge_path(self, goal: [f64; 3], path: &[[f64; 3]]) -> Option<Judge> {
        let (start, steps) = path.split_first()?;
        let mut judge = self.judge(*start, goal);
        for &block in steps {
            judge.observe(block);
        }
        Some(judge)
    }
}

impl fmt::Display for FetchTask {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A name that is not a Fetch task.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown Fetch task `{0}` (one of fetch-push, fetch-push-hard, fetch-pick-place, fetch-pick-place-hard)")]
pub struct UnknownTask(pub String);

impl FromStr for FetchTask {
    type Err = UnknownTask;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        FetchTask::ALL
            .into_iter()
            .find(|t| t.name() == s)
            .ok_or_else(|| UnknownTask(s.to_string()))
    }
}

/// An episode's start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reset {
    /// The block's xy on the table, m.
    pub block_xy: [f64; 2],
    /// The goal, m.
    pub goal: [f64; 3],
}

/// Judges one episode from the block's positions, step by step: the Hard variants' rules are
/// about the path, so the judge must see every step.
#[derive(Debug, Clone, PartialEq)]
pub struct Judge {
    task: FetchTask,
    start: [f64; 3],
    goal: [f64; 3],
    rest_height: f64,
    broken_at: Option<usize>,
    steps: usize,
}

fn horizontal(a: [f64; 3], b: [f64; 3]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// Distance from `p` to the segment `a`–`b`, in the xy plane.
fn to_segment(p: [f64; 3], a: [f64; 3], b: [f64; 3]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dx * dx + dy * dy;
    let s = if len2 > 0.0 {
        (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p[0] - a[0] - s * dx).hypot(p[1] - a[1] - s * dy)
}

impl Judge {
    /// Takes the block's position after one more step.
    pub fn observe(&mut self, block: [f64; 3]) {
        self.steps += 1;
        if self.broken_at.is_some() {
            return;
        }
        let broken = match self.task {
            FetchTask::PushHard => to_segment(block, self.start, self.goal) > CORRIDOR_HALF_WIDTH,
            FetchTask::PickPlaceHard => {
                let in_transit =
                    horizontal(block, self.start) > ZONE_RADIUS && horizontal(block, self.goal) > ZONE_RADIUS;
                in_transit && (block[2] - (self.rest_height + CARRY_HEIGHT)).abs() > BAND_HALF_HEIGHT
            }
            FetchTask::Push | FetchTask::PickPlace => false,
        };
        if broken {
            self.broken_at = Some(self.steps);
        }
    }

    /// The step at which a Hard rule was broken, if one was.
    pub fn broken_at(&self) -> Option<usize> {
        self.broken_at
    }

    /// Whether the block at `block` is at the goal: gymnasium's `is_success`.
    pub fn at_goal(&self, block: [f64; 3]) -> bool {
        let d =
            ((block[0] - self.goal[0]).powi(2) + (block[1] - self.goal[1]).powi(2) + (block[2] - self.goal[2]).powi(2))
                .sqrt();
        d < DISTANCE_THRESHOLD
    }

    /// The episode's success with the block ending at `block`: at the goal, and no rule broken.
    pub fn success(&self, block: [f64; 3]) -> bool {
        self.at_goal(block) && self.broken_at.is_none()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn names_round_trip_and_a_bad_one_lists_the_good_ones() {
        for t in FetchTask::ALL {
            assert_eq!(t.name().parse::<FetchTask>().unwrap(), t);
        }
        let e = "fetch-slide".parse::<FetchTask>().unwrap_err().to_string();
        assert!(e.contains("fetch-slide") && e.contains("fetch-pick-place-hard"), "{e}");
    }

    #[test]
    fn resets_stay_in_gymnasiums_ranges() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for t in FetchTask::ALL {
            let g = t.scene().initial_grip();
            let mut in_air = 0;
            for _ in 0..2000 {
                let r = t.draw_reset(&mut rng);
                let d = (r.block_xy[0] - g[0]).hypot(r.block_xy[1] - g[1]);
                assert!(d >= MIN_BLOCK_GRIP_DISTANCE && (r.block_xy[0] - g[0]).abs() <= RANGE);
                assert!((r.goal[0] - g[0]).abs() <= RANGE && (r.goal[1] - g[1]).abs() <= RANGE);
                let h = r.goal[2] - t.scene().block_height();
                assert!((0.0..MAX_AIR_HEIGHT).contains(&h), "{h}");
                in_air += (h > 0.0) as usize;
            }
            match t.scene() {
                Scene::Push => assert_eq!(in_air, 0),
                Scene::PickAndPlace => assert!((900..1100).contains(&in_air), "{in_air}"),
            }
        }
    }

    #[test]
    fn the_corridor_and_the_band_fail_a_path_that_leaves_them() {
        let (start, goal) = ([1.2, 0.6, 0.4247], [1.4, 0.8, 0.4247]);
        // Along the line: fine; 0.06 m off it: broken, and the end no longer saves it.
        let mut on = FetchTask::PushHard.judge(start, goal);
        let mut off = FetchTask::PushHard.judge(start, goal);
        for k in 0..=10 {
            let s = k as f64 / 10.0;
            let p = [start[0] + s * 0.2, start[1] + s * 0.2, start[2]];
            on.observe(p);
            let bulge = if k == 5 { 0.06 / 2f64.sqrt() } else { 0.0 };
            off.observe([p[0] + bulge, p[1] - bulge, p[2]]);
        }
        assert!(on.success(goal) && on.broken_at().is_none());
        assert_eq!(off.broken_at(), Some(6));
        assert!(!off.success(goal) && off.at_goal(goal));
        // The plain task has no path rule.
        let mut plain = FetchTask::Push.judge(start, goal);
        plain.observe([1.3, 0.2, 0.4247]);
        assert!(plain.success(goal));

        // Carried at the height: fine; slid along the table in transit: broken; low near the
        // start or the goal (picking up, putting down): fine.
        let h = Scene::PickAndPlace.block_height();
        let carry = h + CARRY_HEIGHT;
        let (start, goal) = ([1.2, 0.6, h], [1.5, 0.6, h]);
        let mut carried = FetchTask::PickPlaceHard.judge(start, goal);
        for p in [
            [1.2, 0.6, h],
            [1.23, 0.6, h + 0.05],
            [1.3, 0.6, carry],
            [1.4, 0.6, carry + 0.02],
            [1.47, 0.6, h + 0.05],
            goal,
        ] {
            carried.observe(p);
        }
        assert!(carried.success(goal), "{carried:?}");
        let mut slid = FetchTask::PickPlaceHard.judge(start, goal);
        for p in [[1.2, 0.6, h], [1.3, 0.6, h], goal] {
            slid.observe(p);
        }
        assert_eq!(slid.broken_at(), Some(2));
        assert!(!slid.success(goal));
    }
}
