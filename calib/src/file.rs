//! The calibration file: TOML, versioned, validated field by field.
//!
//! ```toml
//! version = 1
//!
//! [[joint]]
//! name = "finger1_base"      # one per joint, in qpos order (see JOINT_NAMES)
//! id = 10
//! model = "XH430-V350"
//! offset = -1.5707963        # joint angle at tick 0, rad
//! sign = 1                   # -1 for a servo mounted reversed
//! min = -0.48                # rad
//! max = 0.48
//! max_velocity = 2.0944      # rad/s
//!
//! [valve]
//! id = 50
//! model = "XH430-V350"
//! zero = -3.1415927          # valve angle at tick 0, rad: where the mark points along +x
//! sign = 1
//!
//! [plant]                    # optional: identified by `visa-calib sysid`
//! kp = 2.0
//! ```

use serde::{Deserialize, Serialize};

use crate::{Calibration, JointCalibration, JOINT_NAMES};
use dynamixel::table::{self, Model};
use dynamixel::units::RAD_S_PER_VELOCITY_UNIT;

/// The format version this build reads and writes.
pub const VERSION: u32 = 1;

/// A calibration file that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibError {
    /// Not TOML, or not the expected fields.
    #[error("calibration file does not parse: {0}")]
    Parse(String),
    /// A field with a bad value.
    #[error("calibration `{field}`: {reason}")]
    Field {
        /// Where, e.g. `joint[4] (finger2_middle).max`.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// The file cannot be read or written.
    #[error("calibration file {path}: {reason}")]
    Io {
        /// The file.
        path: String,
        /// The error.
        reason: String,
    },
}

/// Plant parameters measured by system identification, the centre of the trainer's domain
/// randomisation. Every field is optional: what was not identified keeps its nominal value.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantParams {
    /// Effective servo gain, N·m/rad.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub kp: Option<f64>,
    /// Servo response time constant, s.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub time_constant: Option<f64>,
    /// Servo dead time, s.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub delay: Option<f64>,
    /// Valve hinge damping, N·m·s/rad.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub valve_damping: Option<f64>,
    /// Valve hinge friction, N·m.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub valve_friction: Option<f64>,
}

