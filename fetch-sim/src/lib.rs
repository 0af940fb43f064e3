//! gymnasium-robotics' Fetch manipulation tasks, the four the ViSA paper benchmarks (Push,
//! Push Hard, Pick & Place, Pick & Place Hard), and the MuJoCo traces a Fetch plant of ours is
//! validated against (issue 27).
//!
//! What is here so far: the tasks' rules ([`task`]: reset and goal draws, success, the Hard
//! variants' path rules, the observation layout) as pure functions, checked against
//! gymnasium-robotics' own episodes, and the reader of those recorded episodes ([`traces`],
//! written by `scripts/fetch_traces.py`). What is not here yet: the plant (the mocap-driven
//! gripper, the block on the table, the grasp). Until it is, nothing trains on these tasks.
//! What the traces already say about it: under the mocap weld the grip covers only about 60 %
//! of the commanded 0.05·a per step (a least-squares slope over the random episodes, with
//! 1.5–3.5 mm residuals), so a plant has to model the weld's lag and the arm behind it; and
//! MuJoCo's scripted picker lifts and places the block in all 40 of its Pick & Place episodes,
//! the scripted pusher reaches the goal in 5 of 40 Push episodes: the figures the same
//! scripts, run on a plant of ours, must match.

pub mod task;
pub mod traces;

pub use task::{FetchTask, Judge, Reset, Scene};
