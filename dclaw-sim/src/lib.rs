//! A simulator of the ROBEL D'Claw valve station, specialised to this robot: three 3-joint
//! finger chains in reduced coordinates plus the valve hinge, position servos, capsule
//! contacts. See the crate README for why not a general engine, and the figures that decided it.

pub mod chain;
pub mod env;
pub mod geometry;
pub mod model;
pub mod sim;
pub mod task;
pub mod traces;

pub use env::{Env, EnvConfig, EnvError, Observation, StepResult, VecEnv};
pub use model::DClawModel;
pub use sim::{Params, Sim};
pub use task::Task;
