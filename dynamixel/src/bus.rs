//! A blocking bus client: one method per instruction, response deadlines from the bytes on
//! the wire, typed errors, and no heap allocation per transaction.
//!
//! Replies are handed to callbacks (`FnMut(id, status, data)`) rather than collected into
//! vectors, so that a control tick's sync read and sync write allocate nothing.

use std::fmt;
use std::io;
use std::time::{Duration, Instant};

use crate::decode::{DecodeError, Decoder, Packet};
use crate::encode::{self, BulkReadEntry, EncodeError, PacketWriter};
use crate::instruction::{BackupOp, ClearOp, FactoryResetMode, Instruction};
use crate::status::StatusError;
use crate::table::Register;
use crate::timing::{self, Timing};
use crate::transport::Transport;
use crate::{BROADCAST_ID, MAX_ID};

/// Largest request the client encodes.
pub const TX_CAPACITY: usize = 1024;
/// Largest reply the client decodes.
pub const RX_CAPACITY: usize = 1024;

/// A set of servo IDs, without allocation.
#[derive(Clone, Copy, Default, PartialEq, Eq, Hash)]
pub struct IdSet([u64; 4]);

impl IdSet {
    /// The empty set.
    pub const fn new() -> IdSet {
        IdSet([0; 4])
    }

    /// The set of `ids`.
    pub fn of(ids: &[u8]) -> IdSet {
        let mut s = IdSet::new();
        for &id in ids {
            s.insert(id);
        }
        s
    }

    /// Adds `id`; returns whether it was new.
    pub fn insert(&mut self, id: u8) -> bool {
        let (w, b) = (id as usize / 64, id % 64);
        let new = self.0[w] & (1 << b) == 0;
        self.0[w] |= 1 << b;
        new
    }

    /// Removes `id`; returns whether it was present.
    pub fn remove(&mut self, id: u8) -> bool {
        let (w, b) = (id as usize / 64, id % 64);
        let had = self.0[w] & (1 << b) != 0;
        self.0[w] &= !(1 << b);
        had
    }

    /// Whether `id` is in the set.
    pub fn contains(&self, id: u8) -> bool {
        self.0[id as usize / 64] & (1 << (id % 64)) != 0
    }

    /// Number of IDs.
    pub fn len(&self) -> usize {
        self.0.iter().map(|w| w.count_ones() as usize).sum()
    }

    /// Whether the set is empty.
    pub fn is_empty(&self) -> bool {
        self.0 == [0; 4]
    }

    /// The IDs in ascending order.
    pub fn iter(&self) -> impl Iterator<Item = u8> + '_ {
        (0..=255u8).filter(|&id| self.contains(id))
    }
}

impl fmt::Debug for IdSet {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_set().entries(self.iter()).finish()
    }
}

impl fmt::Display for IdSet {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, id) in self.iter().enumerate() {
            if i > 0 {
                f.write_str(", ")?;
            }
            write!(f, "{id}")?;
        }
        Ok(())
    }
}

/// A list of servo IDs that does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum IdListError {
    /// A part is not a number.
    #[error("`{part}` in `{list}` is not a servo ID")]
    NotAnId {
        /// The offending part.
        part: String,
        /// The whole list.
        list: String,
    },
    /// An ID above 252, or a range that runs backwards.
    #[error("`{part}` in `{list}` is not a range of servo IDs 0-252")]
    BadRange {
        /// The offending part.
        part: String,
        /// The whole list.
        list: String,
    },
    /// Nothing listed.
    #[error("no servo IDs in `{0}`")]
    Empty(String),
}

/// Parses `A-B` ranges and comma lists of servo IDs (`10-12,20,50`) into sorted, distinct IDs:
/// the form `dxl`, `hil` and the runtime's tools all accept.
pub fn parse_id_list(list: &str) -> Result<Vec<u8>, IdListError> {
    let mut ids = Vec::new();
    for part in list.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let (lo, hi) = part.split_once('-').unwrap_or((part, part));
        let parse = |s: &str| {
            s.trim().parse::<u16>().map_err(|_| IdListError::NotAnId {
                part: s.trim().to_string(),
                list: list.to_string(),
            })
        };
        let (lo, hi) = (parse(lo)?, parse(hi)?);
        if lo > hi || hi > MAX_ID as u16 {
            return Err(IdListError::BadRange {
                part: part.to_string(),
                list: list.to_string(),
            });
        }
        ids.extend(lo as u8..=hi as u8);
    }
    ids.sort_unstable();
    ids.dedup();
    if ids.is_empty() {
        return Err(IdListError::Empty(list.to_string()));
    }
    Ok(ids)
}

