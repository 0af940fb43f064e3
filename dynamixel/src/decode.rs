//! Streaming packet decoding: find the header, check length and CRC, undo byte stuffing.
//!
//! [`Decoder`] owns a fixed buffer (its const parameter) and is fed bytes as they come off
//! the wire. It skips garbage, resynchronises on the next header after a corrupt packet, and
//! never reads past what it holds: every length comes from the wire and is checked before use.

use crate::instruction::Instruction;
use crate::status::StatusError;
use crate::{crc, BROADCAST_ID, HEADER, PREFIX_LEN, STATUS_INSTRUCTION};

/// Why bytes on the wire did not make a packet, or a packet not the reply expected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// A header announced a length that no packet can have (below the minimum, or larger than
    /// the decoder's buffer). The header is skipped.
    #[error("impossible packet length {length}")]
    BadLength {
        /// The length field as received.
        length: u16,
    },
    /// The CRC did not match: the packet was corrupted on the wire. Its header is skipped.
    #[error("CRC mismatch in packet from ID {id}: received 0x{received:04X}, computed 0x{computed:04X}")]
    Crc {
        /// The packet's ID field, as received (it may be the corrupted byte).
        id: u8,
        /// CRC in the packet.
        received: u16,
        /// CRC of the bytes received.
        computed: u16,
        /// The damaged packet's length on the wire, header to CRC, bytes.
        len: u16,
    },
    /// A reply whose parameters have another length than the request implies.
    #[error("reply from ID {id} has {actual} parameter bytes, expected {expected}")]
    ReplyLength {
        /// Replying servo.
        id: u8,
        /// Bytes the request implies.
        expected: usize,
        /// Bytes received.
        actual: usize,
    },
    /// A fast-read reply whose segments do not fit the request.
    #[error("fast reply segment {index} is malformed")]
    FastSegment {
        /// Zero-based segment index.
        index: usize,
    },
    /// A fast reply's segment whose own CRC does not match: that servo's data was damaged.
    #[error("fast reply segment {index} (servo {id}): CRC 0x{received:04X}, computed 0x{computed:04X}")]
    FastSegmentCrc {
        /// Zero-based segment index.
        index: usize,
        /// The servo the segment names.
        id: u8,
        /// CRC in the segment.
        received: u16,
        /// CRC of the bytes received.
        computed: u16,
    },
}

/// What a packet is: an instruction (raw code, so that a servo can answer an unknown one with
/// an instruction error) or a status reply with its error byte.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PacketKind {
    /// An instruction packet; [`Instruction::from_code`] names it.
    Instruction(u8),
    /// A status packet.
    Status(StatusError),
}

/// A decoded packet, borrowing the unstuffed bytes from the decoder's buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Packet<'a> {
    id: u8,
    instruction: u8,
    /// Everything between instruction and CRC, unstuffed: for a status packet the error
    /// byte followed by the parameters.
    body: &'a [u8],
}

impl<'a> Packet<'a> {
    /// Parses one complete, stuffed packet (header to CRC) from a slice.
    ///
    /// Returns the packet, with its body unstuffed into `scratch`.
    pub fn parse(bytes: &[u8], scratch: &'a mut [u8]) -> Result<Packet<'a>, DecodeError> {
        let n = bytes.len().min(scratch.len());
        scratch[..n].copy_from_slice(&bytes[..n]);
        let (packet, _) = frame(&mut scratch[..n])?.ok_or(DecodeError::BadLength {
            length: if bytes.len() >= PREFIX_LEN {
                u16::from_le_bytes([bytes[5], bytes[6]])
            } else {
                0
            },
        })?;
        Ok(packet)
    }

    /// The ID field.
    pub fn id(&self) -> u8 {
        self.id
    }

    /// Instruction or status.
    pub fn kind(&self) -> PacketKind {
        if self.instruction == STATUS_INSTRUCTION {
            PacketKind::Status(StatusError(self.body[0]))
        } else {
            PacketKind::Instruction(self.instruction)
        }
    }

    /// The instruction, if this is an instruction packet with a defined code.
    pub fn instruction(&self) -> Option<Instruction> {
        match self.kind() {
            PacketKind::Instruction(code) => Instruction::from_code(code),
            PacketKind::Status(_) => None,
        }
    }

    /// The error byte, if this is a status packet.
    pub fn status(&self) -> Option<StatusError> {
        match self.kind() {
            PacketKind::Status(e) => Some(e),
            PacketKind::Instruction(_) => None,
        }
    }

    /// The parameters: for a status packet, those after the error byte.
    pub fn params(&self) -> &'a [u8] {
        if self.instruction == STATUS_INSTRUCTION {
            &self.body[1..]
        } else {
            self.body
        }
    }

