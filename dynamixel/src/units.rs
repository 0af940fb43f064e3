//! Raw register units and SI quantities as distinct types, so that ticks are never added to
//! radians by accident. Conversions are the e-manual's resolutions; joint calibration
//! (offset, sign) belongs to the `calib` crate, not here.

use core::f32::consts::PI;

/// Radians per position tick: 4096 ticks per turn.
pub const RAD_PER_TICK: f32 = 2.0 * PI / 4096.0;
/// Revolutions per minute per velocity unit.
pub const RPM_PER_VELOCITY_UNIT: f32 = 0.229;
/// Radians per second per velocity unit.
pub const RAD_S_PER_VELOCITY_UNIT: f32 = RPM_PER_VELOCITY_UNIT * 2.0 * PI / 60.0;

fn round_i32(x: f32) -> i32 {
    // `f32::round` is not in core; half away from zero, saturating like `as`.
    if x >= 0.0 {
        (x + 0.5) as i32
    } else {
        (x - 0.5) as i32
    }
}

/// Position in encoder ticks (Present Position, Goal Position).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct Ticks(pub i32);

/// An angle in radians.
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd, Default)]
pub struct Radians(pub f32);

impl Ticks {
    /// The raw angle `ticks × 2π/4096`, with no calibration offset.
    pub fn to_radians(self) -> Radians {
        Radians(self.0 as f32 * RAD_PER_TICK)
    }
}

impl Radians {
    /// The nearest tick.
    pub fn to_ticks(self) -> Ticks {
        Ticks(round_i32(self.0 / RAD_PER_TICK))
    }
}

/// Velocity in the register's 0.229 rpm unit (Present Velocity, Goal Velocity).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct VelocityUnits(pub i32);

/// Angular velocity in radians per second.
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd, Default)]
pub struct RadPerSec(pub f32);

impl VelocityUnits {
    /// In radians per second.
    pub fn to_rad_per_sec(self) -> RadPerSec {
        RadPerSec(self.0 as f32 * RAD_S_PER_VELOCITY_UNIT)
    }
}

impl RadPerSec {
    /// The nearest velocity unit.
    pub fn to_units(self) -> VelocityUnits {
        VelocityUnits(round_i32(self.0 / RAD_S_PER_VELOCITY_UNIT))
    }
}

/// Current in the register unit (Present Current, Goal Current). Its size in milliamps
/// depends on the model: see [`crate::table::Model::milliamps_per_unit`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct CurrentUnits(pub i16);

/// Current in milliamps.
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd, Default)]
pub struct Milliamps(pub f32);

impl CurrentUnits {
    /// In milliamps, given the model's unit size.
    pub fn to_milliamps(self, milliamps_per_unit: f32) -> Milliamps {
        Milliamps(self.0 as f32 * milliamps_per_unit)
    }
}

/// Voltage in the register's 0.1 V unit (Present Input Voltage, voltage limits).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct VoltageUnits(pub u16);

impl VoltageUnits {
    /// In volts.
    pub fn to_volts(self) -> f32 {
        self.0 as f32 * 0.1
    }
}

/// Temperature in degrees Celsius (Present Temperature, Temperature Limit).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct Celsius(pub u8);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_and_radians() {
        assert!((Ticks(1024).to_radians().0 - PI / 2.0).abs() < 1e-6);
        assert!((Ticks(-2048).to_radians().0 + PI).abs() < 1e-6);
        for t in [-5000, -1, 0, 1, 2047, 2048, 4095, 100_000] {
            assert_eq!(Ticks(t).to_radians().to_ticks(), Ticks(t));
        }
    }

    #[test]
    fn velocity_units() {
        // 1 unit = 0.229 rpm = 0.02398 rad/s.
        assert!((VelocityUnits(1).to_rad_per_sec().0 - 0.023_980_9).abs() < 1e-6);
        assert_eq!(RadPerSec(2.0 * PI / 3.0).to_units(), VelocityUnits(87));
        assert_eq!(RadPerSec(-2.0 * PI / 3.0).to_units(), VelocityUnits(-87));
    }

    #[test]
    fn current_and_voltage() {
        assert!((CurrentUnits(100).to_milliamps(1.34).0 - 134.0).abs() < 1e-3);
        assert!((VoltageUnits(120).to_volts() - 12.0).abs() < 1e-5);
    }
}
