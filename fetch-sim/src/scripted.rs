//! The scripted pusher and picker of `scripts/fetch_traces.py`, the same rules in Rust, so
//! that the plant can be judged closed loop as well as open loop: the scripts' success in our
//! plant against their success in MuJoCo's recorded episodes (`PERF.md`), and built-in
//! policies for `visa-train render`.
//!
//! Each reads what gymnasium's observation holds (the grip, the block, the goal) and returns
//! an action (Δx, Δy, Δz, gripper) before the noise that the recording adds.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::env::FetchEnv;
use crate::task::{obs, FetchTask, OBS_DIM};

/// The Δxyz that moves the grip toward `target` (0.05 m per unit), at most `top` per axis.
fn toward(grip: [f64; 3], target: [f64; 3], gain: f64, top: f64) -> [f64; 3] {
    core::array::from_fn(|k| (gain * (target[k] - grip[k])).clamp(-top, top))
}

/// Up clear of the block, over to a point behind it on the line from the goal, down, then
/// through it toward the goal, up and round again whenever the block slides off that line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Pusher {
    phase: u8,
}

impl Pusher {
    /// Grip heights above the block's centre: where it travels and from which it moves over.
    const TRAVEL: f64 = 0.06;
    const CLEAR: f64 = 0.05;

    /// The next action.
    pub fn act(&mut self, grip: [f64; 3], block: [f64; 3], goal: [f64; 3]) -> [f64; 4] {
        let (dx, dy) = (goal[0] - block[0], goal[1] - block[1]);
        let norm = dx.hypot(dy).max(1e-6);
        let d = [dx / norm, dy / norm];
        let rel = [grip[0] - block[0], grip[1] - block[1]];
        let along = rel[0] * d[0] + rel[1] * d[1];
        let lateral = (rel[0] - along * d[0]).hypot(rel[1] - along * d[1]);
        let behind = [block[0] - 0.06 * d[0], block[1] - 0.06 * d[1], block[2]];
        if self.phase == 3 && (lateral > 0.02 || along > -0.015) {
            self.phase = 0;
        }
        let mut a = [0.0; 3];
        if self.phase == 0 {
            a = toward(grip, [grip[0], grip[1], block[2] + Self::TRAVEL], 10.0, 1.0);
            if grip[2] > block[2] + Self::CLEAR {
                self.phase = 1;
            }
        }
        match self.phase {
            1 => {
                a = toward(grip, [behind[0], behind[1], behind[2] + Self::TRAVEL], 10.0, 1.0);
                if (grip[0] - behind[0]).hypot(grip[1] - behind[1]) < 0.01 {
                    self.phase = 2;
                }
            }
            2 => {
                a = toward(grip, behind, 10.0, 1.0);
                if (grip[2] - behind[2]).abs() < 0.01 {
                    self.phase = 3;
                }
            }
            3 => {
                let aim = [block[0] - 0.02 * d[0], block[1] - 0.02 * d[1], block[2]];
                a = toward(grip, aim, 5.0, 0.3);
            }
            _ => {}
        }
        [a[0], a[1], a[2], -1.0]
    }
}

/// Open, above the block, down, close for five steps, then carry it to the goal.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Picker {
    phase: u8,
    closing: u8,
}

impl Picker {
    /// The next action.
    pub fn act(&mut self, grip: [f64; 3], block: [f64; 3], goal: [f64; 3]) -> [f64; 4] {
        match self.phase {
            0 => {
                let a = toward(grip, [block[0], block[1], block[2] + 0.1], 10.0, 1.0);
                if (grip[0] - block[0]).hypot(grip[1] - block[1]) < 0.008 {
                    self.phase = 1;
                }
                [a[0], a[1], a[2], 1.0]
            }
            1 => {
                let a = toward(grip, block, 10.0, 1.0);
                if (grip[2] - block[2]).abs() < 0.006 {
                    self.phase = 2;
                }
                [a[0], a[1], a[2], 1.0]
            }
            2 => {
                self.closing += 1;
                if self.closing >= 5 {
                    self.phase = 3;
                }
                [0.0, 0.0, 0.0, -1.0]
            }
            _ => {
                let a = toward(grip, goal, 10.0, 1.0);
                [a[0], a[1], a[2], -1.0]
            }
        }
    }
}

/// Which script.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Script {
    /// [`Pusher`].
    Push,
    /// [`Picker`].
    Pick,
}

/// A script with its state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scripted {
    /// A pusher.
    Push(Pusher),
    /// A picker.
    Pick(Picker),
}

impl Scripted {
    /// A fresh `script`, at its first phase.
    pub fn new(script: Script) -> Scripted {
        match script {
            Script::Push => Scripted::Push(Pusher::default()),
            Script::Pick => Scripted::Pick(Picker::default()),
        }
    }

