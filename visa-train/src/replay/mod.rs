//! Replay: whole episodes ([`buffer`]), the laws a row's positive and augmented state are drawn
//! by ([`sampling`]), and the claw's turn symmetry that shows each row in one of three poses
//! ([`symmetry`]).

pub mod buffer;
pub mod sampling;
pub mod symmetry;

pub(crate) use buffer::ReplayBufferV15;
pub use buffer::{Episode, MalformedEpisode, ReplayBuffer, Row, SampleError};
pub use sampling::{strong_unbias, truncated_geometric, Augmentation};
pub use symmetry::ClawTurn;
