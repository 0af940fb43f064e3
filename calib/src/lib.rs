//! Calibration of a physical D'Claw: offsets, limits, valve zero and plant parameters.
//!
//! Not built yet (issue 7). The crate exists so that the workspace has its final shape and
//! other crates can depend on it as they land.
