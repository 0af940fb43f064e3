//! The error byte of a status packet and the Hardware Error Status register.
//!
//! ROBEL's driver ignores both. We decode them so that the runtime can stop a servo that
//! overheats instead of driving it until the firmware shuts it down.

use core::fmt;

/// The error number in the low seven bits of a status packet's error byte.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ErrorNumber {
    /// The servo failed to process the instruction.
    ResultFail,
    /// Undefined instruction, or Action without a Reg Write.
    Instruction,
    /// The packet's CRC did not match.
    Crc,
    /// The value is outside the register's range.
    DataRange,
    /// Fewer bytes than the register needs.
    DataLength,
    /// The value exceeds a limit register (e.g. Goal Current above Current Limit).
    DataLimit,
    /// Read-only register, write-only register, or EEPROM written while torque is on.
    Access,
    /// A code the specification does not define.
    Unknown(u8),
}

impl ErrorNumber {
    /// The numeric code (1..=7 for the defined errors).
    pub fn code(self) -> u8 {
        match self {
            ErrorNumber::ResultFail => 0x01,
            ErrorNumber::Instruction => 0x02,
            ErrorNumber::Crc => 0x03,
            ErrorNumber::DataRange => 0x04,
            ErrorNumber::DataLength => 0x05,
            ErrorNumber::DataLimit => 0x06,
            ErrorNumber::Access => 0x07,
            ErrorNumber::Unknown(c) => c,
        }
    }

    fn from_code(code: u8) -> ErrorNumber {
        match code {
            0x01 => ErrorNumber::ResultFail,
            0x02 => ErrorNumber::Instruction,
            0x03 => ErrorNumber::Crc,
            0x04 => ErrorNumber::DataRange,
            0x05 => ErrorNumber::DataLength,
            0x06 => ErrorNumber::DataLimit,
            0x07 => ErrorNumber::Access,
            c => ErrorNumber::Unknown(c),
        }
    }
}

impl fmt::Display for ErrorNumber {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ErrorNumber::ResultFail => f.write_str("result fail"),
            ErrorNumber::Instruction => f.write_str("instruction error"),
            ErrorNumber::Crc => f.write_str("CRC error"),
            ErrorNumber::DataRange => f.write_str("data range error"),
            ErrorNumber::DataLength => f.write_str("data length error"),
            ErrorNumber::DataLimit => f.write_str("data limit error"),
            ErrorNumber::Access => f.write_str("access error"),
            ErrorNumber::Unknown(c) => write!(f, "unknown error 0x{c:02X}"),
        }
    }
}

/// A status packet's error byte: bit 7 is the alert bit (Hardware Error Status is non-zero),
/// bits 0..=6 the error number of this instruction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct StatusError(pub u8);

impl StatusError {
    /// No error and no alert.
    pub const NONE: StatusError = StatusError(0);
    const ALERT: u8 = 0x80;

    /// Builds the byte a servo would send.
    pub fn new(alert: bool, error: Option<ErrorNumber>) -> StatusError {
        let code = error.map_or(0, |e| e.code() & 0x7F);
        StatusError(code | if alert { Self::ALERT } else { 0 })
    }

    /// The alert bit: the servo has a hardware error; read Hardware Error Status (70).
    pub fn alert(self) -> bool {
        self.0 & Self::ALERT != 0
    }

    /// The instruction's error, if any. The alert bit alone is not an instruction error:
    /// the instruction was carried out and its data is valid.
    pub fn error(self) -> Option<ErrorNumber> {
        match self.0 & 0x7F {
            0 => None,
            c => Some(ErrorNumber::from_code(c)),
        }
    }
}

impl fmt::Display for StatusError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (self.error(), self.alert()) {
            (None, false) => f.write_str("ok"),
            (None, true) => f.write_str("hardware alert"),
            (Some(e), false) => write!(f, "{e}"),
            (Some(e), true) => write!(f, "{e}, with hardware alert"),
        }
    }
}

/// The Hardware Error Status register (address 70) of the X series: one bit per fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct HardwareErrorStatus(pub u8);

impl HardwareErrorStatus {
    /// Input voltage outside Min/Max Voltage Limit.
    pub const INPUT_VOLTAGE: u8 = 0x01;
    /// Present Temperature above Temperature Limit.
    pub const OVERHEATING: u8 = 0x04;
    /// Motor encoder (hall sensor) fault.
    pub const MOTOR_ENCODER: u8 = 0x08;
    /// Electrical shock on the circuit, or insufficient power.
    pub const ELECTRICAL_SHOCK: u8 = 0x10;
    /// Persistent load above the servo's capacity.
    pub const OVERLOAD: u8 = 0x20;

    const NAMES: [(u8, &'static str); 5] = [
        (Self::INPUT_VOLTAGE, "input voltage"),
        (Self::OVERHEATING, "overheating"),
        (Self::MOTOR_ENCODER, "motor encoder"),
        (Self::ELECTRICAL_SHOCK, "electrical shock"),
        (Self::OVERLOAD, "overload"),
    ];

    /// Whether any fault bit is set.
    pub fn any(self) -> bool {
        self.0 != 0
    }

    /// Whether the given bit (one of the constants) is set.
    pub fn contains(self, bit: u8) -> bool {
        self.0 & bit == bit
    }

    /// Names of the set bits, for messages.
    pub fn names(self) -> impl Iterator<Item = &'static str> {
        Self::NAMES
            .into_iter()
            .filter(move |(bit, _)| self.0 & bit != 0)
            .map(|(_, name)| name)
    }
}

impl fmt::Display for HardwareErrorStatus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.0 == 0 {
            return f.write_str("none");
        }
        let mut first = true;
        for name in self.names() {
            if !first {
                f.write_str(", ")?;
            }
            f.write_str(name)?;
            first = false;
        }
        let unknown = self.0 & !Self::NAMES.iter().fold(0, |m, (b, _)| m | b);
        if unknown != 0 {
            if !first {
                f.write_str(", ")?;
            }
            write!(f, "unknown bits 0x{unknown:02X}")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_byte_splits_alert_and_number() {
        let e = StatusError(0x84);
        assert!(e.alert());
        assert_eq!(e.error(), Some(ErrorNumber::DataRange));
        let e = StatusError(0x80);
        assert!(e.alert());
        assert_eq!(e.error(), None);
        assert_eq!(StatusError(0x07).error(), Some(ErrorNumber::Access));
        assert_eq!(StatusError(0x09).error(), Some(ErrorNumber::Unknown(9)));
        for code in 1..=7u8 {
            let n = StatusError(code).error().unwrap();
            assert_eq!(n.code(), code);
            assert_eq!(StatusError::new(true, Some(n)).0, code | 0x80);
        }
    }

    #[test]
    fn hardware_bits() {
        let h = HardwareErrorStatus(HardwareErrorStatus::OVERHEATING | HardwareErrorStatus::OVERLOAD);
        assert!(h.contains(HardwareErrorStatus::OVERLOAD));
        assert!(!h.contains(HardwareErrorStatus::INPUT_VOLTAGE));
        let names: [&str; 2] = {
            let mut it = h.names();
            [it.next().unwrap(), it.next().unwrap()]
        };
        assert_eq!(names, ["overheating", "overload"]);
    }
}
