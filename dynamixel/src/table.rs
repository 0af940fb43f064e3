//! The X-series control table (XH430 and XM430, firmware with Protocol 2.0): every register's
//! name, address, size, access, memory area, unit, range and factory default.
//!
//! The parts named in [`Model`] share this layout; they differ in a few defaults and ranges
//! and in the size of the current unit, which [`Model`] supplies. The HIL harness's virtual
//! servos are built from this table, so it is the single source of truth for both sides.

use crate::units::{RAD_PER_TICK, RAD_S_PER_VELOCITY_UNIT};

/// Who may touch a register over the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// Read only.
    Read,
    /// Read and write.
    ReadWrite,
}

/// Where a register lives. EEPROM registers are persistent and locked while torque is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Area {
    /// Persistent; writable only with Torque Enable off.
    Eeprom,
    /// Volatile.
    Ram,
}

/// What a register's raw value counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Unit {
    /// A plain number, code or bit field.
    Raw,
    /// Encoder ticks: 2π/4096 rad.
    Position,
    /// 0.229 rpm.
    Velocity,
    /// Model-dependent milliamps (1.34 mA on the V series, 2.69 mA on the W series).
    Current,
    /// 0.1 V.
    Voltage,
    /// 1 °C.
    Temperature,
    /// 885 = 100 % PWM.
    Pwm,
    /// 214.577 rev/min².
    Acceleration,
    /// 2 µs (Return Delay Time).
    ReturnDelay,
    /// 20 ms (Bus Watchdog).
    Watchdog,
    /// 1 ms (Realtime Tick).
    Millisecond,
}

impl Unit {
    /// SI value of one raw unit and its symbol, or `None` for [`Unit::Raw`]. Current needs
    /// the model's unit size.
    pub fn si(self, milliamps_per_unit: f32) -> Option<(f32, &'static str)> {
        Some(match self {
            Unit::Raw => return None,
            Unit::Position => (RAD_PER_TICK, "rad"),
            Unit::Velocity => (RAD_S_PER_VELOCITY_UNIT, "rad/s"),
            Unit::Current => (milliamps_per_unit, "mA"),
            Unit::Voltage => (0.1, "V"),
            Unit::Temperature => (1.0, "°C"),
            Unit::Pwm => (100.0 / 885.0, "%"),
            Unit::Acceleration => (214.577, "rev/min²"),
            Unit::ReturnDelay => (2.0, "µs"),
            Unit::Watchdog => (20.0, "ms"),
            Unit::Millisecond => (1.0, "ms"),
        })
    }
}

/// One register of the control table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Register {
    /// snake_case name, as the `dxl` CLI accepts it (`present_position`).
    pub name: &'static str,
    /// Start address.
    pub address: u16,
    /// Size in bytes: 1, 2 or 4.
    pub size: u8,
    /// Read-only or read-write.
    pub access: Access,
    /// EEPROM or RAM.
    pub area: Area,
    /// What the raw value counts.
    pub unit: Unit,
    /// Whether the value is two's complement.
    pub signed: bool,
    /// Smallest value a write may carry (XM430-W350 figures; see [`Model::range`]). Goal
    /// Position is further held inside the position limits in position mode.
    pub min: i32,
    /// Largest value a write may carry.
    pub max: i32,
    /// Factory default (XM430-W350 figures; see [`Model::default_value`]).
    pub default: i32,
}

