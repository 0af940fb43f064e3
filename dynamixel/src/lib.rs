//! Dynamixel Protocol 2.0.
//!
//! The crate is split the way a driver for hostile hardware should be:
//!
//! * a `#![no_std]`, allocation-free **core** — [`crc`], [`encode`], [`decode`], [`status`],
//!   [`table`], [`units`] and [`timing`] — that turns requests into bytes and bytes into
//!   typed replies. It owns no buffers beyond what the caller hands it (or a fixed-size
//!   [`decode::Decoder`]), so it runs on a microcontroller, inside the real-time control tick,
//!   and inside the HIL harness's virtual servos, which reuse it instead of a second codec;
//! * an optional `std` **shell** (feature `std`) — [`transport`] and [`bus`] — that moves those
//!   bytes over a serial port or an in-memory pipe, with response deadlines computed from
//!   the bytes on the wire instead of a fixed padding;
//! * the `dxl` diagnostics binary (feature `cli`).
//!
//! Build only the core with `cargo build -p dynamixel --no-default-features`.
#![cfg_attr(not(feature = "std"), no_std)]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod crc;
pub mod decode;
pub mod encode;
pub mod instruction;
pub mod status;
pub mod table;
pub mod timing;
pub mod units;

#[cfg(feature = "std")]
pub mod bus;
#[cfg(feature = "std")]
pub mod transport;

pub use decode::{DecodeError, Decoder, FastSegment, FastSegments, Packet, PacketKind};
pub use encode::{EncodeError, PacketWriter};
pub use instruction::{BackupOp, ClearOp, FactoryResetMode, Instruction};
pub use status::{ErrorNumber, HardwareErrorStatus, StatusError};

/// The four header bytes that start every Protocol 2.0 packet (`FF FF FD` plus a reserved `00`).
pub const HEADER: [u8; 4] = [0xFF, 0xFF, 0xFD, 0x00];
/// Packet ID that addresses every servo on the bus; also the ID of a fast-read reply.
pub const BROADCAST_ID: u8 = 0xFE;
/// Highest ID a servo may have.
pub const MAX_ID: u8 = 252;
/// Bytes before the instruction field: header (4), ID (1) and length (2).
pub const PREFIX_LEN: usize = 7;
/// The instruction byte that marks a status (reply) packet.
pub const STATUS_INSTRUCTION: u8 = 0x55;
