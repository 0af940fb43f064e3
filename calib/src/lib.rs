//! Calibration of a physical D'Claw: which servo is which joint, and the one map between servo
//! ticks and joint radians.
//!
//! Every side that turns ticks into angles — the runtime, the HIL harness's virtual claw, the
//! simulator's observation model — calls [`JointCalibration::to_radians`] and
//! [`JointCalibration::to_ticks`], so a policy cannot see a different angle on the robot than
//! it was trained on. The defaults reproduce ROBEL's map (`docs/dclaw.md`):
//! `q = ticks · 2π/4096 · scale + offset`.
//!
//! Calibration files are TOML ([`mod@file`]): versioned, validated field by field, and the default
//! file reproduces ROBEL's map.

use core::f64::consts::{FRAC_PI_2, FRAC_PI_3, PI};

use dynamixel::table::Model;
use dynamixel::units::Ticks;

pub mod file;
pub mod sysid;
pub use file::{CalibError, PlantParams};

/// Radians per tick in f64 (the `dynamixel` crate's constant is f32, for no_std targets).
const RAD_PER_TICK: f64 = 2.0 * PI / 4096.0;

/// One joint's calibration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointCalibration {
    /// Servo ID on the bus.
    pub id: u8,
    /// The servo's model.
    pub model: Model,
    /// Angle in radians at tick 0 (for scale +1).
    pub offset: f64,
    /// +1, or −1 for a servo mounted reversed.
    pub scale: f64,
    /// Lowest allowed angle, rad.
    pub min: f64,
    /// Highest allowed angle, rad.
    pub max: f64,
    /// Largest allowed speed, rad/s.
    pub max_velocity: f64,
}

impl JointCalibration {
    /// Joint angle in radians for a servo position.
    pub fn to_radians(&self, ticks: Ticks) -> f64 {
        ticks.0 as f64 * RAD_PER_TICK * self.scale + self.offset
    }

    /// Nearest servo position for a joint angle.
    pub fn to_ticks(&self, radians: f64) -> Ticks {
        Ticks(((radians - self.offset) / (RAD_PER_TICK * self.scale)).round() as i32)
    }

    /// Joint velocity in rad/s for a servo velocity in rad/s (the sign follows the mount).
    pub fn to_joint_velocity(&self, servo_rad_per_sec: f64) -> f64 {
        servo_rad_per_sec * self.scale
    }
}

/// Calibration of the nine finger joints (qpos order 0..8) and the valve.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// Finger joints: finger 1 base, middle, distal; finger 2 ...; finger 3 ...
    pub joints: [JointCalibration; 9],
    /// The valve motor.
    pub valve: JointCalibration,
    /// Identified plant parameters, if a system identification has been run.
    pub plant: Option<PlantParams>,
}

/// ROBEL's reset pose, (0, −π/3, π/3) per finger: the pose `visa-calib zero` measures in.
/// (The same pose as `visa_runtime::contract::RESET_POSE`, which this crate cannot depend on;
/// `tests/tests/calibration.rs` checks that the two agree.)
pub fn reset_pose() -> [f64; 9] {
    core::array::from_fn(|i| [0.0, -FRAC_PI_3, FRAC_PI_3][i % 3])
}

/// Joint names in qpos order, as calibration files spell them.
pub const JOINT_NAMES: [&str; 9] = [
    "finger1_base",
    "finger1_middle",
    "finger1_distal",
    "finger2_base",
    "finger2_middle",
    "finger2_distal",
    "finger3_base",
    "finger3_middle",
    "finger3_distal",
];

impl Calibration {
    /// ROBEL's defaults: base joints offset −π/2 (0 rad at tick 1024), middle and distal
    /// joints and the valve −π (0 rad at tick 2048); limits base ±0.48, middle ±π/3, distal
    /// ±π/2 rad; speed 2π/3 rad/s; valve (−π, π].
    pub fn dclaw_default() -> Calibration {
        let joint = |finger: u8, k: u8| {
            let (offset, limit) = match k {
                0 => (-FRAC_PI_2, 0.48),
                1 => (-PI, FRAC_PI_3),
                _ => (-PI, FRAC_PI_2),
            };
            JointCalibration {
                id: 10 * (finger + 1) + k,
                model: Model::Xh430V350,
                offset,
                scale: 1.0,
                min: -limit,
                max: limit,
                max_velocity: 2.0 * PI / 3.0,
            }
        };
        Calibration {
            joints: core::array::from_fn(|i| joint(i as u8 / 3, i as u8 % 3)),
            valve: JointCalibration {
                id: 50,
                model: Model::Xh430V350,
                offset: -PI,
                scale: 1.0,
                min: -PI,
                max: PI,
                max_velocity: f64::INFINITY,
            },
            plant: None,
        }
    }

    /// A joint angle as the encoder reports it: through ticks and back, so that a simulated
    /// observation has the resolution the robot's has (2π/4096 rad).
    pub fn quantize(&self, joint: usize, radians: f64) -> f64 {
        let j = &self.joints[joint];
        j.to_radians(j.to_ticks(radians))
    }

    /// Every calibrated servo: the nine joints, then the valve.
    pub fn all(&self) -> impl Iterator<Item = &JointCalibration> {
        self.joints.iter().chain(core::iter::once(&self.valve))
    }

    /// The calibration of servo `id`.
    pub fn by_id(&self, id: u8) -> Option<&JointCalibration> {
        self.all().find(|j| j.id == id)
    }

    /// Servo IDs in bus order: 10-12, 20-22, 30-32, 50.
    pub fn ids(&self) -> [u8; 10] {
        let mut ids = [0u8; 10];
        for (slot, j) in ids.iter_mut().zip(self.all()) {
            *slot = j.id;
        }
        ids
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robel_zero_ticks() {
        let c = Calibration::dclaw_default();
        assert_eq!(c.ids(), [10, 11, 12, 20, 21, 22, 30, 31, 32, 50]);
        // 0 rad is tick 1024 for base joints and 2048 for the others.
        assert_eq!(c.by_id(10).unwrap().to_ticks(0.0), Ticks(1024));
        assert_eq!(c.by_id(21).unwrap().to_ticks(0.0), Ticks(2048));
        assert_eq!(c.valve.to_ticks(0.0), Ticks(2048));
        assert!((c.by_id(32).unwrap().to_radians(Ticks(3072)) - FRAC_PI_2).abs() < 1e-12);
        for j in c.all() {
            for t in [0, 1000, 2048, 4095] {
                assert_eq!(j.to_ticks(j.to_radians(Ticks(t))), Ticks(t));
            }
        }
    }

    #[test]
    fn reversed_mount() {
        let j = JointCalibration {
            scale: -1.0,
            ..Calibration::dclaw_default().joints[1]
        };
        assert_eq!(j.to_ticks(j.to_radians(Ticks(1500))), Ticks(1500));
        assert!(j.to_radians(Ticks(2100)) < j.to_radians(Ticks(2000)));
    }
}