    /// The next action for the observation `obs` and goal `goal`, before noise.
    pub fn act(&mut self, obs: &[f64; OBS_DIM], goal: [f64; 3]) -> [f64; 4] {
        let grip: [f64; 3] = core::array::from_fn(|k| obs[obs::GRIP_POS][k]);
        let block: [f64; 3] = core::array::from_fn(|k| obs[obs::BLOCK_POS][k]);
        match self {
            Scripted::Push(p) => p.act(grip, block, goal),
            Scripted::Pick(p) => p.act(grip, block, goal),
        }
    }
}

/// The recording's action noise: N(0, 0.1) on every component, then clipped to [−1, 1].
pub const NOISE: f64 = 0.1;

/// Episodes of `script` on `task` in our plant, closed loop, with the recording's noise:
/// how many end at the goal (gymnasium's `is_success` after the 50th action), out of
/// `episodes`, each reset and noised from `seed + k`.
pub fn successes(task: FetchTask, script: Script, episodes: u64, seed: u64) -> u64 {
    let normal = Normal::new(0.0, NOISE).expect("a valid σ");
    (0..episodes)
        .filter(|k| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed + k);
            let mut env = FetchEnv::new(task, &mut rng);
            let mut policy = Scripted::new(script);
            let mut o = env.observation();
            loop {
                let a = policy.act(&o, env.goal());
                let s = env.step(a.map(|x| (x + normal.sample(&mut rng)).clamp(-1.0, 1.0)));
                o = s.obs;
                if s.done {
                    return s.at_goal;
                }
            }
        })
        .count() as u64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::traces;

    /// MuJoCo's recorded successes of `source` in `scene` over every shipped file.
    fn recorded(scene: crate::Scene, source: &str) -> (f64, f64) {
        let (mut k, mut n) = (0.0, 0.0);
        for path in traces::ALL_SETS.iter().chain([&traces::OUTCOMES]) {
            for o in traces::read_outcomes(path).unwrap() {
                if o.scene == scene && o.source == source {
                    k += f64::from(u8::from(o.success));
                    n += 1.0;
                }
            }
        }
        (k, n)
    }

    /// Closed loop, the scripts succeed in our plant as often as in MuJoCo's (within twice
    /// the standard error of the difference): the pusher in 45 of MuJoCo's 160 recorded Push
    /// episodes (28 %; ours 33 % over 2,000), the picker in all 160 of its Pick & Place ones.
    #[test]
    fn the_scripts_succeed_in_our_plant_as_in_mujocos() {
        let n = 2000;
        let (k, m) = recorded(crate::Scene::Push, "push");
        assert_eq!(m, 160.0);
        let mujoco = k / m;
        let push = successes(FetchTask::Push, Script::Push, n, 50_000) as f64 / n as f64;
        let se = (push * (1.0 - push) / n as f64 + mujoco * (1.0 - mujoco) / m).sqrt();
        assert!(
            (push - mujoco).abs() < 2.0 * se,
            "pusher: ours {push}, MuJoCo {mujoco} (se {se})"
        );
        let (k, m) = recorded(crate::Scene::PickAndPlace, "pick");
        assert_eq!(k, m, "MuJoCo's picker never fails");
        let pick = successes(FetchTask::PickPlace, Script::Pick, n, 60_000) as f64 / n as f64;
        assert!(pick >= 0.95, "picker: ours {pick}, MuJoCo {k} of {m}");
    }

    /// The Rust scripts are the Python ones: fed MuJoCo's recorded grip, block and goal, they
    /// choose MuJoCo's recorded actions less the recording's noise (σ = 0.1, so within 0.5 at
    /// every step, and with the noise's spread over whole episodes).
    #[test]
    fn the_scripts_choose_the_recorded_actions_less_their_noise() {
        let eps = traces::read(traces::SHIPPED).unwrap();
        let (mut sq, mut n) = (0.0, 0usize);
        for e in eps.iter().filter(|e| e.source == "push" || e.source == "pick") {
            let (mut pusher, mut picker) = (Pusher::default(), Picker::default());
            for s in &e.steps[..e.steps.len() - 1] {
                let ours = match e.source.as_str() {
                    "push" => pusher.act(s.grip, s.block, s.goal),
                    _ => picker.act(s.grip, s.block, s.goal),
                };
                let recorded = s.action.unwrap();
                for k in 0..4 {
                    // The recording clips policy + noise to [−1, 1]; compare inside it.
                    if recorded[k].abs() < 0.999 {
                        let diff = recorded[k] - ours[k];
                        assert!(
                            diff.abs() < 0.5,
                            "{} {} t {:?}: {recorded:?} vs {ours:?}",
                            e.source,
                            e.episode,
                            s.mocap
                        );
                        sq += diff * diff;
                        n += 1;
                    }
                }
            }
        }
        let sd = (sq / n as f64).sqrt();
        assert!(
            (sd - 0.1).abs() < 0.01,
            "the residual is the noise alone: sd {sd} over {n}"
        );
    }
}
