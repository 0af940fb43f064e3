//! The robot-side contract and inference core, `#![no_std]` without `alloc`.
//!
//! The observation a policy sees and the transform from its action to servo goals have one
//! definition, here, which the simulator, the trainer and the controller all call — so the
//! robot cannot drift from what was trained. The model format ([`model`]) is read here,
//! without allocation, and written by [`export`] (with `std`) for `visa-train export`.
#![cfg_attr(not(feature = "std"), no_std)]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod contract;
#[cfg(feature = "controller")]
pub mod controller;
#[cfg(feature = "std")]
pub mod export;
pub mod model;
