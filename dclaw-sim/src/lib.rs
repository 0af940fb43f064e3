//! A simulator of the ROBEL D'Claw valve station, specialised to this robot: three 3-joint
//! finger chains in reduced coordinates plus the valve hinge, position servos and capsule
//! contacts, with the Turn and Screw tasks and an environment API shared by the trainer and
//! the HIL harness.
//!
//! # Why a specialised plant, not a general engine
//!
//! The issue names rapier3d as the reference engine and reports that rapier3d 0.36 panicked
//! inside a multibody joint motor once a fingertip touched a multibody valve. We did not
//! measure rapier here. We wrote the plant the robot needs instead, because it can follow
//! MuJoCo's own formulation step for step, and the measurements bear that out
//! (`visa-train sim-check`, `visa-train bench-sim`, figures in `PERF.md`):
//!
//! * **Fidelity.** Dynamics are MuJoCo's: recursive Newton–Euler on each finger with the link
//!   masses and inertias the ROBEL model derives from its collision boxes, rotor armature,
//!   joint damping implicit in the Euler step, gravity, and position servos with kp 2 N·m/rad.
//!   Until a finger touches the valve, our joint trajectories agree with MuJoCo's to about
//!   1e-6 rad. Contacts are soft constraints with MuJoCo's default impedance, solved by
//!   projected Gauss–Seidel on an elliptic friction cone; with them the valve statistics
//!   come within 18 % of MuJoCo's, but the joint RMS error is 0.085 rad against the 0.025 target:
//!   small differences at first contact grow over an episode (see `PERF.md`).
//! * **Speed.** About 2.5–3.2 µs per 2.5 ms physics step: 7,800–10,000 environment steps a
//!   second on one core, against MuJoCo's 1,200 with a Python loop.
//!
//! # Layout
//!
//! [`model`] holds the numbers, [`chain`] a finger's kinematics and dynamics, [`geometry`]
//! segment distances, [`sim`] the physics step, [`task`] and [`mod@env`] the tasks and the
//! environment API, [`traces`] the replay of MuJoCo's recorded episodes.

pub mod chain;
pub mod env;
pub mod geometry;
pub mod model;
pub mod sim;
pub mod solver;
pub mod task;
pub mod traces;

pub use env::{Env, EnvConfig, EnvError, Observation, PlantCentre, StepResult, VecEnv};
pub use model::DClawModel;
pub use sim::{Params, Sim};
pub use task::Task;
