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

/// The widest goal an X-series servo accepts (Extended Position Mode, ±256 turns).
const MAX_TICK: f64 = 1_048_575.0;
/// See [`MAX_TICK`].
const MIN_TICK: f64 = -1_048_575.0;

/// An angle that has no servo position.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum TickError {
    /// NaN or infinite.
    #[error("servo {id}: angle is not finite")]
    NotFinite {
        /// The servo.
        id: u8,
    },
    /// Beyond ±256 turns.
    #[error("servo {id}: {radians} rad is beyond the servo's position range")]
    OutOfRange {
        /// The servo.
        id: u8,
        /// The angle asked for.
        radians: f64,
    },
}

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
    ///
    /// A NaN or infinite angle, or one beyond the servo's multi-turn range, is refused rather
    /// than saturated: a float cast would turn NaN into tick 0, a real goal on a real servo.
    pub fn to_ticks(&self, radians: f64) -> Result<Ticks, TickError> {
        if !radians.is_finite() {
            return Err(TickError::NotFinite { id: self.id });
        }
        let t = ((radians - self.offset) / (RAD_PER_TICK * self.scale)).round();
        if !(MIN_TICK..=MAX_TICK).contains(&t) {
            return Err(TickError::OutOfRange { id: self.id, radians });
        }
        Ok(Ticks(t as i32))
    }

    /// An angle as this servo's encoder reports it: through ticks and back (2π/4096 rad
    /// resolution). An angle with no tick (NaN, or beyond the servo's range) comes back
    /// unchanged, for the caller's checks to see.
    pub fn quantize(&self, radians: f64) -> f64 {
        self.to_ticks(radians).map_or(radians, |t| self.to_radians(t))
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

    /// A joint angle as the encoder reports it ([`JointCalibration::quantize`]), so that a
    /// simulated observation has the resolution the robot's has.
    pub fn quantize(&self, joint: usize, radians: f64) -> f64 {
        self.joints[joint].quantize(radians)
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

    /// This calibration with each joint's reading error removed: `reading_errors[i]` is how
    /// far joint i reads above its true angle, rad (what `visa-train finetune
    /// --offsets-from-logs` fits), so its offset is lowered by as much. Limits, speeds, the
    /// valve and the plant stay as they are: the limits are the joints' true range, which a
    /// right calibration makes the readings honour.
    pub fn corrected(&self, reading_errors: &[f64; 9]) -> Calibration {
        let mut c = self.clone();
        for (j, e) in c.joints.iter_mut().zip(reading_errors) {
            j.offset -= e;
        }
        c
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A claw whose joints sit 0.05 rad above where ROBEL's map says: the map reads them
    /// 0.05 low; corrected by that error, the same ticks read the true angle (for a reversed
    /// servo too), and nothing but the joints' offsets moves.
    #[test]
    fn a_corrected_calibration_reads_true_angles() {
        let mut map = Calibration::dclaw_default();
        map.joints[4].scale = -1.0;
        let mut truth = map.clone();
        for j in truth.joints.iter_mut() {
            j.offset += 0.05;
        }
        let errors: [f64; 9] =
            core::array::from_fn(|i| map.joints[i].to_radians(Ticks(2100)) - truth.joints[i].to_radians(Ticks(2100)));
        assert!(errors.iter().all(|e| (e + 0.05).abs() < 1e-12), "{errors:?}");
        let fixed = map.corrected(&errors);
        for (f, t) in fixed.joints.iter().zip(&truth.joints) {
            assert!((f.to_radians(Ticks(1500)) - t.to_radians(Ticks(1500))).abs() < 1e-12);
            assert_eq!(
                (f.min, f.max, f.scale, f.max_velocity),
                (t.min, t.max, t.scale, t.max_velocity)
            );
        }
        assert_eq!((fixed.valve, fixed.plant), (map.valve, map.plant));
    }

    #[test]
    fn robel_zero_ticks() {
        let c = Calibration::dclaw_default();
        assert_eq!(c.ids(), [10, 11, 12, 20, 21, 22, 30, 31, 32, 50]);
        // 0 rad is tick 1024 for base joints and 2048 for the others.
        assert_eq!(c.by_id(10).unwrap().to_ticks(0.0), Ok(Ticks(1024)));
        assert_eq!(c.by_id(21).unwrap().to_ticks(0.0), Ok(Ticks(2048)));
        assert_eq!(c.valve.to_ticks(0.0), Ok(Ticks(2048)));
        assert!((c.by_id(32).unwrap().to_radians(Ticks(3072)) - FRAC_PI_2).abs() < 1e-12);
        for j in c.all() {
            for t in [0, 1000, 2048, 4095] {
                assert_eq!(j.to_ticks(j.to_radians(Ticks(t))), Ok(Ticks(t)));
            }
        }
    }

    #[test]
    fn reversed_mount() {
        let j = JointCalibration {
            scale: -1.0,
            ..Calibration::dclaw_default().joints[1]
        };
        assert_eq!(j.to_ticks(j.to_radians(Ticks(1500))), Ok(Ticks(1500)));
        assert!(j.to_radians(Ticks(2100)) < j.to_radians(Ticks(2000)));
    }

    #[test]
    fn angles_without_a_servo_position_are_refused() {
        let j = Calibration::dclaw_default().joints[4];
        assert_eq!(j.to_ticks(f64::NAN), Err(TickError::NotFinite { id: 21 }));
        assert_eq!(j.to_ticks(f64::INFINITY), Err(TickError::NotFinite { id: 21 }));
        assert!(matches!(j.to_ticks(1e9), Err(TickError::OutOfRange { id: 21, .. })));
        assert!(j.to_ticks(-1e9).is_err());
        // Many turns are still positions (extended position mode).
        assert_eq!(j.to_ticks(20.0 * core::f64::consts::PI), Ok(Ticks(2048 + 40960)));
    }
}
