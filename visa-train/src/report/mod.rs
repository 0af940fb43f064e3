//! What the trainer shows people: PNG plots ([`plot`]), renders of the simulated claw
//! ([`render`]), the paper's experiments ([`experiment`], [`embedding`]) and the Gaussian estimator study
//! ([`mi`]), the simulator's check against MuJoCo traces ([`simcheck`]) and the benchmarks
//! ([`bench`](mod@bench)).

pub mod bench;
pub mod embedding;
pub mod experiment;
pub mod mi;
pub mod plot;
pub mod render;
pub mod simcheck;
