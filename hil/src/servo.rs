//! One virtual X-series servo: its control-table memory and the rules a real one enforces.
//!
//! Everything here is table-driven from `dynamixel::table`, the same table the client uses,
//! so the two cannot disagree about an address, a size or a range.

use dynamixel::table::{self, Access, Area, Model, Register, CONTROL_TABLE_SIZE};
use dynamixel::{ErrorNumber, HardwareErrorStatus, StatusError};

/// Firmware version the virtual servos report (a current X-series release).
pub const FIRMWARE_VERSION: u8 = 46;

/// The indirect-address blocks: (first address register, first data register, count).
const INDIRECT: [(u16, u16, u16); 2] = [(168, 224, 28), (578, 634, 28)];

/// The goal registers a tripped bus watchdog makes read-only (e-manual, Bus Watchdog).
const GOALS: [u16; 4] = [
    table::GOAL_PWM.address,
    table::GOAL_CURRENT.address,
    table::GOAL_VELOCITY.address,
    table::GOAL_POSITION.address,
];

/// What an address is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Slot {
    Register(&'static Register),
    /// Indirect Address n (2 bytes, EEPROM-like: locked while torque is on).
    IndirectAddress,
    /// Indirect Data n: reads and writes go to the address its Indirect Address holds.
    IndirectData,
}

fn slot(address: u16) -> Option<(u16, Slot)> {
    if let Some(r) = table::X_SERIES.iter().find(|r| r.span().contains(&address)) {
        return Some((r.address, Slot::Register(r)));
    }
    for (addr0, data0, n) in INDIRECT {
        if (addr0..addr0 + 2 * n).contains(&address) {
            return Some((addr0 + (address - addr0) / 2 * 2, Slot::IndirectAddress));
        }
        if (data0..data0 + n).contains(&address) {
            return Some((address, Slot::IndirectData));
        }
    }
    None
}

/// A virtual servo.
#[derive(Debug, Clone)]
pub struct VirtualServo {
    model: Model,
    mem: [u8; CONTROL_TABLE_SIZE],
    /// A Reg Write waiting for Action: address and bytes.
    registered: Option<(u16, Vec<u8>)>,
    backup: Option<Box<[u8; CONTROL_TABLE_SIZE]>>,
    /// Hardware errors forced by fault injection; they survive a reboot.
    forced_errors: u8,
    /// Writes that changed EEPROM (flash wears; a controller should not write it every episode).
    eeprom_writes: u32,
}

impl VirtualServo {
    /// A servo fresh from the factory, with ID `id`.
    pub fn new(id: u8, model: Model) -> VirtualServo {
        let mut s = VirtualServo {
            model,
            mem: [0; CONTROL_TABLE_SIZE],
            registered: None,
            backup: None,
            forced_errors: 0,
            eeprom_writes: 0,
        };
        s.factory_defaults(true, true);
        s.set(&table::ID, id as i32);
        s
    }

    fn factory_defaults(&mut self, reset_id: bool, reset_baud: bool) {
        let id = self.get(&table::ID);
        let baud = self.get(&table::BAUD_RATE);
        self.mem = [0; CONTROL_TABLE_SIZE];
        for r in table::X_SERIES {
            self.set(r, self.model.default_value(r));
        }
        self.set(&table::FIRMWARE_VERSION, FIRMWARE_VERSION as i32);
        for (addr0, data0, n) in INDIRECT {
            for k in 0..n {
                let a = addr0 + 2 * k;
                self.mem[a as usize..a as usize + 2].copy_from_slice(&(data0 + k).to_le_bytes());
            }
        }
        if !reset_id {
            self.set(&table::ID, id);
        }
        if !reset_baud {
            self.set(&table::BAUD_RATE, baud);
        }
    }

    /// The model.
    pub fn model(&self) -> Model {
        self.model
    }

    /// Current ID.
    pub fn id(&self) -> u8 {
        self.mem[table::ID.address as usize]
    }

    /// A register's value.
    pub fn get(&self, reg: &Register) -> i32 {
        reg.decode(&self.mem[reg.address as usize..][..reg.size as usize])
            .unwrap_or(0)
    }

    /// Sets a register's value directly (the servo's own firmware writing its RAM).
    pub fn set(&mut self, reg: &Register, value: i32) {
        let bytes = value.to_le_bytes();
        self.mem[reg.address as usize..][..reg.size as usize].copy_from_slice(&bytes[..reg.size as usize]);
    }

