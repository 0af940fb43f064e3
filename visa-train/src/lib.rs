//! The offline ViSA / CRL trainer.
//!
//! Not built yet (issue 5): the crate reserves its place in the workspace.