impl Register {
    /// Interprets `bytes` (little-endian, `size` of them) as this register's value.
    /// Returns `None` if the slice has another length.
    pub fn decode(&self, bytes: &[u8]) -> Option<i32> {
        if bytes.len() != self.size as usize {
            return None;
        }
        Some(match (self.size, self.signed) {
            (1, false) => bytes[0] as i32,
            (1, true) => bytes[0] as i8 as i32,
            (2, false) => u16::from_le_bytes([bytes[0], bytes[1]]) as i32,
            (2, true) => i16::from_le_bytes([bytes[0], bytes[1]]) as i32,
            (4, _) => i32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]),
            _ => return None,
        })
    }

    /// Little-endian bytes of `value` for this register, in the first `size` bytes of the result.
    pub fn encode(&self, value: i32) -> [u8; 4] {
        value.to_le_bytes()
    }

    /// The bytes of `value`, trimmed to the register's size.
    pub fn encode_into<'b>(&self, value: i32, out: &'b mut [u8; 4]) -> &'b [u8] {
        *out = value.to_le_bytes();
        &out[..self.size as usize]
    }

    /// Whether `value` fits this register's size and sign at all.
    pub fn representable(&self, value: i64) -> bool {
        match (self.size, self.signed) {
            (1, false) => (0..=u8::MAX as i64).contains(&value),
            (1, true) => (i8::MIN as i64..=i8::MAX as i64).contains(&value),
            (2, false) => (0..=u16::MAX as i64).contains(&value),
            (2, true) => (i16::MIN as i64..=i16::MAX as i64).contains(&value),
            _ => (i32::MIN as i64..=i32::MAX as i64).contains(&value),
        }
    }

    /// Byte range `[address, address + size)`.
    pub fn span(&self) -> core::ops::Range<u16> {
        self.address..self.address + self.size as u16
    }
}

macro_rules! registers {
    ($( $konst:ident = $name:literal, $addr:literal, $size:literal, $acc:ident, $area:ident, $unit:ident, $signed:literal, $min:expr, $max:expr, $default:expr; )*) => {
        $(
            #[doc = concat!("`", $name, "` at address ", stringify!($addr), ".")]
            pub const $konst: Register = Register {
                name: $name,
                address: $addr,
                size: $size,
                access: Access::$acc,
                area: Area::$area,
                unit: Unit::$unit,
                signed: $signed,
                min: $min,
                max: $max,
                default: $default,
            };
        )*
        /// Every named register, by address.
        pub const X_SERIES: &[Register] = &[$($konst),*];
    };
}