    /// Whether the bus watchdog has tripped (Bus Watchdog reads −1): the goal registers are
    /// read-only until a write of 0 to Bus Watchdog clears it.
    pub fn watchdog_tripped(&self) -> bool {
        self.get(&table::BUS_WATCHDOG) == -1
    }

    /// The e-manual's watchdog: with torque on and Bus Watchdog at 1–127 (× 20 ms), an
    /// interval `silent` without an instruction for this servo longer than that trips it.
    /// The servo stops where it is (its goal becomes its present position) and Bus Watchdog
    /// reads −1. Returns whether it tripped now.
    pub fn watch(&mut self, silent: std::time::Duration) -> bool {
        let w = self.get(&table::BUS_WATCHDOG);
        if !(1..=127).contains(&w) || !self.torque_enabled() {
            return false;
        }
        if silent.as_secs_f64() * 1e3 <= 20.0 * w as f64 {
            return false;
        }
        self.set(&table::BUS_WATCHDOG, -1);
        let here = self.get(&table::PRESENT_POSITION);
        self.set(&table::GOAL_POSITION, here);
        true
    }

    /// Whether torque is on.
    pub fn torque_enabled(&self) -> bool {
        self.get(&table::TORQUE_ENABLE) == 1
    }

    /// The error byte this servo's replies carry when the instruction itself succeeded.
    pub fn status(&self, error: Option<ErrorNumber>) -> StatusError {
        StatusError::new(self.get(&table::HARDWARE_ERROR_STATUS) != 0, error)
    }

    /// Raises hardware error bits (a fault, or the servo's own protection). Bits listed in
    /// Shutdown (63) turn torque off, as the firmware does.
    pub fn raise_hardware_error(&mut self, bits: u8) {
        let now = self.get(&table::HARDWARE_ERROR_STATUS) as u8 | bits;
        self.set(&table::HARDWARE_ERROR_STATUS, now as i32);
        if now & self.get(&table::SHUTDOWN) as u8 != 0 {
            self.set(&table::TORQUE_ENABLE, 0);
        }
    }

    /// Forces hardware error bits that persist across reboots (a damaged servo).
    pub fn force_hardware_error(&mut self, bits: u8) {
        self.forced_errors |= bits;
        self.raise_hardware_error(bits);
    }

    /// Whether a shutdown-class hardware error keeps torque off until reboot.
    fn shut_down(&self) -> bool {
        self.get(&table::HARDWARE_ERROR_STATUS) as u8 & self.get(&table::SHUTDOWN) as u8 != 0
    }

    /// Reads `len` bytes at `address`, as a Read instruction would.
    pub fn read(&self, address: u16, len: u16, out: &mut Vec<u8>) -> Result<(), ErrorNumber> {
        out.clear();
        if len == 0 {
            return Err(ErrorNumber::DataLength);
        }
        let end = address as usize + len as usize;
        if end > CONTROL_TABLE_SIZE {
            return Err(ErrorNumber::DataRange);
        }
        for a in address..address + len {
            let b = match slot(a) {
                Some((_, Slot::IndirectData)) => {
                    let target = self.indirect_target(a);
                    if target as usize >= CONTROL_TABLE_SIZE || matches!(slot(target), Some((_, Slot::IndirectData))) {
                        0
                    } else {
                        self.mem[target as usize]
                    }
                }
                // Reserved bytes between registers read as 0, as on the real part.
                _ => self.mem[a as usize],
            };
            out.push(b);
        }
        Ok(())
    }

    fn indirect_target(&self, data_address: u16) -> u16 {
        for (addr0, data0, n) in INDIRECT {
            if (data0..data0 + n).contains(&data_address) {
                let k = data_address - data0;
                let a = (addr0 + 2 * k) as usize;
                return u16::from_le_bytes([self.mem[a], self.mem[a + 1]]);
            }
        }
        data_address
    }