/// Why a transaction failed.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// Servos that should have answered did not before the deadline.
    #[error("{} did not answer within {:.1} ms{}", servos(.missing), .waited.as_secs_f64() * 1e3, garbled_note(.garbled))]
    NoReply {
        /// The silent servos.
        missing: IdSet,
        /// How long we waited after writing the request.
        waited: Duration,
        /// A corrupt packet that arrived meanwhile, if any (a reply damaged on the wire).
        garbled: Option<DecodeError>,
    },
    /// A servo answered with an error number.
    #[error("servo {id} answered: {error}")]
    Status {
        /// The servo.
        id: u8,
        /// Its error byte.
        error: StatusError,
    },
    /// A reply that decoded but does not fit the request.
    #[error("servo {id} sent a malformed reply: {source}")]
    Malformed {
        /// The servo (the broadcast ID for a fast reply).
        id: u8,
        /// What was wrong.
        source: DecodeError,
    },
    /// The request itself cannot be built.
    #[error("request cannot be encoded: {0}")]
    Encode(#[from] EncodeError),
    /// The request makes no sense (e.g. reading from the broadcast ID).
    #[error("invalid request: {0}")]
    InvalidRequest(&'static str),
    /// The serial link failed: unplugged adapter, closed pseudo-terminal.
    #[error("serial link failed: {0}")]
    Io(#[from] io::Error),
}

fn servos(ids: &IdSet) -> String {
    match ids.len() {
        1 => format!("servo {ids}"),
        _ => format!("servos {ids}"),
    }
}

fn garbled_note(e: &Option<DecodeError>) -> String {
    match e {
        Some(e) => format!(" (a corrupt reply arrived: {e})"),
        None => String::new(),
    }
}

impl BusError {
    /// Whether this is a lost or damaged reply, which a retry may fix, as opposed to a servo's
    /// refusal or a dead link.
    pub fn is_transient(&self) -> bool {
        matches!(self, BusError::NoReply { .. } | BusError::Malformed { .. })
    }
}

/// Runs `transaction` up to `tries` times while it fails transiently (a lost or damaged
/// reply); a servo's refusal or a dead link is returned at once.
pub fn retry_transient<R>(tries: usize, mut transaction: impl FnMut() -> Result<R, BusError>) -> Result<R, BusError> {
    let mut left = tries.max(1);
    loop {
        left -= 1;
        match transaction() {
            Err(e) if e.is_transient() && left > 0 => {}
            r => return r,
        }
    }
}

/// Reply to a ping.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PingReply {
    /// The servo.
    pub id: u8,
    /// Model Number.
    pub model: u16,
    /// Firmware Version.
    pub firmware: u8,
    /// The reply's error byte (the alert bit flags a hardware error).
    pub status: StatusError,
}

/// What the client assumes about the servos and the host.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BusConfig {
    /// The servos' Return Delay Time (factory default 250 × 2 µs = 500 µs).
    pub return_delay: Duration,
    /// Slack added once to every deadline, for the host's scheduler.
    pub margin: Duration,
    /// The servos' Status Return Level: 0 answers only ping, 1 also reads, 2 everything.
    pub status_return_level: u8,
}

impl Default for BusConfig {
    fn default() -> Self {
        BusConfig {
            return_delay: timing::return_delay(250),
            margin: Duration::from_millis(5),
            status_return_level: 2,
        }
    }
}

/// How long a broadcast ping listens by default: ROBOTIS's figure of 3 ms per possible ID,
/// since servos answer a broadcast ping in ID order.
pub const BROADCAST_PING_WINDOW: Duration = Duration::from_millis(3 * (MAX_ID as u64 + 1));

enum Flow {
    More,
    Done,
}

/// A Dynamixel bus on a [`Transport`].
pub struct Bus<T: Transport> {
    transport: T,
    config: BusConfig,
    decoder: Decoder<RX_CAPACITY>,
    tx: [u8; TX_CAPACITY],
}

