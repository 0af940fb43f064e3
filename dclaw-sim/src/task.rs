//! The Turn and Screw tasks (ROBEL's definitions).

use core::f64::consts::FRAC_PI_3;

/// ROBEL's reset pose: (0, −π/3, π/3) for each finger.
pub const RESET_POSE: [f64; 9] = [
    0.0, -FRAC_PI_3, FRAC_PI_3, 0.0, -FRAC_PI_3, FRAC_PI_3, 0.0, -FRAC_PI_3, FRAC_PI_3,
];