registers! {
    MODEL_NUMBER = "model_number", 0, 2, Read, Eeprom, Raw, false, 0, 65535, 1020;
    MODEL_INFORMATION = "model_information", 2, 4, Read, Eeprom, Raw, false, i32::MIN, i32::MAX, 0;
    FIRMWARE_VERSION = "firmware_version", 6, 1, Read, Eeprom, Raw, false, 0, 255, 45;
    ID = "id", 7, 1, ReadWrite, Eeprom, Raw, false, 0, 252, 1;
    BAUD_RATE = "baud_rate", 8, 1, ReadWrite, Eeprom, Raw, false, 0, 7, 1;
    RETURN_DELAY_TIME = "return_delay_time", 9, 1, ReadWrite, Eeprom, ReturnDelay, false, 0, 254, 250;
    DRIVE_MODE = "drive_mode", 10, 1, ReadWrite, Eeprom, Raw, false, 0, 13, 0;
    OPERATING_MODE = "operating_mode", 11, 1, ReadWrite, Eeprom, Raw, false, 0, 16, 3;
    SECONDARY_ID = "secondary_id", 12, 1, ReadWrite, Eeprom, Raw, false, 0, 255, 255;
    PROTOCOL_TYPE = "protocol_type", 13, 1, ReadWrite, Eeprom, Raw, false, 1, 2, 2;
    HOMING_OFFSET = "homing_offset", 20, 4, ReadWrite, Eeprom, Position, true, -1_044_479, 1_044_479, 0;
    MOVING_THRESHOLD = "moving_threshold", 24, 4, ReadWrite, Eeprom, Velocity, false, 0, 1023, 10;
    TEMPERATURE_LIMIT = "temperature_limit", 31, 1, ReadWrite, Eeprom, Temperature, false, 0, 100, 80;
    MAX_VOLTAGE_LIMIT = "max_voltage_limit", 32, 2, ReadWrite, Eeprom, Voltage, false, 95, 160, 160;
    MIN_VOLTAGE_LIMIT = "min_voltage_limit", 34, 2, ReadWrite, Eeprom, Voltage, false, 95, 160, 95;
    PWM_LIMIT = "pwm_limit", 36, 2, ReadWrite, Eeprom, Pwm, false, 0, 885, 885;
    CURRENT_LIMIT = "current_limit", 38, 2, ReadWrite, Eeprom, Current, false, 0, 1193, 1193;
    ACCELERATION_LIMIT = "acceleration_limit", 40, 4, ReadWrite, Eeprom, Acceleration, false, 0, 32767, 32767;
    VELOCITY_LIMIT = "velocity_limit", 44, 4, ReadWrite, Eeprom, Velocity, false, 0, 1023, 200;
    MAX_POSITION_LIMIT = "max_position_limit", 48, 4, ReadWrite, Eeprom, Position, false, 0, 4095, 4095;
    MIN_POSITION_LIMIT = "min_position_limit", 52, 4, ReadWrite, Eeprom, Position, false, 0, 4095, 0;
    SHUTDOWN = "shutdown", 63, 1, ReadWrite, Eeprom, Raw, false, 0, 255, 52;
    TORQUE_ENABLE = "torque_enable", 64, 1, ReadWrite, Ram, Raw, false, 0, 1, 0;
    LED = "led", 65, 1, ReadWrite, Ram, Raw, false, 0, 1, 0;
    STATUS_RETURN_LEVEL = "status_return_level", 68, 1, ReadWrite, Ram, Raw, false, 0, 2, 2;
    REGISTERED_INSTRUCTION = "registered_instruction", 69, 1, Read, Ram, Raw, false, 0, 1, 0;
    HARDWARE_ERROR_STATUS = "hardware_error_status", 70, 1, Read, Ram, Raw, false, 0, 255, 0;
    VELOCITY_I_GAIN = "velocity_i_gain", 76, 2, ReadWrite, Ram, Raw, false, 0, 16383, 1920;
    VELOCITY_P_GAIN = "velocity_p_gain", 78, 2, ReadWrite, Ram, Raw, false, 0, 16383, 100;
    POSITION_D_GAIN = "position_d_gain", 80, 2, ReadWrite, Ram, Raw, false, 0, 16383, 0;
    POSITION_I_GAIN = "position_i_gain", 82, 2, ReadWrite, Ram, Raw, false, 0, 16383, 0;
    POSITION_P_GAIN = "position_p_gain", 84, 2, ReadWrite, Ram, Raw, false, 0, 16383, 800;
    FEEDFORWARD_2ND_GAIN = "feedforward_2nd_gain", 88, 2, ReadWrite, Ram, Raw, false, 0, 16383, 0;
    FEEDFORWARD_1ST_GAIN = "feedforward_1st_gain", 90, 2, ReadWrite, Ram, Raw, false, 0, 16383, 0;
    BUS_WATCHDOG = "bus_watchdog", 98, 1, ReadWrite, Ram, Watchdog, true, 0, 127, 0;
    GOAL_PWM = "goal_pwm", 100, 2, ReadWrite, Ram, Pwm, true, -885, 885, 0;
    GOAL_CURRENT = "goal_current", 102, 2, ReadWrite, Ram, Current, true, -1193, 1193, 0;
    GOAL_VELOCITY = "goal_velocity", 104, 4, ReadWrite, Ram, Velocity, true, -1023, 1023, 0;
    PROFILE_ACCELERATION = "profile_acceleration", 108, 4, ReadWrite, Ram, Acceleration, false, 0, 32767, 0;
    PROFILE_VELOCITY = "profile_velocity", 112, 4, ReadWrite, Ram, Velocity, false, 0, 32767, 0;
    GOAL_POSITION = "goal_position", 116, 4, ReadWrite, Ram, Position, true, -1_048_575, 1_048_575, 0;
    REALTIME_TICK = "realtime_tick", 120, 2, Read, Ram, Millisecond, false, 0, 32767, 0;
    MOVING = "moving", 122, 1, Read, Ram, Raw, false, 0, 1, 0;
    MOVING_STATUS = "moving_status", 123, 1, Read, Ram, Raw, false, 0, 255, 0;
    PRESENT_PWM = "present_pwm", 124, 2, Read, Ram, Pwm, true, -885, 885, 0;
    PRESENT_CURRENT = "present_current", 126, 2, Read, Ram, Current, true, -1193, 1193, 0;
    PRESENT_VELOCITY = "present_velocity", 128, 4, Read, Ram, Velocity, true, i32::MIN, i32::MAX, 0;
    PRESENT_POSITION = "present_position", 132, 4, Read, Ram, Position, true, i32::MIN, i32::MAX, 0;
    VELOCITY_TRAJECTORY = "velocity_trajectory", 136, 4, Read, Ram, Velocity, true, i32::MIN, i32::MAX, 0;
    POSITION_TRAJECTORY = "position_trajectory", 140, 4, Read, Ram, Position, true, i32::MIN, i32::MAX, 0;
    PRESENT_INPUT_VOLTAGE = "present_input_voltage", 144, 2, Read, Ram, Voltage, false, 0, 65535, 0;
    PRESENT_TEMPERATURE = "present_temperature", 146, 1, Read, Ram, Temperature, false, 0, 255, 0;
    BACKUP_READY = "backup_ready", 147, 1, Read, Ram, Raw, false, 0, 1, 0;
}

