//! The networks: dense ReLU MLPs with a hand-derived tape ([`mlp`]), Adam ([`adam`]), the
//! matrix products in f32 or bf16, on AMX tiles where the CPU has them ([`gemm`]), and the
//! flush-to-zero mode the updates run in ([`denormals`]).

pub mod adam;
pub mod denormals;
pub mod gemm;
pub mod mlp;

pub use adam::Adam;
pub use mlp::{Mlp, ParamGrad, Tape};
