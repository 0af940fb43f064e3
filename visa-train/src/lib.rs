//! The offline trainer: CRL (NCE and CPC), ViSA, C-learning and GCBC on simulated rollouts
//! and on the robot's MCAP logs, and the tools around them.
//!
//! - [`env`]: the environments (the claw's simulator, Fetch's) behind one face, and the
//!   widths every learner is sized by;
//! - [`learners`]: one file per learner (its update read top to bottom), the shared actor and
//!   contrastive machinery, and [`learners::config`], every setting with its default;
//! - [`losses`]: the estimators and policy terms as small pure functions named after the
//!   paper's symbols (I_NCE, I_CLUB, binary NCE, the tanh-Gaussian);
//! - [`nn`]: the networks (a hand-derived reverse-mode tape), Adam, the matrix products in f32
//!   or bf16 (AMX tiles where the CPU has them) and the flush-to-zero mode of the updates;
//! - [`replay`]: the episode buffer, the laws of the positive and augmented states, and the
//!   claw's turn symmetry;
//! - [`run`]: training (concurrent collection and learning, evaluation, metrics, exact
//!   checkpoints), export to the runtime's model file, fine-tuning on `visa-runtime` logs;
//! - [`report`]: plots, renders, the paper's experiments, the estimator study, the simulator's
//!   checks and the benchmarks.

pub mod env;
pub mod learners;
pub mod losses;
pub mod nn;
pub mod replay;
pub mod report;
pub mod run;
