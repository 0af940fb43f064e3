//! Virtual Dynamixel servos for hardware-in-the-loop tests.
//!
//! Not built yet (issue 3). It will reuse the `dynamixel` crate's codec rather than a second
//! packet implementation, which is why the dependency is already declared.
