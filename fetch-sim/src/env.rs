//! A Fetch task as an environment: gymnasium-robotics' reset draws, our [`Plant`], the
//! observation in gymnasium's layout and the task's judge, one 50-step episode at a time.
//!
//! The plant is quasi-static, so the block has no velocity of its own: the observation's
//! block velocities are its displacement over the last action (m and rad per 0.04 s step,
//! gymnasium's units), where gymnasium reports the instantaneous velocity times 0.04 s.

use rand::Rng;

use crate::plant::Plant;
use crate::task::{obs, FetchTask, Judge, Scene, ACTION_DIM, HORIZON, OBS_DIM};

/// The fingers (left, right) at gymnasium's reset, m: the same in every recorded episode.
fn initial_fingers(scene: Scene) -> [f64; 2] {
    match scene {
        Scene::Push => [0.001_214, -0.000_002],
        Scene::PickAndPlace => [0.0, 0.000_004],
    }
}

/// One Fetch task's episodes.
#[derive(Debug, Clone)]
pub struct FetchEnv {
    task: FetchTask,
    plant: Plant,
    judge: Judge,
    goal: [f64; 3],
    steps: usize,
    /// Grip, block, yaw and fingers before the last action, for the velocities.
    before: ([f64; 3], [f64; 3], f64, [f64; 2]),
}

/// What one action led to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// The observation after it.
    pub obs: [f64; OBS_DIM],
    /// Whether the block is at the goal now (gymnasium's `is_success`).
    pub at_goal: bool,
    /// Whether the episode is over (its 50 steps are done).
    pub done: bool,
    /// At the end of the episode: at the goal with no Hard rule broken.
    pub success: bool,
}

impl FetchEnv {
    /// An environment for `task`, reset with `rng`.
    pub fn new<R: Rng + ?Sized>(task: FetchTask, rng: &mut R) -> FetchEnv {
        let scene = task.scene();
        let placeholder = [0.0, 0.0, scene.block_height()];
        let mut env = FetchEnv {
            task,
            plant: Plant::new(scene, scene.initial_grip(), initial_fingers(scene), placeholder),
            judge: task.judge(placeholder, placeholder),
            goal: placeholder,
            steps: 0,
            before: ([0.0; 3], [0.0; 3], 0.0, [0.0; 2]),
        };
        env.reset(rng);
        env
    }

    /// A new episode: gymnasium's draws of the block's start and the goal.
    pub fn reset<R: Rng + ?Sized>(&mut self, rng: &mut R) -> [f64; OBS_DIM] {
        let scene = self.task.scene();
        let r = self.task.draw_reset(rng);
        let block = [r.block_xy[0], r.block_xy[1], scene.block_height()];
        self.plant = Plant::new(scene, scene.initial_grip(), initial_fingers(scene), block);
        self.judge = self.task.judge(block, r.goal);
        self.goal = r.goal;
        self.steps = 0;
        self.before = self.snapshot();
        self.observation()
    }

    /// One action: Δx, Δy, Δz (each clipped to [−1, 1], 0.05 m per unit) and the gripper
    /// command (−1 closes, 1 opens).
    pub fn step(&mut self, action: [f64; ACTION_DIM]) -> Step {
        self.before = self.snapshot();
        self.plant
            .step(action.map(|a| if a.is_nan() { 0.0 } else { a.clamp(-1.0, 1.0) }));
        self.steps += 1;
        let block = self.plant.block.pos;
        self.judge.observe(block);
        let done = self.steps >= HORIZON;
        Step {
            obs: self.observation(),
            at_goal: self.judge.at_goal(block),
            done,
            success: done && self.judge.success(block),
        }
    }

    /// The task.
    pub fn task(&self) -> FetchTask {
        self.task
    }

    /// The goal: where the block must be, m.
    pub fn goal(&self) -> [f64; 3] {
        self.goal
    }

    /// The plant's state.
    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    fn snapshot(&self) -> ([f64; 3], [f64; 3], f64, [f64; 2]) {
        let p = &self.plant;
        (p.grip.pos, p.block.pos, p.block.yaw, p.fingers.q)
    }

    /// gymnasium's observation vector ([`obs`] says where each part sits).
    pub fn observation(&self) -> [f64; OBS_DIM] {
        let p = &self.plant;
        let (grip0, block0, yaw0, fingers0) = self.before;
        let (grip, block) = (p.grip.pos, p.block.pos);
        let mut o = [0.0; OBS_DIM];
        let mut put = |range: core::ops::Range<usize>, v: &[f64]| o[range].copy_from_slice(v);
        put(obs::GRIP_POS, &grip);
        put(obs::BLOCK_POS, &block);
        put(
            obs::BLOCK_REL_POS,
            &core::array::from_fn::<f64, 3, _>(|k| block[k] - grip[k]),
        );
        // gymnasium's order is (right, left); the plant's (left, right).
        put(obs::FINGERS, &[p.fingers.q[1], p.fingers.q[0]]);
        put(obs::BLOCK_ROT, &[0.0, 0.0, p.block.yaw]);
        let grip_vel: [f64; 3] = core::array::from_fn(|k| grip[k] - grip0[k]);
        put(
            obs::BLOCK_REL_VEL,
            &core::array::from_fn::<f64, 3, _>(|k| block[k] - block0[k] - grip_vel[k]),
        );
        put(obs::BLOCK_ANG_VEL, &[0.0, 0.0, p.block.yaw - yaw0]);
        put(obs::GRIP_VEL, &grip_vel);
        put(
            obs::FINGER_VEL,
            &[p.fingers.q[1] - fingers0[1], p.fingers.q[0] - fingers0[0]],
        );
        o
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn an_episode_is_fifty_steps_and_resets_lie_in_the_tasks_ranges() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for task in FetchTask::ALL {
            let mut env = FetchEnv::new(task, &mut rng);
            let o = env.observation();
            assert_eq!(o[obs::GRIP_POS], task.scene().initial_grip());
            let mut last = None;
            for t in 0..HORIZON {
                let s = env.step([0.3, -0.2, 0.1, 1.0]);
                assert_eq!(s.done, t + 1 == HORIZON);
                assert!(s.obs.iter().all(|x| x.is_finite()));
                last = Some(s);
            }
            assert!(last.unwrap().done);
            let o = env.reset(&mut rng);
            assert_eq!(o[obs::BLOCK_POS][2], task.scene().block_height());
        }
    }

