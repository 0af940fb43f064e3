//! The offline trainer and its tools.
//!
//! Landed so far: the simulator's checks against MuJoCo (`sim-check`), its benchmark
//! (`bench-sim`) and episode pictures (`render`). The learners (CRL, ViSA, baselines) are
//! issue 5.

pub mod bench;
pub mod render;
pub mod simcheck;