    /// Parameters checked to be exactly `expected` bytes long.
    pub fn params_exact(&self, expected: usize) -> Result<&'a [u8], DecodeError> {
        let p = self.params();
        if p.len() == expected {
            Ok(p)
        } else {
            Err(DecodeError::ReplyLength {
                id: self.id,
                expected,
                actual: p.len(),
            })
        }
    }

    /// Model number and firmware version from a ping reply.
    pub fn ping_reply(&self) -> Result<(u16, u8), DecodeError> {
        let p = self.params_exact(3)?;
        Ok((u16::from_le_bytes([p[0], p[1]]), p[2]))
    }

    /// Whether this is the shared reply of a fast sync or fast bulk read: a status packet
    /// from the broadcast ID, which no single servo has.
    pub fn is_fast_reply(&self) -> bool {
        self.id == BROADCAST_ID && self.instruction == STATUS_INSTRUCTION
    }

    /// The segments of a fast reply, given each segment's data length in order
    /// (the same length for every servo of a fast sync read).
    pub fn fast_segments<I: IntoIterator<Item = usize>>(&self, lengths: I) -> FastSegments<'a, I::IntoIter> {
        let body = if self.is_fast_reply() { self.body } else { &[] };
        // Each intermediate segment's CRC covers the packet from its header up to the end of
        // that segment's data (fast replies are not stuffed, so the body is the wire bytes).
        let length = (body.len() + 3).min(u16::MAX as usize) as u16;
        let [lo, hi] = length.to_le_bytes();
        let prefix = [
            HEADER[0],
            HEADER[1],
            HEADER[2],
            HEADER[3],
            self.id,
            lo,
            hi,
            self.instruction,
        ];
        FastSegments {
            body,
            lengths: lengths.into_iter(),
            pos: 0,
            index: 0,
            failed: !self.is_fast_reply(),
            crc: crc::checksum(&prefix),
            crc_pos: 0,
        }
    }
}

/// One servo's part of a fast reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FastSegment<'a> {
    /// The servo.
    pub id: u8,
    /// Its error byte.
    pub error: StatusError,
    /// Its register data.
    pub data: &'a [u8],
}

/// Iterator over the segments of a fast reply; see [`Packet::fast_segments`].
///
/// Layout per segment: error (1), ID (1), data (n), CRC (2), where the last segment's CRC is
/// the packet's own and so is not part of the body.
#[derive(Debug, Clone)]
pub struct FastSegments<'a, I> {
    body: &'a [u8],
    lengths: I,
    pos: usize,
    index: usize,
    failed: bool,
    /// Running CRC of the packet up to `body[..crc_pos]`.
    crc: u16,
    crc_pos: usize,
}

impl<'a, I: Iterator<Item = usize>> Iterator for FastSegments<'a, I> {
    type Item = Result<FastSegment<'a>, DecodeError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        let Some(len) = self.lengths.next() else {
            if self.pos != self.body.len() {
                self.failed = true;
                return Some(Err(DecodeError::FastSegment { index: self.index }));
            }
            return None;
        };
        let start = self.pos;
        let data_end = start.checked_add(2).and_then(|s| s.checked_add(len));
        let Some(data_end) = data_end.filter(|&e| e <= self.body.len()) else {
            self.failed = true;
            return Some(Err(DecodeError::FastSegment { index: self.index }));
        };
        // Intermediate segments carry a CRC, checked here; the last one ends the body (the
        // packet's own CRC, checked by the decoder).
        self.pos = if data_end == self.body.len() {
            data_end
        } else {
            data_end + 2
        };
        if self.pos > self.body.len() {
            self.failed = true;
            return Some(Err(DecodeError::FastSegment { index: self.index }));
        }
        if self.pos > data_end {
            self.crc = crc::update(self.crc, &self.body[self.crc_pos..data_end]);
            let received = u16::from_le_bytes([self.body[data_end], self.body[data_end + 1]]);
            if received != self.crc {
                self.failed = true;
                return Some(Err(DecodeError::FastSegmentCrc {
                    index: self.index,
                    id: self.body[start + 1],
                    received,
                    computed: self.crc,
                }));
            }
            self.crc = crc::update(self.crc, &self.body[data_end..self.pos]);
            self.crc_pos = self.pos;
        }
        self.index += 1;
        Some(Ok(FastSegment {
            error: StatusError(self.body[start]),
            id: self.body[start + 1],
            data: &self.body[start + 2..data_end],
        }))
    }
}

