//! Cross-crate end-to-end tests live in `tests/`; this library holds their shared helpers as
//! the pipeline's stages land (issue 8).
