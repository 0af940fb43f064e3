//! Packet encoding into a caller-owned buffer: header, ID, length, byte stuffing and CRC.
//!
//! [`PacketWriter`] is the one encoder; the functions below are the instructions and replies
//! built on it. Nothing here allocates: a 10-servo sync write fits in 64 bytes of stack.

use crate::instruction::{BackupOp, ClearOp, FactoryResetMode, Instruction};
use crate::status::StatusError;
use crate::{crc, BROADCAST_ID, HEADER, PREFIX_LEN, STATUS_INSTRUCTION};

/// Why a packet could not be encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    /// The output buffer is too small for the packet after stuffing.
    #[error("packet does not fit its {capacity}-byte buffer")]
    BufferTooSmall {
        /// Size of the buffer that was given.
        capacity: usize,
    },
    /// The packet's length field would exceed 65535.
    #[error("packet longer than the protocol's 65535-byte length field")]
    TooLong,
    /// A sync write entry's data is not the declared length.
    #[error("servo {id}: {actual} data bytes where the sync write declares {expected}")]
    DataLength {
        /// The entry's servo.
        id: u8,
        /// The declared common length.
        expected: u16,
        /// The entry's length.
        actual: usize,
    },
    /// A fast reply's segments do not add up to the length announced in
    /// [`PacketWriter::fast_status`].
    #[error("fast reply segments do not match the announced segment count and data length")]
    FastLayout,
    /// A block longer than a length field can say.
    #[error("a {0}-byte block does not fit a 16-bit length field")]
    BlockTooLong(usize),
}

/// Writes one packet into a buffer. Parameters are appended with the `put` methods; byte
/// stuffing is applied as they arrive, and [`PacketWriter::finish`] fills in the length and
/// the CRC. A write past the end of the buffer is remembered and reported by `finish`, so
/// that building a packet needs one check, not one per field.
#[derive(Debug)]
pub struct PacketWriter<'a> {
    buf: &'a mut [u8],
    pos: usize,
    stuffing: bool,
    /// The last two unstuffed bytes of the body, to spot `FF FF FD`.
    prev: [u8; 2],
    overflow: bool,
    /// Length announced up front (fast replies, whose segment CRCs cover the length field).
    declared: Option<u16>,
}

impl<'a> PacketWriter<'a> {
    fn begin(buf: &'a mut [u8], id: u8, first: u8, stuffing: bool) -> Self {
        let mut w = PacketWriter {
            buf,
            pos: 0,
            stuffing,
            prev: [0, 0],
            overflow: false,
            declared: None,
        };
        for b in HEADER {
            w.raw(b);
        }
        w.raw(id);
        w.raw(0); // length, filled by finish
        w.raw(0);
        w.put_u8(first);
        w
    }

    /// Starts an instruction packet to servo `id` (or [`BROADCAST_ID`]).
    pub fn instruction(buf: &'a mut [u8], id: u8, instruction: Instruction) -> Self {
        Self::begin(buf, id, instruction as u8, true)
    }

    /// Starts an instruction packet with a raw instruction code (for tests of how servos
    /// answer codes the protocol does not define).
    pub fn raw_instruction(buf: &'a mut [u8], id: u8, code: u8) -> Self {
        Self::begin(buf, id, code, true)
    }

    /// Starts a status packet from servo `id`.
    pub fn status(buf: &'a mut [u8], id: u8, error: StatusError) -> Self {
        let mut w = Self::begin(buf, id, STATUS_INSTRUCTION, true);
        w.put_u8(error.0);
        w
    }

    /// Starts the shared reply to a fast sync or fast bulk read of `segments` servos carrying
    /// `data_bytes` of register data in all. Append one segment per servo with
    /// [`PacketWriter::fast_segment`]. The length is written first because each segment's CRC
    /// covers it. Fast replies are not byte-stuffed: ROBOTIS's SDK reads them raw, and so do we.
    pub fn fast_status(buf: &'a mut [u8], segments: usize, data_bytes: usize) -> Self {
        let length = 1 + 4 * segments + data_bytes;
        let mut w = Self::begin(buf, BROADCAST_ID, STATUS_INSTRUCTION, false);
        match u16::try_from(length) {
            Ok(length) => {
                w.declared = Some(length);
                if let Some(field) = w.buf.get_mut(5..7) {
                    field.copy_from_slice(&length.to_le_bytes());
                }
            }
            Err(_) => w.declared = Some(0),
        }
        w
    }