/// Position of the first full header in `bytes`, or else the length of a trailing partial
/// header that the next bytes might complete.
fn find_header(bytes: &[u8]) -> Result<usize, usize> {
    if let Some(p) = bytes.windows(HEADER.len()).position(|w| w == HEADER) {
        return Ok(p);
    }
    let keep = (1..HEADER.len())
        .rev()
        .find(|&k| bytes.len() >= k && bytes[bytes.len() - k..] == HEADER[..k])
        .unwrap_or(0);
    Err(keep)
}

/// Tries to take one packet from the start of `bytes`, which begins with a header.
///
/// `Ok(None)`: incomplete. `Ok(Some((packet, consumed)))`: a valid packet, unstuffed in place.
/// `Err`: a corrupt or impossible packet at this header.
fn frame(bytes: &mut [u8]) -> Result<Option<(Packet<'_>, usize)>, DecodeError> {
    if bytes.len() < PREFIX_LEN {
        return Ok(None);
    }
    let length = u16::from_le_bytes([bytes[5], bytes[6]]);
    // Instruction (1) and CRC (2) at least.
    if length < 3 {
        return Err(DecodeError::BadLength { length });
    }
    let total = PREFIX_LEN + length as usize;
    if bytes.len() < total {
        return Ok(None);
    }
    let received = u16::from_le_bytes([bytes[total - 2], bytes[total - 1]]);
    let computed = crc::checksum(&bytes[..total - 2]);
    let id = bytes[4];
    if received != computed {
        return Err(DecodeError::Crc {
            id,
            received,
            computed,
            len: total.min(u16::MAX as usize) as u16,
        });
    }
    let instruction = bytes[PREFIX_LEN];
    let body = &mut bytes[PREFIX_LEN + 1..total - 2];
    let fast = id == BROADCAST_ID && instruction == STATUS_INSTRUCTION;
    let n = if fast { body.len() } else { unstuff(body) };
    if instruction == STATUS_INSTRUCTION && n == 0 {
        // A status packet needs its error byte.
        return Err(DecodeError::BadLength { length });
    }
    Ok(Some((
        Packet {
            id,
            instruction,
            body: &body[..n],
        },
        total,
    )))
}

/// Removes the `FD` that stuffing put after each `FF FF FD`, in place; returns the new length.
/// Mirrors the encoder, which looks at the two unstuffed bytes before each `FD`.
fn unstuff(body: &mut [u8]) -> usize {
    let mut w = 0;
    let mut r = 0;
    let mut prev = [0u8, 0u8];
    while r < body.len() {
        let b = body[r];
        body[w] = b;
        w += 1;
        r += 1;
        if b == 0xFD && prev == [0xFF, 0xFF] && body.get(r) == Some(&0xFD) {
            r += 1;
        }
        prev = [prev[1], b];
    }
    w
}

/// A streaming decoder with an `N`-byte buffer; packets longer than `N` are rejected as
/// [`DecodeError::BadLength`]. 1024 bytes, the default, holds a fast sync read of 60 servos.
#[derive(Debug, Clone)]
pub struct Decoder<const N: usize = 1024> {
    buf: [u8; N],
    start: usize,
    end: usize,
    garbage: usize,
}

impl<const N: usize> Default for Decoder<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> Decoder<N> {
    /// An empty decoder.
    pub const fn new() -> Self {
        Decoder {
            buf: [0; N],
            start: 0,
            end: 0,
            garbage: 0,
        }
    }

    /// Drops everything buffered (e.g. before a new request, so that a late reply to the last
    /// one is not taken for the next).
    pub fn clear(&mut self) {
        self.start = 0;
        self.end = 0;
    }

