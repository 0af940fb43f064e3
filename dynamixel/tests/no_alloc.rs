//! Zero heap allocations per control cycle: a counting global allocator watches the calling
//! thread while the codec (and then the bus client over a pseudo-terminal) encodes a 10-servo
//! sync write and decodes a 10-servo sync read.

mod common;

use std::time::Duration;

use dynamixel::bus::{Bus, BusConfig};
use dynamixel::transport::SerialTransport;
use dynamixel::{encode, Decoder, Instruction, PacketWriter, StatusError};

#[path = "support/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::allocations_during;

const IDS: [u8; 10] = [10, 11, 12, 20, 21, 22, 30, 31, 32, 50];

#[test]
fn codec_cycle_allocates_nothing() {
    // The replies a sync read of 10 servos brings back, as one byte stream.
    let mut wire = [0u8; 256];
    let mut n = 0;
    for &id in &IDS {
        let mut b = [0u8; 32];
        let p = encode::status(&mut b, id, StatusError::NONE, &common::present_state(id)).unwrap();
        wire[n..n + p.len()].copy_from_slice(p);
        n += p.len();
    }
    let mut decoder: Decoder<512> = Decoder::new();
    let count = allocations_during(|| {
        for _ in 0..100 {
            let mut tx = [0u8; 128];
            let goals = [[0u8, 8, 0, 0]; 10];
            let sw =
                encode::sync_write(&mut tx, 116, 4, IDS.iter().copied().zip(goals.iter().map(|g| &g[..]))).unwrap();
            assert_eq!(sw.len(), 7 + 1 + 4 + 10 * 5 + 2);
            let mut w = PacketWriter::instruction(&mut tx, 0xFE, Instruction::SyncRead);
            w.put_u16(126).put_u16(10).put(&IDS);
            w.finish().unwrap();
            assert_eq!(decoder.push(&wire[..n]), n);
            let mut seen = 0;
            while let Some(p) = decoder.decode() {
                assert_eq!(p.unwrap().params().len(), 10);
                seen += 1;
            }
            assert_eq!(seen, 10);
        }
    });
    assert_eq!(count, 0, "the codec allocated {count} times in 100 cycles");
}

#[test]
fn bus_cycle_over_a_pty_allocates_nothing_after_warm_up() {
    let (master, slave) = serialport::TTYPort::pair().unwrap();
    let _r = common::Responder::spawn(
        SerialTransport::from_tty(master, 1_000_000),
        Duration::ZERO,
        |p| match p.instruction() {
            Some(Instruction::SyncRead) => p.params()[4..]
                .iter()
                .map(|&id| common::status(id, StatusError::NONE, &common::present_state(id)))
                .collect(),
            _ => vec![],
        },
    );
    let config = BusConfig {
        return_delay: Duration::ZERO,
        margin: Duration::from_millis(500),
        status_return_level: 2,
    };
    let mut bus = Bus::with_config(SerialTransport::from_tty(slave, 1_000_000), config);
    let goals = [[0u8, 8, 0, 0]; 10];
    let mut cycle = || {
        let mut positions = [0i32; 10];
        bus.sync_read(126, 10, &IDS, |id, _, d| {
            let i = IDS.iter().position(|&x| x == id).unwrap();
            positions[i] = i32::from_le_bytes([d[6], d[7], d[8], d[9]]);
        })
        .unwrap();
        assert_eq!(positions[0], 2048 + 10);
        bus.sync_write(116, 4, IDS.iter().copied().zip(goals.iter().map(|g| &g[..])))
            .unwrap();
    };
    cycle();
    let count = allocations_during(|| {
        for _ in 0..50 {
            cycle();
        }
    });
    assert_eq!(count, 0, "the bus client allocated {count} times in 50 cycles");
}

/// The fault path too: a sync read that nobody answers (a dropped cable) ends in
/// `BusError::NoReply` after its deadline without touching the heap, so a control loop can
/// ride out silent ticks without allocating.
#[test]
fn a_read_that_times_out_allocates_nothing() {
    let (_silent, slave) = serialport::TTYPort::pair().unwrap();
    let config = BusConfig {
        return_delay: Duration::ZERO,
        margin: Duration::from_millis(1),
        status_return_level: 2,
    };
    let mut bus = Bus::with_config(SerialTransport::from_tty(slave, 1_000_000), config);
    let mut timed_out = 0;
    let mut read = || {
        let e = bus.sync_read(126, 10, &IDS, |_, _, _| {}).unwrap_err();
        if matches!(e, dynamixel::bus::BusError::NoReply { .. }) {
            timed_out += 1;
        }
    };
    read();
    let count = allocations_during(|| {
        for _ in 0..20 {
            read();
        }
    });
    assert_eq!(timed_out, 21, "every read should end in NoReply");
    assert_eq!(count, 0, "20 timed-out reads allocated {count} times");
}
