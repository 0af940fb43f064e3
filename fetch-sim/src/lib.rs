//! gymnasium-robotics' Fetch manipulation tasks, the four the ViSA paper benchmarks (Push,
//! Push Hard, Pick & Place, Pick & Place Hard), and the MuJoCo traces a Fetch plant of ours is
//! validated against (issue 27).
//!
//! What is here so far: the tasks' rules ([`task`]: reset and goal draws, success, the Hard
//! variants' path rules, the observation layout) as pure functions, checked against
//! gymnasium-robotics' own episodes; the reader of those recorded episodes ([`traces`],
//! written by `scripts/fetch_traces.py`); the grip under the mocap weld and the fingers under
//! their actuators ([`gripper`], from the model file's numbers, within 3 mm and 6 mm RMS of
//! MuJoCo's free motion); the whole plant ([`plant`]: the block pushed in the plane
//! ([`planar`]), held up and grasped quasi-statically) with [`plant::fidelity`], the replay of
//! MuJoCo's episodes that judges it; [`env::FetchEnv`], a task's episodes in gymnasium's
//! observation layout; and [`scripted`], the recording's pusher and picker, to judge the
//! plant closed loop (their success rates here and in MuJoCo). On three trace sets the plant follows MuJoCo's scripted pushes within
//! 7.7–9.9 mm RMS (the issue asks 10) and its grasp-and-lift verdicts on all 60 scripted picks,
//! at about 400× MuJoCo's speed on one core; it does not follow impacts that tip the block
//! over, nor the arm's reach, and on the `press` sets, the grip pressed on the table and
//! wandering past its edges as the learned policies drive it, it is 5–6 cm off (`PERF.md`). The trainer takes these tasks by name (`visa_train::env`).

pub mod env;
pub mod gripper;
pub mod planar;
pub mod plant;
pub mod scripted;
pub mod task;
pub mod traces;

pub use env::FetchEnv;
pub use task::{FetchTask, Judge, Reset, Scene};
