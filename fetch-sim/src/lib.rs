//! gymnasium-robotics' Fetch manipulation tasks, the four the ViSA paper benchmarks (Push,
//! Push Hard, Pick & Place, Pick & Place Hard), and the MuJoCo traces a Fetch plant of ours is
//! validated against (issue 27).
//!
//! What is here so far: the tasks' rules ([`task`]: reset and goal draws, success, the Hard
//! variants' path rules, the observation layout) as pure functions, checked against
//! gymnasium-robotics' own episodes; the reader of those recorded episodes ([`traces`],
//! written by `scripts/fetch_traces.py`); the grip under the mocap weld and the fingers under
//! their actuators ([`gripper`], from the model file's numbers, within 3 mm and 6 mm RMS of
//! MuJoCo's free motion on both trace sets); and a first whole plant ([`plant`]: the block
//! pushed, held up and grasped quasi-statically) with [`plant::fidelity`], the replay of
//! MuJoCo's episodes that judges it. That plant matches MuJoCo's grasp-and-lift verdicts on all
//! 40 scripted picks but misses its pushes by 5 cm (median episode; 1 cm is the target), so
//! nothing trains on these tasks yet. What the traces say about the rest:
//! MuJoCo's scripted picker lifts and places the block in all 40 of its Pick & Place episodes,
//! the scripted pusher reaches the goal in 5 of 40 Push episodes: the figures the same
//! scripts, run on a plant of ours, must match.

pub mod gripper;
pub mod plant;
pub mod task;
pub mod traces;

pub use task::{FetchTask, Judge, Reset, Scene};
