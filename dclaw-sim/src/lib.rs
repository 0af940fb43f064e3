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
//!   Contacts are MuJoCo's soft constraints with its default impedance, on the same collision
//!   geoms (fingertip capsules on valve spokes and on each other, and the links' boxes on
//!   other fingers' links and on the servo housings), with the model's elliptic friction
//!   cones and torsional friction (`condim 4`), and MuJoCo's convex problem is solved to
//!   convergence. The contact sets themselves are MuJoCo's (its capsule–box and box–box
//!   collision functions' points, normals and depths, pinned against MuJoCo pose by pose), so
//!   open-loop episodes replay MuJoCo's to the precision of the trace files: 2.9e-7 rad joint
//!   RMS on held-out sets, 1.9e-4 rad on the shipped file, whose rounded inputs MuJoCo itself
//!   replays at 2e-4 rad.
//! * **Speed.** About 3.4–4.8 µs per 2.5 ms physics step, depending on the task: 5,200–7,200
//!   environment steps a second on one core under random actions, against MuJoCo's 1,646 with
//!   a Python loop measured side by side (1,200 in the issue); this VM's speed moves by up to
//!   2× over a day, both sides with it.
//!
//! # Layout
//!
//! [`model`] holds the numbers, [`chain`] a finger's kinematics and dynamics, [`geometry`]
//! the contact geometry of capsules and boxes, [`solver`] the constraint problem, [`sim`] the
//! physics step, [`task`] and [`mod@env`] the tasks and the
//! environment API, [`gaps`] the sim-to-real gaps an environment can randomise, [`traces`] the
//! replay of MuJoCo's recorded episodes, [`fit`] the plant that best replays a robot's logs,
//! [`deadtime`] the servos' dead time both use.

pub mod chain;
pub mod deadtime;
pub mod env;
pub mod fit;
pub mod gaps;
pub mod geometry;
pub mod model;
pub mod sim;
pub mod solver;
pub mod task;
pub mod traces;

pub use env::{Env, EnvConfig, EnvError, Observation, PlantCentre, StepResult, VecEnv, MAX_DELAY_S};
pub use gaps::{Gap, Gaps};
pub use model::DClawModel;
pub use sim::{Params, Sim};
pub use task::Task;