/// First Indirect Address register; 28 of them, 2 bytes each, then again from 578.
pub const INDIRECT_ADDRESS_1: u16 = 168;
/// First Indirect Data register; 28 of them, 1 byte each, then again from 634.
pub const INDIRECT_DATA_1: u16 = 224;
/// Bytes of control table an X-series servo exposes (up to the second indirect data block).
pub const CONTROL_TABLE_SIZE: usize = 662;

/// The block the D'Claw reads every tick: Present Current, Velocity and Position, 10 bytes
/// from address 126.
pub const PRESENT_STATE: (u16, u16) = (PRESENT_CURRENT.address, 10);

/// One servo's [`PRESENT_STATE`] block, decoded (raw register units).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PresentState {
    /// Present Current.
    pub current: i16,
    /// Present Velocity.
    pub velocity: i32,
    /// Present Position.
    pub position: i32,
}

impl PresentState {
    /// Decodes the 10 little-endian bytes from address 126; `None` if `d` is shorter.
    pub fn decode(d: &[u8]) -> Option<PresentState> {
        let d: &[u8; 10] = d.get(..10)?.try_into().ok()?;
        Some(PresentState {
            current: i16::from_le_bytes([d[0], d[1]]),
            velocity: i32::from_le_bytes([d[2], d[3], d[4], d[5]]),
            position: i32::from_le_bytes([d[6], d[7], d[8], d[9]]),
        })
    }
}

/// Operating Mode values.
pub mod operating_mode {
    /// Current (torque) control.
    pub const CURRENT: u8 = 0;
    /// Velocity control.
    pub const VELOCITY: u8 = 1;
    /// Position control within one turn (the D'Claw's mode).
    pub const POSITION: u8 = 3;
    /// Multi-turn position control.
    pub const EXTENDED_POSITION: u8 = 4;
    /// Position control with a current limit.
    pub const CURRENT_BASED_POSITION: u8 = 5;
    /// Direct PWM.
    pub const PWM: u8 = 16;
}

/// Looks a register up by its snake_case name (case-insensitive; `-` and spaces are taken as `_`).
pub fn by_name(name: &str) -> Option<&'static Register> {
    X_SERIES.iter().find(|r| {
        r.name.len() == name.len()
            && r.name.bytes().zip(name.bytes()).all(|(a, b)| {
                let b = match b {
                    b'-' | b' ' => b'_',
                    b => b.to_ascii_lowercase(),
                };
                a == b
            })
    })
}

/// The register that starts at `address`.
pub fn by_address(address: u16) -> Option<&'static Register> {
    X_SERIES.iter().find(|r| r.address == address)
}

/// Baud rates by Baud Rate register value (0..=7).
pub const BAUD_RATES: [u32; 8] = [
    9_600, 57_600, 115_200, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 4_500_000,
];

