//! The offline trainer: CRL (NCE and CPC), ViSA, C-learning and GCBC on simulated rollouts
//! and on the robot's MCAP logs, and the tools around them.
//!
//! - [`gemm`], [`denormals`]: the matrix products, in f32 or bf16 (AMX tiles where the CPU has them), and
//!   the flush-to-zero mode the updates run in;
//! - [`nn`], [`energy`], [`losses`], [`agent`]: the networks (a hand-derived reverse-mode tape),
//!   the critic's energy, the contrastive estimators and policy terms as pure functions, and one
//!   update per learner;
//! - [`replay`]: the episode buffer with geometric future sampling and ViSA's augmented states;
//! - [`train`]: concurrent collection and learning, evaluation, metrics, exact checkpoints;
//! - [`export`]: the actor as the runtime's model file (the runtime owns the format);
//! - [`finetune`]: offline updates from `visa-runtime` logs;
//! - [`experiment`], [`mi`], [`plot`]: the paper's figures, the Gaussian MI study, PNG plots;
//! - [`simcheck`], [`bench`](mod@bench), [`render`]: the simulator's checks, benchmarks and pictures.

pub mod agent;
pub mod bench;
pub mod denormals;
pub mod energy;
pub mod experiment;
pub mod export;
pub mod finetune;
pub mod gemm;
pub mod losses;
pub mod mi;
pub mod nn;
pub mod plot;
pub mod render;
pub mod replay;
pub mod simcheck;
pub mod train;