impl<T: Transport + fmt::Debug> fmt::Debug for Bus<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Bus")
            .field("transport", &self.transport)
            .field("config", &self.config)
            .finish_non_exhaustive()
    }
}

fn check_unicast(id: u8) -> Result<(), BusError> {
    if id > MAX_ID {
        return Err(BusError::InvalidRequest(
            "servo IDs are 0..=252 for an instruction that replies",
        ));
    }
    Ok(())
}

impl<T: Transport> Bus<T> {
    /// A client with the default [`BusConfig`].
    pub fn new(transport: T) -> Self {
        Self::with_config(transport, BusConfig::default())
    }

    /// A client with `config`.
    pub fn with_config(transport: T, config: BusConfig) -> Self {
        Bus {
            transport,
            config,
            decoder: Decoder::new(),
            tx: [0; TX_CAPACITY],
        }
    }

    /// The current assumptions.
    pub fn config(&self) -> BusConfig {
        self.config
    }

    /// Changes the assumptions, e.g. after writing Return Delay Time to the servos.
    pub fn set_config(&mut self, config: BusConfig) {
        self.config = config;
    }

    /// The deadline arithmetic in use.
    pub fn timing(&self) -> Timing {
        Timing {
            baud: self.transport.baud_rate(),
            return_delay: self.config.return_delay,
            margin: self.config.margin + self.transport.latency(),
        }
    }

    /// The transport.
    pub fn transport(&self) -> &T {
        &self.transport
    }

    /// The transport, mutably.
    pub fn transport_mut(&mut self) -> &mut T {
        &mut self.transport
    }

    /// Gives the transport back.
    pub fn into_transport(self) -> T {
        self.transport
    }

    /// Writes `tx[..len]` after dropping stale input; returns when the write started.
    fn send(&mut self, len: usize) -> Result<Instant, BusError> {
        self.decoder.clear();
        self.transport.clear_input()?;
        let start = Instant::now();
        self.transport.write_all(&self.tx[..len])?;
        Ok(start)
    }