/// The Baud Rate register value for a baud rate.
pub fn baud_code(baud: u32) -> Option<u8> {
    BAUD_RATES.iter().position(|&b| b == baud).map(|i| i as u8)
}

/// Servo models that use this table.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Model {
    /// XH430-V210, model number 1050.
    Xh430V210,
    /// XH430-V350, model number 1040.
    Xh430V350,
    /// XH430-W210, model number 1010.
    Xh430W210,
    /// XH430-W350, model number 1000.
    Xh430W350,
    /// XM430-W210, model number 1030.
    Xm430W210,
    /// XM430-W350, model number 1020.
    Xm430W350,
}

impl Model {
    /// Every supported model.
    pub const ALL: [Model; 6] = [
        Model::Xh430V210,
        Model::Xh430V350,
        Model::Xh430W210,
        Model::Xh430W350,
        Model::Xm430W210,
        Model::Xm430W350,
    ];

    /// The Model Number register's value.
    pub fn number(self) -> u16 {
        match self {
            Model::Xh430V210 => 1050,
            Model::Xh430V350 => 1040,
            Model::Xh430W210 => 1010,
            Model::Xh430W350 => 1000,
            Model::Xm430W210 => 1030,
            Model::Xm430W350 => 1020,
        }
    }

    /// The model with this number.
    pub fn from_number(number: u16) -> Option<Model> {
        Self::ALL.into_iter().find(|m| m.number() == number)
    }