    /// A recorded path judged afterwards (`FetchTask::judge_path`, how MuJoCo's episodes are
    /// judged by these rules) gives the verdict the environment gave while stepping, for
    /// every task: scripted pushes and picks with noise from none to large, so that episodes
    /// succeed, miss, and break the Hard rules.
    #[test]
    fn a_recorded_path_is_judged_as_the_environment_judged_it() {
        use crate::scripted::{Script, Scripted};
        use rand_distr::{Distribution, Normal};
        for task in FetchTask::ALL {
            let script = if task.scene() == Scene::Push {
                Script::Push
            } else {
                Script::Pick
            };
            let (mut won, mut lost, mut broken) = (0, 0, 0);
            for episode in 0..40u64 {
                let mut rng = ChaCha8Rng::seed_from_u64(100 + episode);
                let mut env = FetchEnv::new(task, &mut rng);
                let noise = Normal::new(0.0, [0.0, 0.2, 0.6, 1.0][episode as usize % 4]).unwrap();
                let mut policy = Scripted::new(script);
                let (goal, mut o) = (env.goal(), env.observation());
                let mut path = vec![env.plant().block.pos];
                let success = loop {
                    let a = policy.act(&o, goal).map(|x| x + noise.sample(&mut rng));
                    let s = env.step(a);
                    path.push(env.plant().block.pos);
                    o = s.obs;
                    if s.done {
                        break s.success;
                    }
                };
                let judge = task.judge_path(goal, &path).unwrap();
                assert_eq!(
                    judge.success(*path.last().unwrap()),
                    success,
                    "{task} episode {episode}"
                );
                won += usize::from(success);
                lost += usize::from(!success);
                broken += usize::from(judge.broken_at().is_some());
            }
            assert!(won > 0 && lost > 0, "{task}: {won} won, {lost} lost");
            if matches!(task, FetchTask::PushHard | FetchTask::PickPlaceHard) {
                assert!(broken > 0, "{task}: no episode broke the rule");
            }
        }
        assert!(FetchTask::Push.judge_path([0.0; 3], &[]).is_none());
    }

    #[test]
    fn the_observation_is_consistent_with_the_plant() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut env = FetchEnv::new(FetchTask::Push, &mut rng);
        let g0 = env.plant().grip.pos;
        let s = env.step([1.0, 0.0, 0.0, 0.0]);
        let g = env.plant().grip.pos;
        for k in 0..3 {
            assert_eq!(s.obs[obs::GRIP_VEL][k], g[k] - g0[k]);
            assert_eq!(s.obs[obs::BLOCK_REL_POS][k], s.obs[obs::BLOCK_POS][k] - g[k]);
        }
        assert!(
            s.obs[obs::GRIP_VEL][0] > 0.02,
            "the grip moved most of 5 cm: {:?}",
            s.obs
        );
        // NaN and out-of-range actions are held to the action box.
        let s = env.step([f64::NAN, 7.0, -7.0, 0.0]);
        assert!(s.obs.iter().all(|x| x.is_finite()));
    }

    /// A scripted push in our plant succeeds where it should: the grip goes behind the block
    /// and pushes it to a goal 10 cm away.
    #[test]
    fn a_scripted_push_reaches_a_near_goal() {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut env = FetchEnv::new(FetchTask::Push, &mut rng);
        let scene = Scene::Push;
        let block = [1.30, 0.75, scene.block_height()];
        env.plant = Plant::new(scene, [1.30, 0.62, 0.48], initial_fingers(scene), block);
        env.goal = [1.30, 0.85, scene.block_height()];
        env.judge = FetchTask::Push.judge(block, env.goal);
        let mut s = None;
        for t in 0..HORIZON {
            let g = env.plant().grip.pos;
            let b = env.plant().block.pos;
            // Down behind the block, then along +y to where its back face would sit with the
            // block on the goal (the finger boxes reach 15 mm ahead of the grip).
            let target = if t < 8 {
                [b[0], b[1] - 0.06, b[2]]
            } else {
                [b[0], 0.85 - 0.04, b[2]]
            };
            let a: [f64; 3] = core::array::from_fn(|k| (5.0 * (target[k] - g[k])).clamp(-0.3, 0.3));
            s = Some(env.step([a[0], a[1], a[2], -1.0]));
        }
        let s = s.unwrap();
        assert!(s.success, "{:?} goal {:?}", env.plant().block, env.goal);
    }
}