    /// Feeds replies to `on_packet` until it says done; on the deadline, returns the last
    /// decode error seen so that the caller can report a damaged reply.
    fn receive(
        &mut self,
        deadline: Instant,
        mut on_packet: impl FnMut(Packet<'_>) -> Result<Flow, BusError>,
    ) -> Result<Result<(), Option<DecodeError>>, BusError> {
        let mut garbled = None;
        loop {
            match self.decoder.decode_with(&mut on_packet) {
                Some(Ok(Ok(Flow::Done))) => return Ok(Ok(())),
                Some(Ok(Ok(Flow::More))) => continue,
                Some(Ok(Err(e))) => return Err(e),
                Some(Err(e)) => {
                    garbled = Some(e);
                    continue;
                }
                None => {}
            }
            // The deadline holds however much arrives: a peer that keeps talking (garbage,
            // other servos' packets) cannot stretch a transaction.
            if Instant::now() >= deadline {
                return Ok(Err(garbled));
            }
            let n = self.transport.read_until(self.decoder.space(), deadline)?;
            self.decoder.commit(n);
        }
    }

    /// One request, one status reply from `id`; the reply's parameters go to `on_params`.
    fn transact(
        &mut self,
        id: u8,
        len: usize,
        reply_params: usize,
        mut on_params: impl FnMut(&[u8]) -> Result<(), BusError>,
    ) -> Result<StatusError, BusError> {
        let window = self.timing().response_window(len, 1, timing::status_len(reply_params));
        let start = self.send(len)?;
        let mut status = StatusError::NONE;
        let outcome = self.receive(start + window, |p| {
            // Echoed requests (some half-duplex adapters) and other servos' replies are not ours.
            let Some(s) = p.status() else {
                return Ok(Flow::More);
            };
            if p.id() != id {
                return Ok(Flow::More);
            }
            status = s;
            if s.error().is_some() {
                return Err(BusError::Status { id, error: s });
            }
            on_params(p.params())?;
            Ok(Flow::Done)
        })?;
        outcome.map_err(|garbled| BusError::NoReply {
            missing: IdSet::of(&[id]),
            waited: start.elapsed(),
            garbled,
        })?;
        Ok(status)
    }

    /// Sends `tx[..len]` for an instruction that replies only at Status Return Level 2 and
    /// only when unicast.
    fn command(&mut self, id: u8, len: usize) -> Result<StatusError, BusError> {
        if id == BROADCAST_ID || self.config.status_return_level < 2 {
            self.send(len)?;
            return Ok(StatusError::NONE);
        }
        self.transact(id, len, 0, |_| Ok(()))
    }

    /// Pings one servo.
    pub fn ping(&mut self, id: u8) -> Result<PingReply, BusError> {
        check_unicast(id)?;
        let len = encode::ping(&mut self.tx, id)?.len();
        let mut reply = PingReply {
            id,
            model: 0,
            firmware: 0,
            status: StatusError::NONE,
        };
        let status = self.transact(id, len, 3, |p| {
            if p.len() != 3 {
                return Err(BusError::Malformed {
                    id,
                    source: DecodeError::ReplyLength {
                        id,
                        expected: 3,
                        actual: p.len(),
                    },
                });
            }
            reply.model = u16::from_le_bytes([p[0], p[1]]);
            reply.firmware = p[2];
            Ok(())
        })?;
        reply.status = status;
        Ok(reply)
    }

    /// Pings every servo and hands each reply to `on_reply`, listening for `window`
    /// ([`BROADCAST_PING_WINDOW`] is a safe default). Returns how many answered.
    pub fn broadcast_ping(&mut self, window: Duration, mut on_reply: impl FnMut(PingReply)) -> Result<usize, BusError> {
        let len = encode::ping(&mut self.tx, BROADCAST_ID)?.len();
        let start = self.send(len)?;
        let mut seen = IdSet::new();
        let outcome = self.receive(start + window + self.timing().margin, |p| {
            if let (Some(status), Ok((model, firmware))) = (p.status(), p.ping_reply()) {
                if seen.insert(p.id()) {
                    on_reply(PingReply {
                        id: p.id(),
                        model,
                        firmware,
                        status,
                    });
                }
            }
            Ok(Flow::More)
        })?;
        // The window always runs out: the end of listening is the normal outcome.
        debug_assert!(outcome.is_err());
        Ok(seen.len())
    }

    /// Reads `out.len()` bytes from `address`. Returns the reply's error byte, whose alert bit
    /// flags a hardware error while the data is still valid.
    pub fn read(&mut self, id: u8, address: u16, out: &mut [u8]) -> Result<StatusError, BusError> {
        check_unicast(id)?;
        let n = u16::try_from(out.len()).map_err(|_| EncodeError::BlockTooLong(out.len()))?;
        let len = encode::read(&mut self.tx, id, address, n)?.len();
        self.transact(id, len, out.len(), |p| {
            if p.len() != out.len() {
                return Err(BusError::Malformed {
                    id,
                    source: DecodeError::ReplyLength {
                        id,
                        expected: out.len(),
                        actual: p.len(),
                    },
                });
            }
            out.copy_from_slice(p);
            Ok(())
        })
    }

    /// Reads a register's value.
    pub fn read_register(&mut self, id: u8, reg: &Register) -> Result<(i32, StatusError), BusError> {
        let mut bytes = [0u8; 4];
        let buf = &mut bytes[..reg.size as usize];
        let status = self.read(id, reg.address, buf)?;
        let value = reg
            .decode(buf)
            .ok_or(BusError::InvalidRequest("register size is not 1, 2 or 4"))?;
        Ok((value, status))
    }

    /// Writes `data` at `address`. With the broadcast ID, or below Status Return Level 2, no
    /// reply is awaited.
    pub fn write(&mut self, id: u8, address: u16, data: &[u8]) -> Result<StatusError, BusError> {
        let len = encode::write(&mut self.tx, id, address, data)?.len();
        self.command(id, len)
    }

    /// Writes a register's value.
    pub fn write_register(&mut self, id: u8, reg: &Register, value: i32) -> Result<StatusError, BusError> {
        if !reg.representable(value as i64) {
            return Err(BusError::InvalidRequest("value does not fit the register's size"));
        }
        let mut bytes = [0u8; 4];
        let data = reg.encode_into(value, &mut bytes);
        let len = encode::write(&mut self.tx, id, reg.address, data)?.len();
        self.command(id, len)
    }

    /// Stages `data` at `address` for [`Bus::action`].
    pub fn reg_write(&mut self, id: u8, address: u16, data: &[u8]) -> Result<StatusError, BusError> {
        let len = encode::reg_write(&mut self.tx, id, address, data)?.len();
        self.command(id, len)
    }

    /// Applies staged writes (broadcast to apply them on every servo at once).
    pub fn action(&mut self, id: u8) -> Result<StatusError, BusError> {
        let len = encode::action(&mut self.tx, id)?.len();
        self.command(id, len)
    }

    /// Restores factory settings.
    pub fn factory_reset(&mut self, id: u8, mode: FactoryResetMode) -> Result<StatusError, BusError> {
        let len = encode::factory_reset(&mut self.tx, id, mode)?.len();
        self.command(id, len)
    }

    /// Restarts the servo's firmware (it answers first, then reboots).
    pub fn reboot(&mut self, id: u8) -> Result<StatusError, BusError> {
        let len = encode::reboot(&mut self.tx, id)?.len();
        self.command(id, len)
    }

    /// Clears multi-turn position or errors.
    pub fn clear(&mut self, id: u8, op: ClearOp) -> Result<StatusError, BusError> {
        let len = encode::clear(&mut self.tx, id, op)?.len();
        self.command(id, len)
    }

    /// Stores or restores the control table.
    pub fn control_table_backup(&mut self, id: u8, op: BackupOp) -> Result<StatusError, BusError> {
        let len = encode::control_table_backup(&mut self.tx, id, op)?.len();
        self.command(id, len)
    }

    /// Writes `length` bytes at `address` to each `(id, data)`. No reply.
    pub fn sync_write<'d>(
        &mut self,
        address: u16,
        length: u16,
        entries: impl IntoIterator<Item = (u8, &'d [u8])>,
    ) -> Result<(), BusError> {
        let len = encode::sync_write(&mut self.tx, address, length, entries)?.len();
        self.send(len)?;
        Ok(())
    }

    /// Writes a different block to each `(id, address, data)`. No reply.
    pub fn bulk_write<'d>(&mut self, entries: impl IntoIterator<Item = (u8, u16, &'d [u8])>) -> Result<(), BusError> {
        let len = encode::bulk_write(&mut self.tx, entries)?.len();
        self.send(len)?;
        Ok(())
    }

    /// Collects one status packet per servo in `expected`; `length_of(id)` is each reply's
    /// data length.
    fn collect_replies(
        &mut self,
        len: usize,
        expected: IdSet,
        reply_bytes: usize,
        length_of: impl Fn(u8) -> usize,
        mut on_reply: impl FnMut(u8, StatusError, &[u8]),
    ) -> Result<(), BusError> {
        let window = self.timing().response_window(len, expected.len(), reply_bytes);
        let start = self.send(len)?;
        let mut pending = expected;
        let mut refused: Option<BusError> = None;
        let outcome = self.receive(start + window, |p| {
            let Some(status) = p.status() else {
                return Ok(Flow::More);
            };
            let id = p.id();
            if !pending.remove(id) {
                return Ok(Flow::More);
            }
            if status.error().is_some() {
                refused.get_or_insert(BusError::Status { id, error: status });
            } else {
                let data = p
                    .params_exact(length_of(id))
                    .map_err(|source| BusError::Malformed { id, source })?;
                on_reply(id, status, data);
            }
            Ok(if pending.is_empty() { Flow::Done } else { Flow::More })
        })?;
        if let Err(garbled) = outcome {
            return Err(BusError::NoReply {
                missing: pending,
                waited: start.elapsed(),
                garbled,
            });
        }
        refused.map_or(Ok(()), Err)
    }

    /// Collects the one shared reply of a fast read and splits it into segments.
    fn collect_fast(
        &mut self,
        len: usize,
        ids: &[u8],
        lengths: impl Iterator<Item = usize> + Clone,
        mut on_reply: impl FnMut(u8, StatusError, &[u8]),
    ) -> Result<(), BusError> {
        let data: usize = lengths.clone().sum();
        let reply = timing::fast_status_len(ids.len(), data);
        // One packet, but each servo still waits its return delay before its segment.
        let window = self.timing().response_window(len, ids.len(), reply);
        let start = self.send(len)?;
        let expected = IdSet::of(ids);
        let mut refused: Option<BusError> = None;
        let outcome = self.receive(start + window, |p| {
            if !p.is_fast_reply() {
                return Ok(Flow::More);
            }
            let malformed = |source| BusError::Malformed {
                id: BROADCAST_ID,
                source,
            };
            let mut segments = p.fast_segments(lengths.clone());
            for (index, &want) in ids.iter().enumerate() {
                let s = segments
                    .next()
                    .unwrap_or(Err(DecodeError::FastSegment { index }))
                    .map_err(malformed)?;
                if s.id != want || !expected.contains(s.id) {
                    return Err(malformed(DecodeError::FastSegment { index }));
                }
                if s.error.error().is_some() {
                    refused.get_or_insert(BusError::Status {
                        id: s.id,
                        error: s.error,
                    });
                } else {
                    on_reply(s.id, s.error, s.data);
                }
            }
            // Bytes after the last segment: the reply does not have the layout asked for.
            if let Some(Err(e)) = segments.next() {
                return Err(malformed(e));
            }
            Ok(Flow::Done)
        })?;
        if let Err(garbled) = outcome {
            return Err(BusError::NoReply {
                missing: expected,
                waited: start.elapsed(),
                garbled,
            });
        }
        refused.map_or(Ok(()), Err)
    }

    fn check_group(ids: &[u8]) -> Result<(), BusError> {
        if ids.is_empty() {
            return Err(BusError::InvalidRequest("no servos to read"));
        }
        if ids.iter().any(|&id| id > MAX_ID) {
            return Err(BusError::InvalidRequest("servo IDs are 0..=252"));
        }
        if IdSet::of(ids).len() != ids.len() {
            return Err(BusError::InvalidRequest("a servo is listed twice"));
        }
        Ok(())
    }

    /// Reads `length` bytes at `address` from each of `ids`, handing each reply to
    /// `on_reply(id, status, data)` as it arrives. Servos that stay silent are named in
    /// [`BusError::NoReply`]; the others have been delivered by then.
    pub fn sync_read(
        &mut self,
        address: u16,
        length: u16,
        ids: &[u8],
        on_reply: impl FnMut(u8, StatusError, &[u8]),
    ) -> Result<(), BusError> {
        Self::check_group(ids)?;
        let len = encode::sync_read(&mut self.tx, address, length, ids)?.len();
        let reply_bytes = ids.len() * timing::status_len(length as usize);
        self.collect_replies(len, IdSet::of(ids), reply_bytes, |_| length as usize, on_reply)
    }

    /// Like [`Bus::sync_read`], with one shared reply packet: fewer headers on the wire and
    /// one return delay's worth of turnaround per servo, not a packet each.
    pub fn fast_sync_read(
        &mut self,
        address: u16,
        length: u16,
        ids: &[u8],
        on_reply: impl FnMut(u8, StatusError, &[u8]),
    ) -> Result<(), BusError> {
        Self::check_group(ids)?;
        let len = encode::fast_sync_read(&mut self.tx, address, length, ids)?.len();
        self.collect_fast(len, ids, std::iter::repeat_n(length as usize, ids.len()), on_reply)
    }

    /// Reads a different block from each servo; replies go to `on_reply(id, status, data)`.
    pub fn bulk_read(
        &mut self,
        entries: &[BulkReadEntry],
        on_reply: impl FnMut(u8, StatusError, &[u8]),
    ) -> Result<(), BusError> {
        let (ids, n) = bulk_ids(entries)?;
        Self::check_group(&ids[..n])?;
        let len = encode::bulk_read(&mut self.tx, entries)?.len();
        let reply_bytes = entries.iter().map(|e| timing::status_len(e.length as usize)).sum();
        let length_of = |id: u8| entries.iter().find(|e| e.id == id).map_or(0, |e| e.length as usize);
        self.collect_replies(len, IdSet::of(&ids[..n]), reply_bytes, length_of, on_reply)
    }

    /// Like [`Bus::bulk_read`], with one shared reply packet.
    pub fn fast_bulk_read(
        &mut self,
        entries: &[BulkReadEntry],
        on_reply: impl FnMut(u8, StatusError, &[u8]),
    ) -> Result<(), BusError> {
        let (ids, n) = bulk_ids(entries)?;
        Self::check_group(&ids[..n])?;
        let len = encode::fast_bulk_read(&mut self.tx, entries)?.len();
        self.collect_fast(len, &ids[..n], entries.iter().map(|e| e.length as usize), on_reply)
    }

    /// Sends a raw instruction with `params` and returns the reply's error byte and
    /// parameters (copied into `out`, whose filled length is returned). For diagnostics and
    /// conformance tests.
    pub fn raw(
        &mut self,
        id: u8,
        instruction: Instruction,
        params: &[u8],
        out: &mut [u8],
    ) -> Result<(StatusError, usize), BusError> {
        check_unicast(id)?;
        let mut w = PacketWriter::instruction(&mut self.tx, id, instruction);
        w.put(params);
        let len = w.finish()?.len();
        let mut n = 0;
        let status = self.transact(id, len, out.len(), |p| {
            n = p.len().min(out.len());
            out[..n].copy_from_slice(&p[..n]);
            Ok(())
        })?;
        Ok((status, n))
    }
}

