//! Hardware in the loop without the hardware: virtual Dynamixel X-series servos that answer
//! Protocol 2.0 on a pseudo-terminal (or in-process), move a simulated plant, and fail on
//! demand.
//!
//! * [`servo`]: one servo's control table and the rules a real one enforces;
//! * [`vbus`]: the bus — who answers which instruction, in what order, when — and the
//!   position-servo model that drives a [`plant::Plant`];
//! * [`faults`]: the fault spec language and its seeded injector;
//! * [`inprocess`]: a `dynamixel::transport::Transport` straight into a virtual bus, for fast
//!   deterministic tests;
//! * [`serve`]: the pseudo-terminal server behind `hil serve`.
//!
//! Packets are encoded and decoded with the `dynamixel` crate's codec: the harness has no
//! packet code of its own, so it tests the client against the specification, not against a
//! second reading of it.

pub mod drive;
pub mod faults;
pub mod inprocess;
pub mod plant;
pub mod serve;
pub mod servo;
pub mod vbus;

pub use drive::Drive;
pub use faults::{FaultSpec, Injector};
pub use inprocess::InProcess;
pub use vbus::VirtualBus;