    /// Bytes held that are not yet part of a returned packet.
    pub fn buffered(&self) -> usize {
        self.end - self.start
    }

    /// Total bytes skipped as garbage since creation.
    pub fn garbage_skipped(&self) -> usize {
        self.garbage
    }

    fn compact(&mut self) {
        if self.start > 0 {
            self.buf.copy_within(self.start..self.end, 0);
            self.end -= self.start;
            self.start = 0;
        }
    }

    /// Free space to read into directly (zero copy from a serial port); follow with
    /// [`Decoder::commit`].
    pub fn space(&mut self) -> &mut [u8] {
        // Moving the unconsumed tail (usually nothing, once packets are decoded) to the front
        // keeps the whole buffer available to each read.
        self.compact();
        &mut self.buf[self.end..]
    }

    /// Marks `n` bytes of [`Decoder::space`] as received.
    pub fn commit(&mut self, n: usize) {
        self.end = (self.end + n).min(N);
    }

    /// Copies in as many of `bytes` as fit; returns how many. Call [`Decoder::decode`] until
    /// it returns `None` to make room for the rest.
    pub fn push(&mut self, bytes: &[u8]) -> usize {
        let space = self.space();
        let n = space.len().min(bytes.len());
        space[..n].copy_from_slice(&bytes[..n]);
        self.commit(n);
        n
    }

    /// The next packet, an error for a corrupt one (after which decoding goes on at the next
    /// header), or `None` when more bytes are needed.
    pub fn decode(&mut self) -> Option<Result<Packet<'_>, DecodeError>> {
        loop {
            let held = &self.buf[self.start..self.end];
            match find_header(held) {
                Ok(p) => {
                    self.garbage += p;
                    self.start += p;
                }
                Err(keep) => {
                    self.garbage += held.len() - keep;
                    self.start = self.end - keep;
                    return None;
                }
            }
            // A header at `start`. Probe it without committing to it.
            let length = if self.end - self.start >= PREFIX_LEN {
                Some(u16::from_le_bytes([self.buf[self.start + 5], self.buf[self.start + 6]]))
            } else {
                None
            };
            if let Some(length) = length {
                if PREFIX_LEN + length as usize > N {
                    self.start += 1;
                    self.garbage += 1;
                    return Some(Err(DecodeError::BadLength { length }));
                }
            }
            let complete = length.is_some_and(|l| self.end - self.start >= PREFIX_LEN + l as usize);
            if !complete {
                // A corrupt length can make a header wait for bytes that belong to later packets.
                // Stuffing keeps headers out of packet bodies, so a complete, valid packet
                // further on proves this header false: resynchronise there.
                if let Some(q) = self.later_valid_packet() {
                    self.garbage += q - self.start;
                    self.start = q;
                    continue;
                }
                return None;
            }
            let start = self.start;
            return match frame(&mut self.buf[start..self.end]) {
                Ok(Some((packet, consumed))) => {
                    self.start = start + consumed;
                    Some(Ok(packet))
                }
                Ok(None) => None,
                Err(e) => {
                    self.start = start + 1;
                    self.garbage += 1;
                    Some(Err(e))
                }
            };
        }
    }

    /// Like [`Decoder::decode`], handing the packet to `f`. Loops that also read into the
    /// decoder use this: `f`'s result owns nothing of the buffer, so the borrow ends here.
    pub fn decode_with<R>(&mut self, f: impl FnOnce(Packet<'_>) -> R) -> Option<Result<R, DecodeError>> {
        Some(self.decode()?.map(f))
    }

    /// Start of a later header in the buffer that frames a complete packet with a valid CRC.
    fn later_valid_packet(&self) -> Option<usize> {
        let mut from = self.start + 1;
        while from < self.end {
            let p = from + find_header(&self.buf[from..self.end]).ok()?;
            let rest = &self.buf[p..self.end];
            if rest.len() >= PREFIX_LEN {
                let length = u16::from_le_bytes([rest[5], rest[6]]) as usize;
                let total = PREFIX_LEN + length;
                if length >= 3 && rest.len() >= total {
                    let received = u16::from_le_bytes([rest[total - 2], rest[total - 1]]);
                    if crc::checksum(&rest[..total - 2]) == received {
                        return Some(p);
                    }
                }
            }
            from = p + 1;
        }
        None
    }
}