    /// Product name.
    pub fn name(self) -> &'static str {
        match self {
            Model::Xh430V210 => "XH430-V210",
            Model::Xh430V350 => "XH430-V350",
            Model::Xh430W210 => "XH430-W210",
            Model::Xh430W350 => "XH430-W350",
            Model::Xm430W210 => "XM430-W210",
            Model::Xm430W350 => "XM430-W350",
        }
    }

    /// The model with this product name (case-insensitive, e.g. `XH430-V350`).
    pub fn from_name(name: &str) -> Option<Model> {
        Self::ALL.into_iter().find(|m| m.name().eq_ignore_ascii_case(name))
    }

    /// Size of one current unit: 1.34 mA on the V series, 2.69 mA on the W series.
    pub fn milliamps_per_unit(self) -> f32 {
        match self {
            Model::Xh430V210 | Model::Xh430V350 => 1.34,
            _ => 2.69,
        }
    }

    fn is_v_series(self) -> bool {
        matches!(self, Model::Xh430V210 | Model::Xh430V350)
    }

    /// Writable range of `reg` on this model (the voltage and current limits differ).
    pub fn range(self, reg: &Register) -> (i32, i32) {
        let current_max = self.default_value(&CURRENT_LIMIT);
        match reg.address {
            a if a == MAX_VOLTAGE_LIMIT.address || a == MIN_VOLTAGE_LIMIT.address => {
                if self.is_v_series() {
                    (110, 300)
                } else {
                    (95, 160)
                }
            }
            a if a == CURRENT_LIMIT.address => (0, current_max),
            a if a == GOAL_CURRENT.address => (-current_max, current_max),
            _ => (reg.min, reg.max),
        }
    }

    /// Factory default of `reg` on this model.
    pub fn default_value(self, reg: &Register) -> i32 {
        match reg.address {
            a if a == MODEL_NUMBER.address => self.number() as i32,
            a if a == CURRENT_LIMIT.address => match self {
                Model::Xh430V210 | Model::Xh430V350 => 689,
                Model::Xh430W210 | Model::Xh430W350 => 648,
                Model::Xm430W210 | Model::Xm430W350 => 1193,
            },
            a if a == VELOCITY_LIMIT.address => match self {
                Model::Xh430V210 => 300,
                Model::Xh430V350 => 210,
                Model::Xh430W210 => 420,
                Model::Xh430W350 => 280,
                Model::Xm430W210 => 330,
                Model::Xm430W350 => 200,
            },
            a if a == MAX_VOLTAGE_LIMIT.address => {
                if self.is_v_series() {
                    300
                } else {
                    160
                }
            }
            a if a == MIN_VOLTAGE_LIMIT.address => {
                if self.is_v_series() {
                    110
                } else {
                    95
                }
            }
            a if a == POSITION_P_GAIN.address => match self {
                Model::Xm430W210 | Model::Xm430W350 => 800,
                _ => 900,
            },
            _ => reg.default,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_is_sorted_and_non_overlapping() {
        for pair in X_SERIES.windows(2) {
            assert!(
                pair[0].address + pair[0].size as u16 <= pair[1].address,
                "{} overlaps {}",
                pair[0].name,
                pair[1].name
            );
        }
        assert!(X_SERIES.iter().all(|r| matches!(r.size, 1 | 2 | 4)));
        assert!(X_SERIES.last().unwrap().span().end as usize <= CONTROL_TABLE_SIZE);
    }

    #[test]
    fn dclaw_registers_match_the_robot_doc() {
        // Addresses and sizes from docs/dclaw.md.
        for (name, addr, size) in [
            ("torque_enable", 64, 1),
            ("hardware_error_status", 70, 1),
            ("goal_position", 116, 4),
            ("present_current", 126, 2),
            ("present_velocity", 128, 4),
            ("present_position", 132, 4),
            ("present_input_voltage", 144, 2),
            ("present_temperature", 146, 1),
            ("operating_mode", 11, 1),
            ("return_delay_time", 9, 1),
            ("status_return_level", 68, 1),
            ("bus_watchdog", 98, 1),
            ("position_p_gain", 84, 2),
            ("position_i_gain", 82, 2),
            ("position_d_gain", 80, 2),
        ] {
            let r = by_name(name).unwrap();
            assert_eq!((r.address, r.size), (addr, size), "{name}");
            assert_eq!(by_address(addr), Some(r));
        }
        assert_eq!(by_name("Present-Position"), Some(&PRESENT_POSITION));
        assert_eq!(by_name("nope"), None);
        assert_eq!(PRESENT_STATE, (126, 10));
        let s = PresentState::decode(&[0xfe, 0xff, 5, 0, 0, 0, 0x00, 0x08, 0, 0]).unwrap();
        assert_eq!(
            s,
            PresentState {
                current: -2,
                velocity: 5,
                position: 2048
            }
        );
        assert_eq!(PresentState::decode(&[0; 9]), None);
        assert_eq!(PRESENT_POSITION.span().end, 136);
    }

    #[test]
    fn signed_decoding() {
        assert_eq!(PRESENT_CURRENT.decode(&[0xFF, 0xFF]), Some(-1));
        assert_eq!(PRESENT_VELOCITY.decode(&[0xFE, 0xFF, 0xFF, 0xFF]), Some(-2));
        assert_eq!(MODEL_NUMBER.decode(&[0x06, 0x04]), Some(1030));
        assert_eq!(MODEL_NUMBER.decode(&[0x06]), None);
        let mut out = [0; 4];
        assert_eq!(GOAL_CURRENT.encode_into(-2, &mut out), &[0xFE, 0xFF]);
        assert!(TORQUE_ENABLE.representable(255) && !TORQUE_ENABLE.representable(256));
        assert!(GOAL_PWM.representable(-885) && !PRESENT_TEMPERATURE.representable(-1));
    }

    #[test]
    fn models() {
        for m in Model::ALL {
            assert_eq!(Model::from_number(m.number()), Some(m));
            assert_eq!(Model::from_name(&m.name().to_lowercase()), Some(m));
            assert_eq!(m.default_value(&MODEL_NUMBER), m.number() as i32);
        }
        assert_eq!(Model::Xh430V350.milliamps_per_unit(), 1.34);
        assert_eq!(Model::Xm430W350.milliamps_per_unit(), 2.69);
        assert_eq!(Model::Xh430V350.range(&GOAL_CURRENT), (-689, 689));
        assert_eq!(baud_code(1_000_000), Some(3));
        assert_eq!(baud_code(12345), None);
    }
}