impl PlantParams {
    /// Every present field is a finite number in its physical range for a D'Claw, or `Err`
    /// naming it (`plant.kp`, ...): a gain or time constant above zero, a delay, damping and
    /// friction at or above zero, none absurdly large. TOML accepts `nan` and `inf`, and a
    /// least-squares fit on poor data can come out negative; neither may reach a simulator.
    pub fn check(&self) -> Result<(), CalibError> {
        let fields = [
            ("kp", self.kp, false, 50.0, "N·m/rad"),
            ("time_constant", self.time_constant, false, 2.0, "s"),
            ("delay", self.delay, true, 0.5, "s"),
            ("valve_damping", self.valve_damping, true, 5.0, "N·m·s/rad"),
            ("valve_friction", self.valve_friction, true, 5.0, "N·m"),
        ];
        for (name, value, zero_ok, max, unit) in fields {
            let Some(v) = value else { continue };
            let low_ok = if zero_ok { v >= 0.0 } else { v > 0.0 };
            if !(v.is_finite() && low_ok && v <= max) {
                let low = if zero_ok { "[0" } else { "(0" };
                return Err(field(
                    format!("plant.{name}"),
                    format!("{v} {unit} is not physical: expected a number in {low}, {max}]"),
                ));
            }
        }
        Ok(())
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct JointEntry {
    name: String,
    id: u8,
    model: String,
    offset: f64,
    sign: f64,
    min: f64,
    max: f64,
    max_velocity: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ValveEntry {
    id: u8,
    model: String,
    zero: f64,
    sign: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileV1 {
    version: u32,
    joint: Vec<JointEntry>,
    valve: ValveEntry,
    #[serde(skip_serializing_if = "Option::is_none")]
    plant: Option<PlantParams>,
}

fn field(field: impl Into<String>, reason: impl Into<String>) -> CalibError {
    CalibError::Field {
        field: field.into(),
        reason: reason.into(),
    }
}

fn model(name: &str, at: &str) -> Result<Model, CalibError> {
    Model::from_name(name).ok_or_else(|| {
        let known: Vec<&str> = Model::ALL.iter().map(|m| m.name()).collect();
        field(
            format!("{at}.model"),
            format!("unknown servo model `{name}` (known: {})", known.join(", ")),
        )
    })
}

fn sign(v: f64, at: &str) -> Result<f64, CalibError> {
    if v == 1.0 || v == -1.0 {
        Ok(v)
    } else {
        Err(field(format!("{at}.sign"), format!("must be 1 or -1, not {v}")))
    }
}

impl Calibration {
    /// Parses and validates a calibration file's text.
    pub fn from_toml(text: &str) -> Result<Calibration, CalibError> {
        // Read the version first, so that a newer file says so instead of failing on a field.
        #[derive(Deserialize)]
        struct Version {
            version: Option<u32>,
        }
        let v: Version = toml::from_str(text).map_err(|e| CalibError::Parse(e.message().to_string()))?;
        match v.version {
            Some(VERSION) => {}
            Some(other) => {
                return Err(field(
                    "version",
                    format!("{other} is not supported; this build reads version {VERSION}"),
                ))
            }
            None => return Err(field("version", "missing")),
        }
        let f: FileV1 = toml::from_str(text).map_err(|e| CalibError::Parse(e.message().to_string()))?;
        for name in JOINT_NAMES {
            if !f.joint.iter().any(|j| j.name == name) {
                return Err(field("joint", format!("missing joint `{name}`")));
            }
        }
        if f.joint.len() != JOINT_NAMES.len() {
            return Err(field(
                "joint",
                format!(
                    "{} entries; a D'Claw has {} joints, one entry each",
                    f.joint.len(),
                    JOINT_NAMES.len()
                ),
            ));
        }
        let mut joints = Vec::with_capacity(9);
        for name in JOINT_NAMES {
            let (i, e) = f
                .joint
                .iter()
                .enumerate()
                .find(|(_, j)| j.name == name)
                .expect("checked above");
            let at = format!("joint[{i}] ({name})");
            let j = JointCalibration {
                id: e.id,
                model: model(&e.model, &at)?,
                offset: e.offset,
                scale: sign(e.sign, &at)?,
                min: e.min,
                max: e.max,
                max_velocity: e.max_velocity,
            };
            validate_joint(&j, &at)?;
            joints.push(j);
        }
        let at = "valve";
        let valve = JointCalibration {
            id: f.valve.id,
            model: model(&f.valve.model, at)?,
            offset: f.valve.zero,
            scale: sign(f.valve.sign, at)?,
            min: -core::f64::consts::PI,
            max: core::f64::consts::PI,
            max_velocity: f64::INFINITY,
        };
        if !valve.offset.is_finite() {
            return Err(field("valve.zero", "must be a finite angle"));
        }
        if let Some(p) = &f.plant {
            p.check()?;
        }
        let calib = Calibration {
            joints: joints.try_into().expect("nine joints"),
            valve,
            plant: f.plant,
        };
        let mut seen: Vec<(u8, String)> = Vec::new();
        for (k, j) in calib.all().enumerate() {
            let at = if k < 9 {
                format!("joint[{k}] ({}).id", JOINT_NAMES[k])
            } else {
                "valve.id".into()
            };
            if j.id > dynamixel::MAX_ID {
                return Err(field(at, format!("{} is above {}", j.id, dynamixel::MAX_ID)));
            }
            if let Some((_, other)) = seen.iter().find(|(id, _)| *id == j.id) {
                return Err(field(at, format!("ID {} is also used by {other}", j.id)));
            }
            seen.push((j.id, at));
        }
        Ok(calib)
    }

    /// The calibration as a file's text.
    pub fn to_toml(&self) -> String {
        let f = FileV1 {
            version: VERSION,
            joint: self
                .joints
                .iter()
                .zip(JOINT_NAMES)
                .map(|(j, name)| JointEntry {
                    name: name.to_string(),
                    id: j.id,
                    model: j.model.name().to_string(),
                    offset: j.offset,
                    sign: j.scale,
                    min: j.min,
                    max: j.max,
                    max_velocity: j.max_velocity,
                })
                .collect(),
            valve: ValveEntry {
                id: self.valve.id,
                model: self.valve.model.name().to_string(),
                zero: self.valve.offset,
                sign: self.valve.scale,
            },
            plant: self.plant.clone(),
        };
        toml::to_string_pretty(&f).expect("a calibration always serialises")
    }

    /// Reads and validates a calibration file.
    pub fn load(path: &std::path::Path) -> Result<Calibration, CalibError> {
        let text = std::fs::read_to_string(path).map_err(|e| CalibError::Io {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        Self::from_toml(&text)
    }

    /// Writes a calibration file.
    pub fn save(&self, path: &std::path::Path) -> Result<(), CalibError> {
        std::fs::write(path, self.to_toml()).map_err(|e| CalibError::Io {
            path: path.display().to_string(),
            reason: e.to_string(),
        })
    }
}

fn validate_joint(j: &JointCalibration, at: &str) -> Result<(), CalibError> {
    for (name, v) in [
        ("offset", j.offset),
        ("min", j.min),
        ("max", j.max),
        ("max_velocity", j.max_velocity),
    ] {
        if !v.is_finite() {
            return Err(field(format!("{at}.{name}"), "must be a finite number"));
        }
    }
    if j.min >= j.max {
        return Err(field(
            format!("{at}.min"),
            format!("{} is not below max {}", j.min, j.max),
        ));
    }
    // In position mode a servo reaches ticks 0..=4095 (its position limits).
    let (lo, hi) = (table::MIN_POSITION_LIMIT.min, table::MAX_POSITION_LIMIT.max);
    for (name, v) in [("min", j.min), ("max", j.max)] {
        let t = j.to_ticks(v).map_or(i32::MAX, |t| t.0);
        if !(lo..=hi).contains(&t) {
            return Err(field(
                format!("{at}.{name}"),
                format!("{v} rad is tick {t}, outside the servo's {lo}..{hi}"),
            ));
        }
    }
    let servo_max = j.model.default_value(&table::VELOCITY_LIMIT) as f64 * RAD_S_PER_VELOCITY_UNIT as f64;
    if j.max_velocity <= 0.0 || j.max_velocity > servo_max {
        return Err(field(
            format!("{at}.max_velocity"),
            format!(
                "{} rad/s is outside (0, {servo_max:.2}], the {}'s velocity limit",
                j.max_velocity,
                j.model.name()
            ),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_file_round_trips_and_is_robels_map() {
        let c = Calibration::dclaw_default();
        let text = c.to_toml();
        assert!(text.contains("version = 1") && text.contains("finger2_middle"));
        assert_eq!(Calibration::from_toml(&text).unwrap(), c);
    }

    fn edit(f: impl FnOnce(&mut toml::Value)) -> Result<Calibration, CalibError> {
        let mut v: toml::Value = toml::from_str(&Calibration::dclaw_default().to_toml()).unwrap();
        f(&mut v);
        Calibration::from_toml(&toml::to_string(&v).unwrap())
    }

    fn joint(v: &mut toml::Value, i: usize) -> &mut toml::Table {
        v["joint"].as_array_mut().unwrap()[i].as_table_mut().unwrap()
    }

    #[test]
    fn validation_names_the_field() {
        let msg = |r: Result<Calibration, CalibError>| r.unwrap_err().to_string();
        let e = msg(edit(|v| {
            joint(v, 4).insert("id".into(), 10.into());
        }));
        assert_eq!(
            e,
            "calibration `joint[4] (finger2_middle).id`: ID 10 is also used by joint[0] (finger1_base).id"
        );
        let e = msg(edit(|v| {
            joint(v, 2).insert("max".into(), 4.0.into());
        }));
        assert!(
            e.starts_with("calibration `joint[2] (finger1_distal).max`: 4 rad is tick"),
            "{e}"
        );
        assert!(e.contains("outside the servo's 0..4095"), "{e}");
        let e = msg(edit(|v| {
            v["joint"].as_array_mut().unwrap().remove(7);
        }));
        assert_eq!(e, "calibration `joint`: missing joint `finger3_middle`");
        let e = msg(edit(|v| {
            joint(v, 0).insert("sign".into(), 2.into());
        }));
        assert!(e.contains("joint[0] (finger1_base).sign`: must be 1 or -1"), "{e}");
        let e = msg(edit(|v| {
            joint(v, 1).insert("model".into(), "AX-12".into());
        }));
        assert!(e.contains("unknown servo model `AX-12`"), "{e}");
        let e = msg(edit(|v| {
            joint(v, 3).insert("max_velocity".into(), 50.0.into());
        }));
        assert!(e.contains("max_velocity`: 50 rad/s is outside"), "{e}");
        let e = msg(edit(|v| {
            v.as_table_mut().unwrap().insert("version".into(), 2.into());
        }));
        assert!(e.contains("`version`: 2 is not supported"), "{e}");
        let e = msg(edit(|v| {
            v["valve"].as_table_mut().unwrap().insert("id".into(), 31.into());
        }));
        assert!(e.contains("`valve.id`: ID 31 is also used by joint[7]"), "{e}");
        assert!(matches!(
            Calibration::from_toml("not = [toml"),
            Err(CalibError::Parse(_))
        ));
        let e = msg(edit(|v| {
            v.as_table_mut().unwrap().insert("colour".into(), "red".into());
        }));
        assert!(e.contains("unknown field"), "{e}");
    }

    #[test]
    fn plant_block_is_optional() {
        let mut c = Calibration::dclaw_default();
        c.plant = Some(PlantParams {
            kp: Some(1.7),
            valve_damping: Some(0.05),
            ..PlantParams::default()
        });
        let back = Calibration::from_toml(&c.to_toml()).unwrap();
        assert_eq!(back.plant, c.plant);
    }

    #[test]
    fn plant_fields_must_be_physical() {
        let msg = |f: &str| {
            let text = format!("{}\n[plant]\n{f}\n", Calibration::dclaw_default().to_toml());
            Calibration::from_toml(&text).unwrap_err().to_string()
        };
        assert!(
            msg("kp = nan").contains("`plant.kp`: NaN N·m/rad is not physical"),
            "{}",
            msg("kp = nan")
        );
        assert!(msg("kp = -1.0").contains("`plant.kp`"));
        assert!(msg("kp = 0.0").contains("`plant.kp`"), "a zero gain moves nothing");
        assert!(msg("valve_damping = -0.1").contains("`plant.valve_damping`"));
        assert!(msg("valve_friction = inf").contains("`plant.valve_friction`"));
        assert!(msg("time_constant = 0.0").contains("`plant.time_constant`"));
        assert!(msg("delay = -0.01").contains("`plant.delay`"));
        let ok = format!(
            "{}\n[plant]\nkp = 1.2\nvalve_damping = 0.0\nvalve_friction = 0.02\ndelay = 0.0\n",
            Calibration::dclaw_default().to_toml()
        );
        assert!(Calibration::from_toml(&ok).is_ok());
    }
}
