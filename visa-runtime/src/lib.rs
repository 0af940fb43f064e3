//! The robot-side contract and inference core: observation, action transform and model
//! format, `#![no_std]` without `alloc` so that the simulator, the trainer and the controller
//! share one definition.
//!
//! Not built yet (issue 6): the crate reserves its place and its `no_std` shape.
#![cfg_attr(not(feature = "std"), no_std)]
