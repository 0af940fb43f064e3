//! The offline trainer and its tools.
//!
//! Landed so far: the simulator's checks against MuJoCo (`sim-check`), its benchmark
//! (`bench-sim`), episode pictures (`render`), and the learners' episode replay buffer with
//! ViSA's augmented-state distributions ([`replay`]). The networks and losses of CRL, ViSA and
//! the baselines are issue 5.

pub mod agent;
pub mod bench;
pub mod experiment;
pub mod export;
pub mod finetune;
pub mod losses;
pub mod mi;
pub mod nn;
pub mod plot;
pub mod render;
pub mod replay;
pub mod simcheck;
pub mod train;