    /// Checks a write of `data` at `address` against access, EEPROM lock, sizes, ranges and
    /// limits, without applying it.
    pub fn check_write(&self, address: u16, data: &[u8]) -> Result<(), ErrorNumber> {
        if data.is_empty() {
            return Err(ErrorNumber::DataLength);
        }
        let end = address as usize + data.len();
        if end > CONTROL_TABLE_SIZE {
            return Err(ErrorNumber::Access);
        }
        let torque = self.torque_enabled();
        let mut a = address;
        while (a as usize) < end {
            let Some((start, s)) = slot(a) else {
                return Err(ErrorNumber::Access);
            };
            match s {
                Slot::Register(r) => {
                    if start < address || r.span().end as usize > end {
                        return Err(ErrorNumber::DataLength);
                    }
                    if r.access == Access::Read || (r.area == Area::Eeprom && torque) {
                        return Err(ErrorNumber::Access);
                    }
                    if self.watchdog_tripped() && GOALS.contains(&r.address) {
                        return Err(ErrorNumber::Access);
                    }
                    let off = (r.address - address) as usize;
                    let value = r
                        .decode(&data[off..off + r.size as usize])
                        .ok_or(ErrorNumber::DataLength)?;
                    self.check_value(r, value)?;
                    a = r.span().end;
                }
                Slot::IndirectAddress => {
                    if start < address || start as usize + 2 > end {
                        return Err(ErrorNumber::DataLength);
                    }
                    if torque {
                        return Err(ErrorNumber::Access);
                    }
                    let off = (start - address) as usize;
                    let target = u16::from_le_bytes([data[off], data[off + 1]]);
                    if !(64..CONTROL_TABLE_SIZE as u16).contains(&target) {
                        return Err(ErrorNumber::DataRange);
                    }
                    a = start + 2;
                }
                Slot::IndirectData => {
                    let target = self.indirect_target(a);
                    match slot(target) {
                        Some((_, Slot::Register(r))) if r.access == Access::ReadWrite && r.area == Area::Ram => {}
                        _ => return Err(ErrorNumber::Access),
                    }
                    a += 1;
                }
            }
        }
        Ok(())
    }

    fn check_value(&self, r: &Register, value: i32) -> Result<(), ErrorNumber> {
        let (min, max) = self.model.range(r);
        if value < min || value > max {
            return Err(ErrorNumber::DataRange);
        }
        if r.address == table::OPERATING_MODE.address {
            use table::operating_mode::*;
            if ![
                CURRENT,
                VELOCITY,
                POSITION,
                EXTENDED_POSITION,
                CURRENT_BASED_POSITION,
                PWM,
            ]
            .contains(&(value as u8))
            {
                return Err(ErrorNumber::DataRange);
            }
        }
        let limit = |reg: &Register| self.get(reg);
        let exceeds = match r.address {
            a if a == table::GOAL_POSITION.address => {
                self.get(&table::OPERATING_MODE) == table::operating_mode::POSITION as i32
                    && (value < limit(&table::MIN_POSITION_LIMIT) || value > limit(&table::MAX_POSITION_LIMIT))
            }
            a if a == table::GOAL_VELOCITY.address => value.abs() > limit(&table::VELOCITY_LIMIT),
            a if a == table::GOAL_CURRENT.address => value.abs() > limit(&table::CURRENT_LIMIT),
            a if a == table::GOAL_PWM.address => value.abs() > limit(&table::PWM_LIMIT),
            a if a == table::PROFILE_VELOCITY.address => value > limit(&table::VELOCITY_LIMIT),
            _ => false,
        };
        if exceeds {
            return Err(ErrorNumber::DataLimit);
        }
        Ok(())
    }

    /// How many accepted writes have touched the EEPROM area (addresses below Torque Enable).
    pub fn eeprom_writes(&self) -> u32 {
        self.eeprom_writes
    }

    /// Applies a write that [`VirtualServo::check_write`] accepted.
    pub fn write(&mut self, address: u16, data: &[u8]) -> Result<(), ErrorNumber> {
        self.check_write(address, data)?;
        if address < table::TORQUE_ENABLE.address {
            self.eeprom_writes += 1;
        }
        for (i, &b) in data.iter().enumerate() {
            let a = address + i as u16;
            let target = match slot(a) {
                Some((_, Slot::IndirectData)) => self.indirect_target(a),
                _ => a,
            };
            self.mem[target as usize] = b;
        }
        // Torque stays off while a shutdown error stands, until a reboot clears it.
        if self.torque_enabled() && self.shut_down() {
            self.set(&table::TORQUE_ENABLE, 0);
        }
        Ok(())
    }

