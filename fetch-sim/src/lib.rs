//! gymnasium-robotics' Fetch manipulation tasks, the four the ViSA paper benchmarks (Push,
//! Push Hard, Pick & Place, Pick & Place Hard), and the MuJoCo traces a Fetch plant of ours is
//! validated against (issue 27).
//!
//! What is here so far: the tasks' rules ([`task`]: reset and goal draws, success, the Hard
//! variants' path rules, the observation layout) as pure functions, checked against
//! gymnasium-robotics' own episodes; the reader of those recorded episodes ([`traces`],
//! written by `scripts/fetch_traces.py`); and the plant's first piece, the grip under the
//! mocap weld ([`gripper`]: a critically damped 50 rad/s spring derived from the model's
//! `solref`, the fingertips stopped by the table top; the fingers under their position
//! actuators), within 3 mm (grip) and 6 mm (fingers) RMS of MuJoCo's free motion on both
//! trace sets. What is not here yet: the arm's reach and its collisions with the table, the
//! block and the grasp. Until they are, nothing trains on these
//! tasks. What the traces already say about them:
//! MuJoCo's scripted picker lifts and places the block in all 40 of its Pick & Place episodes,
//! the scripted pusher reaches the goal in 5 of 40 Push episodes: the figures the same
//! scripts, run on a plant of ours, must match.

pub mod gripper;
pub mod task;
pub mod traces;

pub use task::{FetchTask, Judge, Reset, Scene};