    /// Appends one servo's segment of a fast reply: error, ID, data, then — unless it is the
    /// last segment, whose CRC is the packet's — the CRC of the packet so far.
    pub fn fast_segment(&mut self, error: StatusError, id: u8, data: &[u8], last: bool) -> &mut Self {
        self.put_u8(error.0).put_u8(id).put(data);
        if !last {
            let c = crc::checksum(&self.buf[..self.pos.min(self.buf.len())]);
            self.put_u16(c);
        }
        self
    }

    fn raw(&mut self, b: u8) {
        match self.buf.get_mut(self.pos) {
            Some(slot) => *slot = b,
            None => self.overflow = true,
        }
        self.pos += 1;
    }

    /// Appends one byte, stuffing an extra `FD` after `FF FF FD`.
    pub fn put_u8(&mut self, b: u8) -> &mut Self {
        self.raw(b);
        if self.stuffing && b == 0xFD && self.prev == [0xFF, 0xFF] {
            self.raw(0xFD);
        }
        self.prev = [self.prev[1], b];
        self
    }

    /// Appends bytes.
    pub fn put(&mut self, bytes: &[u8]) -> &mut Self {
        for &b in bytes {
            self.put_u8(b);
        }
        self
    }

    /// Appends a little-endian u16.
    pub fn put_u16(&mut self, v: u16) -> &mut Self {
        self.put(&v.to_le_bytes())
    }

    /// Appends a little-endian u32.
    pub fn put_u32(&mut self, v: u32) -> &mut Self {
        self.put(&v.to_le_bytes())
    }

    /// The bytes written so far, as they would be on the wire if the sender stopped here
    /// (a servo in a fast-read chain that fails mid-packet). The length field is only
    /// meaningful for a [fast reply](PacketWriter::fast_status), which announces it up front.
    pub fn partial(&self) -> &[u8] {
        &self.buf[..self.pos.min(self.buf.len())]
    }

    /// Fills in length and CRC and returns the encoded packet.
    pub fn finish(self) -> Result<&'a [u8], EncodeError> {
        let total = self.pos + 2;
        if self.overflow || total > self.buf.len() {
            return Err(EncodeError::BufferTooSmall {
                capacity: self.buf.len(),
            });
        }
        let length = u16::try_from(total - PREFIX_LEN).map_err(|_| EncodeError::TooLong)?;
        if self.declared.is_some_and(|d| d != length) {
            return Err(EncodeError::FastLayout);
        }
        self.buf[5..7].copy_from_slice(&length.to_le_bytes());
        let c = crc::checksum(&self.buf[..self.pos]);
        self.buf[self.pos..total].copy_from_slice(&c.to_le_bytes());
        Ok(&self.buf[..total])
    }
}

fn block_len(n: usize) -> Result<u16, EncodeError> {
    u16::try_from(n).map_err(|_| EncodeError::BlockTooLong(n))
}

/// Ping one servo, or every servo with [`BROADCAST_ID`].
pub fn ping(buf: &mut [u8], id: u8) -> Result<&[u8], EncodeError> {
    PacketWriter::instruction(buf, id, Instruction::Ping).finish()
}

/// Read `length` bytes from `address`.
pub fn read(buf: &mut [u8], id: u8, address: u16, length: u16) -> Result<&[u8], EncodeError> {
    let mut w = PacketWriter::instruction(buf, id, Instruction::Read);
    w.put_u16(address).put_u16(length);
    w.finish()
}

/// Write `data` at `address`.
pub fn write<'b>(buf: &'b mut [u8], id: u8, address: u16, data: &[u8]) -> Result<&'b [u8], EncodeError> {
    let mut w = PacketWriter::instruction(buf, id, Instruction::Write);
    w.put_u16(address).put(data);
    w.finish()
}

/// Stage `data` at `address`, to be applied by [`action`].
pub fn reg_write<'b>(buf: &'b mut [u8], id: u8, address: u16, data: &[u8]) -> Result<&'b [u8], EncodeError> {
    let mut w = PacketWriter::instruction(buf, id, Instruction::RegWrite);
    w.put_u16(address).put(data);
    w.finish()
}

/// Apply staged writes.
pub fn action(buf: &mut [u8], id: u8) -> Result<&[u8], EncodeError> {
    PacketWriter::instruction(buf, id, Instruction::Action).finish()
}

/// Restore factory settings.
pub fn factory_reset(buf: &mut [u8], id: u8, mode: FactoryResetMode) -> Result<&[u8], EncodeError> {
    let mut w = PacketWriter::instruction(buf, id, Instruction::FactoryReset);
    w.put_u8(mode as u8);
    w.finish()
}

/// Restart the firmware.
pub fn reboot(buf: &mut [u8], id: u8) -> Result<&[u8], EncodeError> {
    PacketWriter::instruction(buf, id, Instruction::Reboot).finish()
}