    /// Stages a write for Action.
    pub fn reg_write(&mut self, address: u16, data: &[u8]) -> Result<(), ErrorNumber> {
        self.check_write(address, data)?;
        self.registered = Some((address, data.to_vec()));
        self.set(&table::REGISTERED_INSTRUCTION, 1);
        Ok(())
    }

    /// Applies the staged write; an Action without one is an instruction error.
    pub fn action(&mut self) -> Result<(), ErrorNumber> {
        let (address, data) = self.registered.take().ok_or(ErrorNumber::Instruction)?;
        self.set(&table::REGISTERED_INSTRUCTION, 0);
        self.write(address, &data)
    }

    /// Restarts: RAM back to defaults, errors cleared (unless forced), torque off.
    pub fn reboot(&mut self) {
        for r in table::X_SERIES.iter().filter(|r| r.area == Area::Ram) {
            self.set(r, self.model.default_value(r));
        }
        self.registered = None;
        if self.forced_errors != 0 {
            self.raise_hardware_error(self.forced_errors);
        }
    }

    /// Factory reset in the given mode (0xFF all, 0x01 all but ID, 0x02 all but ID and baud).
    pub fn factory_reset(&mut self, mode: u8) -> Result<(), ErrorNumber> {
        if self.torque_enabled() {
            return Err(ErrorNumber::Access);
        }
        match mode {
            0xFF => self.factory_defaults(true, true),
            0x01 => self.factory_defaults(false, true),
            0x02 => self.factory_defaults(false, false),
            _ => return Err(ErrorNumber::DataRange),
        }
        if self.forced_errors != 0 {
            self.raise_hardware_error(self.forced_errors);
        }
        Ok(())
    }

    /// Clear multi-turn: Present Position back into one turn, only while standing still.
    pub fn clear_multi_turn(&mut self) -> Result<(), ErrorNumber> {
        if self.get(&table::MOVING) != 0 {
            return Err(ErrorNumber::ResultFail);
        }
        let p = self.get(&table::PRESENT_POSITION);
        self.set(&table::PRESENT_POSITION, p.rem_euclid(4096));
        Ok(())
    }

    /// Control table backup: store or restore the EEPROM area.
    pub fn backup(&mut self, restore: bool) -> Result<(), ErrorNumber> {
        if self.torque_enabled() {
            return Err(ErrorNumber::Access);
        }
        if restore {
            let b = self.backup.as_ref().ok_or(ErrorNumber::ResultFail)?;
            let eeprom_end = table::TORQUE_ENABLE.address as usize;
            let (model, fw) = (self.get(&table::MODEL_NUMBER), self.get(&table::FIRMWARE_VERSION));
            self.mem[..eeprom_end].copy_from_slice(&b[..eeprom_end]);
            self.set(&table::MODEL_NUMBER, model);
            self.set(&table::FIRMWARE_VERSION, fw);
        } else {
            self.backup = Some(Box::new(self.mem));
            self.set(&table::BACKUP_READY, 1);
        }
        Ok(())
    }

