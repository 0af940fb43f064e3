//! Instruction codes and the fixed parameter blocks some instructions carry.

/// Every Protocol 2.0 instruction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Instruction {
    /// Ask a servo (or, broadcast, every servo) for its model number and firmware version.
    Ping = 0x01,
    /// Read a block of the control table.
    Read = 0x02,
    /// Write a block of the control table.
    Write = 0x03,
    /// Stage a write, applied on the next [`Instruction::Action`].
    RegWrite = 0x04,
    /// Apply staged [`Instruction::RegWrite`]s.
    Action = 0x05,
    /// Restore factory settings; see [`FactoryResetMode`].
    FactoryReset = 0x06,
    /// Restart the servo's firmware.
    Reboot = 0x08,
    /// Clear multi-turn position or errors; see [`ClearOp`].
    Clear = 0x10,
    /// Store or restore the control table in flash; see [`BackupOp`].
    ControlTableBackup = 0x20,
    /// Read the same block from several servos, each replying in turn.
    SyncRead = 0x82,
    /// Write the same block to several servos in one packet.
    SyncWrite = 0x83,
    /// Like [`Instruction::SyncRead`], but all servos share one reply packet.
    FastSyncRead = 0x8A,
    /// Read a different block from each of several servos.
    BulkRead = 0x92,
    /// Write a different block to each of several servos.
    BulkWrite = 0x93,
    /// Like [`Instruction::BulkRead`], but all servos share one reply packet.
    FastBulkRead = 0x9A,
}

impl Instruction {
    /// All instructions, in code order.
    pub const ALL: [Instruction; 15] = [
        Instruction::Ping,
        Instruction::Read,
        Instruction::Write,
        Instruction::RegWrite,
        Instruction::Action,
        Instruction::FactoryReset,
        Instruction::Reboot,
        Instruction::Clear,
        Instruction::ControlTableBackup,
        Instruction::SyncRead,
        Instruction::SyncWrite,
        Instruction::FastSyncRead,
        Instruction::BulkRead,
        Instruction::BulkWrite,
        Instruction::FastBulkRead,
    ];

    /// The instruction with this code, if there is one.
    pub fn from_code(code: u8) -> Option<Instruction> {
        Self::ALL.iter().copied().find(|i| *i as u8 == code)
    }

    /// Whether the servos answer this instruction in one shared fast-read packet.
    pub fn is_fast_read(self) -> bool {
        matches!(self, Instruction::FastSyncRead | Instruction::FastBulkRead)
    }
}

/// What [`Instruction::FactoryReset`] restores.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum FactoryResetMode {
    /// Everything, ID and baud rate included.
    All = 0xFF,
    /// Everything but the ID.
    ExceptId = 0x01,
    /// Everything but the ID and the baud rate.
    ExceptIdAndBaud = 0x02,
}

/// What [`Instruction::Clear`] clears. Each operation carries a fixed 4-byte key that guards
/// against accidental clears.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClearOp {
    /// Reset Present Position to within one turn (only while the servo is stopped).
    MultiTurn,
    /// Clear the error state of servos that support it.
    Errors,
}

impl ClearOp {
    /// The five parameter bytes of the Clear instruction.
    pub fn params(self) -> [u8; 5] {
        match self {
            ClearOp::MultiTurn => [0x01, 0x44, 0x58, 0x4C, 0x22],
            ClearOp::Errors => [0x02, 0x45, 0x52, 0x43, 0x4C],
        }
    }

    /// Parses the five parameter bytes.
    pub fn from_params(params: &[u8]) -> Option<ClearOp> {
        [ClearOp::MultiTurn, ClearOp::Errors]
            .into_iter()
            .find(|op| op.params()[..] == *params)
    }
}

/// What [`Instruction::ControlTableBackup`] does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BackupOp {
    /// Store the current control table in the backup area.
    Store,
    /// Restore the control table from the backup area.
    Restore,
}

impl BackupOp {
    /// The five parameter bytes: the operation and the key `"CTRL"`.
    pub fn params(self) -> [u8; 5] {
        let op = match self {
            BackupOp::Store => 0x01,
            BackupOp::Restore => 0x02,
        };
        [op, b'C', b'T', b'R', b'L']
    }

    /// Parses the five parameter bytes.
    pub fn from_params(params: &[u8]) -> Option<BackupOp> {
        [BackupOp::Store, BackupOp::Restore]
            .into_iter()
            .find(|op| op.params()[..] == *params)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_round_trip() {
        for i in Instruction::ALL {
            assert_eq!(Instruction::from_code(i as u8), Some(i));
        }
        assert_eq!(Instruction::from_code(0x55), None);
        assert_eq!(Instruction::from_code(0x00), None);
    }

    #[test]
    fn keyed_params_round_trip() {
        for op in [ClearOp::MultiTurn, ClearOp::Errors] {
            assert_eq!(ClearOp::from_params(&op.params()), Some(op));
        }
        for op in [BackupOp::Store, BackupOp::Restore] {
            assert_eq!(BackupOp::from_params(&op.params()), Some(op));
        }
        assert_eq!(ClearOp::from_params(&[1, 2, 3]), None);
    }
}