/// Clear multi-turn position or errors.
pub fn clear(buf: &mut [u8], id: u8, op: ClearOp) -> Result<&[u8], EncodeError> {
    let mut w = PacketWriter::instruction(buf, id, Instruction::Clear);
    w.put(&op.params());
    w.finish()
}

/// Store or restore the control table.
pub fn control_table_backup(buf: &mut [u8], id: u8, op: BackupOp) -> Result<&[u8], EncodeError> {
    let mut w = PacketWriter::instruction(buf, id, Instruction::ControlTableBackup);
    w.put(&op.params());
    w.finish()
}

fn sync_read_with<'b>(
    buf: &'b mut [u8],
    instruction: Instruction,
    address: u16,
    length: u16,
    ids: &[u8],
) -> Result<&'b [u8], EncodeError> {
    let mut w = PacketWriter::instruction(buf, BROADCAST_ID, instruction);
    w.put_u16(address).put_u16(length).put(ids);
    w.finish()
}

/// Read the same block from each of `ids`; each servo replies with its own status packet,
/// in the order of `ids`.
pub fn sync_read<'b>(buf: &'b mut [u8], address: u16, length: u16, ids: &[u8]) -> Result<&'b [u8], EncodeError> {
    sync_read_with(buf, Instruction::SyncRead, address, length, ids)
}

/// Read the same block from each of `ids` into one shared reply packet.
pub fn fast_sync_read<'b>(buf: &'b mut [u8], address: u16, length: u16, ids: &[u8]) -> Result<&'b [u8], EncodeError> {
    sync_read_with(buf, Instruction::FastSyncRead, address, length, ids)
}

/// Write `length` bytes at `address` to each servo: entries are `(id, data)`.
pub fn sync_write<'b, 'd>(
    buf: &'b mut [u8],
    address: u16,
    length: u16,
    entries: impl IntoIterator<Item = (u8, &'d [u8])>,
) -> Result<&'b [u8], EncodeError> {
    let mut w = PacketWriter::instruction(buf, BROADCAST_ID, Instruction::SyncWrite);
    w.put_u16(address).put_u16(length);
    for (id, data) in entries {
        if data.len() != length as usize {
            return Err(EncodeError::DataLength {
                id,
                expected: length,
                actual: data.len(),
            });
        }
        w.put_u8(id).put(data);
    }
    w.finish()
}

/// One servo's block in a bulk or fast bulk read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BulkReadEntry {
    /// Servo ID.
    pub id: u8,
    /// Start address.
    pub address: u16,
    /// Number of bytes.
    pub length: u16,
}

fn bulk_read_with<'b>(
    buf: &'b mut [u8],
    instruction: Instruction,
    entries: &[BulkReadEntry],
) -> Result<&'b [u8], EncodeError> {
    let mut w = PacketWriter::instruction(buf, BROADCAST_ID, instruction);
    for e in entries {
        w.put_u8(e.id).put_u16(e.address).put_u16(e.length);
    }
    w.finish()
}

/// Read a different block from each servo; each replies with its own status packet.
pub fn bulk_read<'b>(buf: &'b mut [u8], entries: &[BulkReadEntry]) -> Result<&'b [u8], EncodeError> {
    bulk_read_with(buf, Instruction::BulkRead, entries)
}

/// Read a different block from each servo into one shared reply packet.
pub fn fast_bulk_read<'b>(buf: &'b mut [u8], entries: &[BulkReadEntry]) -> Result<&'b [u8], EncodeError> {
    bulk_read_with(buf, Instruction::FastBulkRead, entries)
}

/// Write a different block to each servo: entries are `(id, address, data)`.
pub fn bulk_write<'b, 'd>(
    buf: &'b mut [u8],
    entries: impl IntoIterator<Item = (u8, u16, &'d [u8])>,
) -> Result<&'b [u8], EncodeError> {
    let mut w = PacketWriter::instruction(buf, BROADCAST_ID, Instruction::BulkWrite);
    for (id, address, data) in entries {
        w.put_u8(id).put_u16(address).put_u16(block_len(data.len())?).put(data);
    }
    w.finish()
}

/// A servo's status reply carrying `params`.
pub fn status<'b>(buf: &'b mut [u8], id: u8, error: StatusError, params: &[u8]) -> Result<&'b [u8], EncodeError> {
    let mut w = PacketWriter::status(buf, id, error);
    w.put(params);
    w.finish()
}

/// A servo's reply to ping: model number and firmware version.
pub fn ping_status(buf: &mut [u8], id: u8, error: StatusError, model: u16, firmware: u8) -> Result<&[u8], EncodeError> {
    let mut w = PacketWriter::status(buf, id, error);
    w.put_u16(model).put_u8(firmware);
    w.finish()
}