    /// Hardware Error Status as a typed value.
    pub fn hardware_errors(&self) -> HardwareErrorStatus {
        HardwareErrorStatus(self.get(&table::HARDWARE_ERROR_STATUS) as u8)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn servo() -> VirtualServo {
        VirtualServo::new(10, Model::Xh430V350)
    }

    #[test]
    fn defaults_match_the_part() {
        let s = servo();
        assert_eq!(s.get(&table::MODEL_NUMBER), 1040);
        assert_eq!(s.get(&table::ID), 10);
        assert_eq!(s.get(&table::RETURN_DELAY_TIME), 250);
        assert_eq!(s.get(&table::OPERATING_MODE), 3);
        assert_eq!(s.get(&table::STATUS_RETURN_LEVEL), 2);
        assert_eq!(s.get(&table::CURRENT_LIMIT), 689);
        assert_eq!(s.get(&table::MAX_VOLTAGE_LIMIT), 300);
        assert_eq!(s.get(&table::SHUTDOWN), 52);
        assert_eq!(s.get(&table::FIRMWARE_VERSION), FIRMWARE_VERSION as i32);
    }

    #[test]
    fn access_rules() {
        let mut s = servo();
        // Read-only.
        assert_eq!(s.write(132, &[0; 4]), Err(ErrorNumber::Access));
        // EEPROM is writable with torque off, locked with torque on.
        assert_eq!(s.write(11, &[4]), Ok(()));
        assert_eq!(s.write(11, &[3]), Ok(()));
        s.write(64, &[1]).unwrap();
        assert_eq!(s.write(11, &[4]), Err(ErrorNumber::Access));
        assert_eq!(s.write(116, &2048i32.to_le_bytes()), Ok(()));
        // Half a register.
        assert_eq!(s.write(116, &[0, 8]), Err(ErrorNumber::DataLength));
        assert_eq!(s.write(117, &[0, 8, 0, 0]), Err(ErrorNumber::DataLength));
        // A reserved address.
        assert_eq!(s.write(14, &[0]), Err(ErrorNumber::Access));
    }

    #[test]
    fn ranges_and_limits() {
        let mut s = servo();
        assert_eq!(s.write(65, &[2]), Err(ErrorNumber::DataRange));
        assert_eq!(s.write(68, &[3]), Err(ErrorNumber::DataRange));
        // Operating Mode 2 is not a mode.
        assert_eq!(s.write(11, &[2]), Err(ErrorNumber::DataRange));
        // Goal Position outside the position limits in position mode: data limit.
        s.write(48, &3000i32.to_le_bytes()).unwrap();
        assert_eq!(s.write(116, &3500i32.to_le_bytes()), Err(ErrorNumber::DataLimit));
        assert_eq!(s.write(116, &2500i32.to_le_bytes()), Ok(()));
        // Goal Current above Current Limit.
        assert_eq!(s.write(102, &700i16.to_le_bytes()), Err(ErrorNumber::DataRange));
        s.write(38, &500u16.to_le_bytes()).unwrap();
        assert_eq!(s.write(102, &600i16.to_le_bytes()), Err(ErrorNumber::DataLimit));
        // A failed multi-register write changes nothing.
        assert_eq!(s.write(64, &[1, 9]), Err(ErrorNumber::DataRange));
        assert!(!s.torque_enabled());
    }

    #[test]
    fn hardware_errors_shut_torque_down_until_reboot() {
        let mut s = servo();
        s.write(64, &[1]).unwrap();
        s.raise_hardware_error(HardwareErrorStatus::OVERHEATING);
        assert!(!s.torque_enabled());
        assert!(s.status(None).alert());
        s.write(64, &[1]).unwrap();
        assert!(!s.torque_enabled(), "torque must stay off while the error stands");
        s.reboot();
        assert!(!s.status(None).alert());
        s.write(64, &[1]).unwrap();
        assert!(s.torque_enabled());
        // A forced (persistent) fault comes back after reboot.
        s.force_hardware_error(HardwareErrorStatus::OVERLOAD);
        s.reboot();
        assert!(s.hardware_errors().contains(HardwareErrorStatus::OVERLOAD));
        // Input voltage is not in the default Shutdown mask: alert, but torque stays.
        let mut s = servo();
        s.write(64, &[1]).unwrap();
        s.raise_hardware_error(HardwareErrorStatus::INPUT_VOLTAGE);
        assert!(s.torque_enabled() && s.status(None).alert());
    }

    #[test]
    fn reg_write_action_backup_reset_indirect() {
        let mut s = servo();
        assert_eq!(s.action(), Err(ErrorNumber::Instruction));
        s.reg_write(65, &[1]).unwrap();
        assert_eq!(s.get(&table::LED), 0);
        s.action().unwrap();
        assert_eq!(s.get(&table::LED), 1);
        // Backup and restore EEPROM.
        s.write(9, &[0]).unwrap();
        s.backup(false).unwrap();
        s.write(9, &[100]).unwrap();
        s.backup(true).unwrap();
        assert_eq!(s.get(&table::RETURN_DELAY_TIME), 0);
        // Factory reset keeping the ID.
        s.write(7, &[33]).unwrap();
        s.factory_reset(0x01).unwrap();
        assert_eq!((s.id(), s.get(&table::RETURN_DELAY_TIME)), (33, 250));
        // Indirect: map Present Temperature into Indirect Data 1.
        s.set(&table::PRESENT_TEMPERATURE, 41);
        s.write(168, &146u16.to_le_bytes()).unwrap();
        let mut out = Vec::new();
        s.read(224, 1, &mut out).unwrap();
        assert_eq!(out, [41]);
        // Reading past the table.
        assert_eq!(s.read(660, 4, &mut out), Err(ErrorNumber::DataRange));
    }
}