fn bulk_ids(entries: &[BulkReadEntry]) -> Result<([u8; 253], usize), BusError> {
    if entries.len() > 253 {
        return Err(BusError::InvalidRequest("more than 253 servos"));
    }
    let mut ids = [0u8; 253];
    for (slot, e) in ids.iter_mut().zip(entries) {
        *slot = e.id;
    }
    Ok((ids, entries.len()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn retries_only_transient_failures() {
        let lost = || BusError::NoReply {
            missing: IdSet::of(&[1]),
            waited: Duration::ZERO,
            garbled: None,
        };
        let mut calls = 0;
        let r: Result<(), _> = retry_transient(3, || {
            calls += 1;
            Err(lost())
        });
        assert!(r.is_err() && calls == 3);
        let mut calls = 0;
        let r = retry_transient(3, || {
            calls += 1;
            if calls < 2 {
                Err(lost())
            } else {
                Ok(calls)
            }
        });
        assert_eq!(r.unwrap(), 2);
        let mut calls = 0;
        let r: Result<(), _> = retry_transient(3, || {
            calls += 1;
            Err(BusError::InvalidRequest("no"))
        });
        assert!(r.is_err() && calls == 1, "refusals are not retried");
    }

    #[test]
    fn id_lists() {
        assert_eq!(parse_id_list("10-12,20,50").unwrap(), vec![10, 11, 12, 20, 50]);
        assert_eq!(parse_id_list(" 3 , 1-2 ,3").unwrap(), vec![1, 2, 3]);
        assert!(matches!(parse_id_list("5-3"), Err(IdListError::BadRange { .. })));
        assert!(parse_id_list("300").unwrap_err().to_string().contains("0-252"));
        assert_eq!(
            parse_id_list("x").unwrap_err().to_string(),
            "`x` in `x` is not a servo ID"
        );
        assert!(matches!(parse_id_list(" , "), Err(IdListError::Empty(_))));
    }

    #[test]
    fn id_set() {
        let mut s = IdSet::of(&[10, 11, 200]);
        assert_eq!(s.len(), 3);
        assert!(s.contains(200) && !s.contains(12));
        assert!(s.remove(11) && !s.remove(11));
        assert_eq!(s.to_string(), "10, 200");
        assert!(!IdSet::of(&[]).contains(0));
        assert!(IdSet::new().is_empty());
    }

    #[test]
    fn error_messages_name_the_servo() {
        let e = BusError::NoReply {
            missing: IdSet::of(&[12]),
            waited: Duration::from_micros(1500),
            garbled: None,
        };
        assert_eq!(e.to_string(), "servo 12 did not answer within 1.5 ms");
        let e = BusError::NoReply {
            missing: IdSet::of(&[12, 31]),
            waited: Duration::from_millis(2),
            garbled: Some(DecodeError::Crc {
                id: 31,
                received: 1,
                computed: 2,
                len: 14,
            }),
        };
        assert!(e
            .to_string()
            .starts_with("servos 12, 31 did not answer within 2.0 ms (a corrupt reply arrived: CRC"));
        assert!(e.is_transient());
    }
}
