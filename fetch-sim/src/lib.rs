//! gymnasium-robotics' Fetch manipulation tasks, the four the ViSA paper benchmarks (Push,
//! Push Hard, Pick & Place, Pick & Place Hard), and the MuJoCo traces a Fetch plant of ours is
//! validated against (issue 27).
//!
//! What is here so far: the tasks' rules ([`task`]: reset and goal draws, success, the Hard
//! variants' path rules, the observation layout) as pure functions, checked against
//! gymnasium-robotics' own episodes, and the reader of those recorded episodes ([`traces`],
//! written by `scripts/fetch_traces.py`). What is not here yet: the plant (the mocap-driven
//! gripper, the block on the table, the grasp). Until it is, nothing trains on these tasks.

pub mod task;
pub mod traces;

pub use task::{FetchTask, Judge, Reset, Scene};
