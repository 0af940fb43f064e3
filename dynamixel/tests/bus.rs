//! The bus client against a scripted responder, over an in-memory pipe and over a real
//! pseudo-terminal pair: every instruction, typed errors, deadlines and disconnects.

mod common;

use std::time::{Duration, Instant};

use common::{claw_handler, present_state, status, Responder};
use dynamixel::bus::{Bus, BusConfig, BusError, IdSet};
use dynamixel::encode::BulkReadEntry;
use dynamixel::table;
use dynamixel::transport::{pipe, SerialTransport, Transport};
use dynamixel::{ErrorNumber, Instruction, Packet, StatusError, BROADCAST_ID};

const CLAW: [u8; 10] = [10, 11, 12, 20, 21, 22, 30, 31, 32, 50];

fn quick() -> BusConfig {
    BusConfig {
        return_delay: Duration::ZERO,
        margin: Duration::from_millis(200),
        status_return_level: 2,
    }
}

fn pipe_bus(ids: &'static [u8]) -> (Bus<dynamixel::transport::PipeEnd>, Responder) {
    let (host, device) = pipe(1_000_000);
    let r = Responder::spawn(device, Duration::ZERO, claw_handler(ids));
    (Bus::with_config(host, quick()), r)
}

#[test]
fn ping_read_write_and_commands() {
    let (mut bus, _r) = pipe_bus(&CLAW);
    let p = bus.ping(10).unwrap();
    assert_eq!((p.id, p.model, p.firmware), (10, 1040, 45));
    assert_eq!(table::Model::from_number(p.model), Some(table::Model::Xh430V350));

    let mut out = [0u8; 10];
    assert_eq!(bus.read(21, 126, &mut out).unwrap(), StatusError::NONE);
    assert_eq!(out, present_state(21));
    let (pos, _) = bus.read_register(21, &table::PRESENT_POSITION).unwrap();
    assert_eq!(pos, 2048 + 21);
    let (cur, _) = bus.read_register(21, &table::PRESENT_CURRENT).unwrap();
    assert_eq!(cur, -21);

    assert_eq!(
        bus.write_register(10, &table::GOAL_POSITION, 2000).unwrap(),
        StatusError::NONE
    );
    for r in [
        bus.reboot(10),
        bus.action(10),
        bus.reg_write(10, 116, &[0, 8, 0, 0]),
        bus.clear(10, dynamixel::ClearOp::MultiTurn),
        bus.factory_reset(10, dynamixel::FactoryResetMode::ExceptIdAndBaud),
        bus.control_table_backup(10, dynamixel::BackupOp::Store),
    ] {
        assert_eq!(r.unwrap(), StatusError::NONE);
    }
    // Broadcast writes expect no reply and return at once.
    let t = Instant::now();
    bus.write(BROADCAST_ID, 65, &[1]).unwrap();
    assert!(t.elapsed() < Duration::from_millis(100));
}

#[test]
fn servo_errors_are_typed() {
    let (mut bus, _r) = pipe_bus(&CLAW);
    // Writing a read-only register: Access error, named servo.
    let e = bus.write_register(11, &table::PRESENT_POSITION, 5).unwrap_err();
    assert!(
        matches!(e, BusError::Status { id: 11, error } if error.error() == Some(ErrorNumber::Access)),
        "{e}"
    );
    assert_eq!(e.to_string(), "servo 11 answered: access error");
    let mut out = [0u8; 4];
    let e = bus.read(11, 600, &mut out).unwrap_err();
    assert!(matches!(e, BusError::Status { id: 11, .. }));
    // The alert bit alone is not a failure: the data is valid, and the caller sees the flag.
    let (hw, s) = bus.read_register(12, &table::HARDWARE_ERROR_STATUS).unwrap();
    assert!(s.alert());
    assert!(dynamixel::HardwareErrorStatus(hw as u8).contains(dynamixel::HardwareErrorStatus::OVERHEATING));
    // Out-of-range values never reach the wire.
    assert!(matches!(
        bus.write_register(11, &table::LED, 300),
        Err(BusError::InvalidRequest(_))
    ));
    assert!(matches!(bus.ping(BROADCAST_ID), Err(BusError::InvalidRequest(_))));
}

#[test]
fn group_reads_deliver_every_servo() {
    let (mut bus, _r) = pipe_bus(&CLAW);
    for fast in [false, true] {
        let mut got = Vec::new();
        let r = if fast {
            bus.fast_sync_read(126, 10, &CLAW, |id, s, d| got.push((id, s, d.to_vec())))
        } else {
            bus.sync_read(126, 10, &CLAW, |id, s, d| got.push((id, s, d.to_vec())))
        };
        r.unwrap();
        assert_eq!(got.len(), 10, "fast={fast}");
        for (id, s, d) in got {
            assert_eq!(s, StatusError::NONE);
            assert_eq!(d, present_state(id));
        }
    }
    let entries = [
        BulkReadEntry {
            id: 10,
            address: 132,
            length: 4,
        },
        BulkReadEntry {
            id: 20,
            address: 126,
            length: 2,
        },
        BulkReadEntry {
            id: 50,
            address: 128,
            length: 8,
        },
    ];
    for fast in [false, true] {
        let mut got = Vec::new();
        let f = |id: u8, _s: StatusError, d: &[u8]| got.push((id, d.to_vec()));
        if fast {
            bus.fast_bulk_read(&entries, f)
        } else {
            bus.bulk_read(&entries, f)
        }
        .unwrap();
        assert_eq!(got.len(), 3);
        assert_eq!(got[0], (10, present_state(10)[6..10].to_vec()));
        assert_eq!(got[1], (20, present_state(20)[0..2].to_vec()));
        assert_eq!(got[2], (50, present_state(50)[2..10].to_vec()));
    }
    let mut seen = Vec::new();
    let n = bus
        .broadcast_ping(Duration::from_millis(50), |r| seen.push(r.id))
        .unwrap();
    assert_eq!(n, 10);
    assert_eq!(seen, CLAW);
    assert!(matches!(
        bus.sync_read(126, 10, &[10, 10], |_, _, _| {}),
        Err(BusError::InvalidRequest(_))
    ));
}

#[test]
fn silent_servos_are_named_and_cost_only_the_deadline() {
    // Servo 31 is unplugged.
    static PRESENT: [u8; 9] = [10, 11, 12, 20, 21, 22, 30, 32, 50];
    let (host, device) = pipe(1_000_000);
    let _r = Responder::spawn(device, Duration::ZERO, claw_handler(&PRESENT));
    let margin = Duration::from_millis(30);
    let mut bus = Bus::with_config(host, BusConfig { margin, ..quick() });
    let mut got = IdSet::new();
    let t = Instant::now();
    let e = bus.sync_read(126, 10, &CLAW, |id, _, _| {
        got.insert(id);
    });
    let waited = t.elapsed();
    match e {
        Err(BusError::NoReply {
            missing, garbled: None, ..
        }) => assert_eq!(missing, IdSet::of(&[31])),
        other => panic!("expected NoReply, got {other:?}"),
    }
    assert_eq!(got, IdSet::of(&PRESENT));
    let window = bus.timing().response_window(24, 10, 10 * 21);
    assert!(waited >= window, "gave up before the deadline: {waited:?} < {window:?}");
    assert!(
        waited < window + Duration::from_millis(100),
        "waited {waited:?} for a {window:?} window"
    );
    let e = bus.ping(31).unwrap_err();
    assert!(e.to_string().starts_with("servo 31 did not answer within"), "{e}");
}

#[test]
fn corrupt_replies_are_reported_as_such() {
    let (host, device) = pipe(1_000_000);
    let _r = Responder::spawn(device, Duration::ZERO, |p: Packet<'_>| {
        let mut reply = status(p.id(), StatusError::NONE, &[1, 2, 3]);
        let n = reply.len();
        reply[n - 1] ^= 0xFF; // bad CRC
        vec![reply]
    });
    let mut bus = Bus::with_config(
        host,
        BusConfig {
            margin: Duration::from_millis(20),
            ..quick()
        },
    );
    match bus.ping(3) {
        Err(BusError::NoReply {
            garbled: Some(dynamixel::DecodeError::Crc { id: 3, .. }),
            ..
        }) => {}
        other => panic!("expected a garbled NoReply, got {other:?}"),
    }
}

#[test]
fn a_dropped_link_is_an_io_error_not_a_hang() {
    let (host, device) = pipe(1_000_000);
    drop(device);
    let mut bus = Bus::with_config(host, quick());
    let t = Instant::now();
    assert!(matches!(bus.ping(1), Err(BusError::Io(_))));
    assert!(t.elapsed() < Duration::from_millis(100));
}

#[test]
fn sync_write_reaches_the_wire_unchanged() {
    let (host, mut device) = pipe(1_000_000);
    let mut bus = Bus::with_config(host, quick());
    let goals: Vec<[u8; 4]> = CLAW.iter().map(|&id| (1000 + id as i32).to_le_bytes()).collect();
    bus.sync_write(116, 4, CLAW.iter().copied().zip(goals.iter().map(|g| &g[..])))
        .unwrap();
    let mut buf = [0u8; 128];
    let n = device
        .read_until(&mut buf, Instant::now() + Duration::from_millis(100))
        .unwrap();
    let mut d: dynamixel::Decoder = dynamixel::Decoder::new();
    d.push(&buf[..n]);
    let p = d.decode().unwrap().unwrap();
    assert_eq!(p.instruction(), Some(Instruction::SyncWrite));
    let params = p.params();
    assert_eq!(&params[..4], &[116, 0, 4, 0]);
    for (chunk, &id) in params[4..].chunks(5).zip(&CLAW) {
        assert_eq!(chunk[0], id);
        assert_eq!(i32::from_le_bytes(chunk[1..5].try_into().unwrap()), 1000 + id as i32);
    }
}

/// The same client over a real pseudo-terminal pair, through `serialport`: the path the
/// runtime takes to a U2D2, short of the USB adapter.
#[test]
fn pseudo_terminal_loopback() {
    let (master, slave) = serialport::TTYPort::pair().expect("open a pty pair");
    let device = SerialTransport::from_tty(master, 1_000_000);
    let _r = Responder::spawn(device, Duration::ZERO, claw_handler(&CLAW));
    let mut bus = Bus::with_config(SerialTransport::from_tty(slave, 1_000_000), quick());
    for _ in 0..20 {
        let mut n = 0;
        bus.sync_read(126, 10, &CLAW, |id, _, d| {
            assert_eq!(d, present_state(id));
            n += 1;
        })
        .unwrap();
        assert_eq!(n, 10);
        let mut m = 0;
        bus.fast_sync_read(126, 10, &CLAW, |_, _, _| m += 1).unwrap();
        assert_eq!(m, 10);
    }
    // With a 2 s margin, replies that arrive at once must end the wait at once: no padding.
    bus.set_config(BusConfig {
        margin: Duration::from_secs(2),
        ..quick()
    });
    let t = Instant::now();
    bus.sync_read(126, 10, &CLAW, |_, _, _| {}).unwrap();
    assert!(
        t.elapsed() < Duration::from_millis(500),
        "sync read took {:?}",
        t.elapsed()
    );
    assert_eq!(bus.ping(50).unwrap().model, 1040);
}

#[test]
fn pseudo_terminal_hangup_is_an_io_error() {
    let (master, slave) = serialport::TTYPort::pair().expect("open a pty pair");
    let mut bus = Bus::with_config(SerialTransport::from_tty(slave, 1_000_000), quick());
    drop(master);
    let t = Instant::now();
    let e = bus.ping(1).unwrap_err();
    assert!(matches!(e, BusError::Io(_)), "{e:?}");
    assert!(t.elapsed() < Duration::from_millis(150));
}

/// A peer that never stops talking: every read returns bytes at once (no header among them).
struct Chatty;

impl Transport for Chatty {
    fn write_all(&mut self, _: &[u8]) -> std::io::Result<()> {
        Ok(())
    }
    fn read_until(&mut self, buf: &mut [u8], _: Instant) -> std::io::Result<usize> {
        let n = buf.len().min(16);
        buf[..n].fill(0xAA);
        Ok(n)
    }
    fn clear_input(&mut self) -> std::io::Result<()> {
        Ok(())
    }
    fn baud_rate(&self) -> u32 {
        1_000_000
    }
}

#[test]
fn a_chatty_peer_cannot_stretch_a_transaction_past_its_deadline() {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let margin = Duration::from_millis(20);
        let mut bus = Bus::with_config(Chatty, BusConfig { margin, ..quick() });
        let window = bus.timing().response_window(14, 1, dynamixel::timing::status_len(4));
        let t = Instant::now();
        let r = bus.read_register(11, &table::PRESENT_POSITION).map(|_| ());
        let _ = tx.send((r, t.elapsed(), window));
    });
    let (r, waited, window) = rx
        .recv_timeout(Duration::from_secs(5))
        .expect("the read never returned: the deadline did not hold");
    assert!(matches!(r, Err(BusError::NoReply { .. })), "{r:?}");
    assert!(
        waited < window + Duration::from_millis(50),
        "{waited:?} for a {window:?} window"
    );
}

/// A fast reply from servos `ids` (4 data bytes each), built as a servo chain would.
fn fast_reply(ids: &[u8]) -> Vec<u8> {
    let mut buf = vec![0u8; 256];
    let mut w = dynamixel::PacketWriter::fast_status(&mut buf, ids.len(), 4 * ids.len());
    for (k, &id) in ids.iter().enumerate() {
        w.fast_segment(StatusError::NONE, id, &[id, 0, 0, 0], k + 1 == ids.len());
    }
    w.finish().unwrap().to_vec()
}

fn fast_bus(reply: Vec<u8>) -> (Bus<dynamixel::transport::PipeEnd>, Responder) {
    let (host, device) = pipe(1_000_000);
    let r = Responder::spawn(device, Duration::ZERO, move |_| vec![reply.clone()]);
    (Bus::with_config(host, quick()), r)
}

#[test]
fn a_fast_reply_segment_with_a_bad_crc_is_refused() {
    let mut reply = fast_reply(&[1, 2, 3]);
    // Segment 0 ends at byte 14 (header 7, instruction, error, ID, 4 data): damage its CRC and
    // re-seal the packet, as a servo that miscomputed it would.
    reply[14] ^= 0x01;
    let n = reply.len();
    let c = dynamixel::crc::checksum(&reply[..n - 2]);
    reply[n - 2..].copy_from_slice(&c.to_le_bytes());
    let (mut bus, _r) = fast_bus(reply);
    let mut got = Vec::new();
    let e = bus.fast_sync_read(132, 4, &[1, 2, 3], |id, _, _| got.push(id));
    assert!(
        matches!(
            e,
            Err(BusError::Malformed {
                source: dynamixel::DecodeError::FastSegmentCrc { index: 0, id: 1, .. },
                ..
            })
        ),
        "{e:?}"
    );
    assert!(got.is_empty(), "no data from a damaged reply");
    // The same reply intact is accepted.
    let (mut bus, _r) = fast_bus(fast_reply(&[1, 2, 3]));
    bus.fast_sync_read(132, 4, &[1, 2, 3], |_, _, _| {}).unwrap();
}

#[test]
fn bytes_after_the_last_asked_segment_make_a_fast_reply_malformed() {
    // Asked for servos 1 and 2; the reply carries a third segment.
    let (mut bus, _r) = fast_bus(fast_reply(&[1, 2, 3]));
    let e = bus.fast_sync_read(132, 4, &[1, 2], |_, _, _| {});
    assert!(
        matches!(
            e,
            Err(BusError::Malformed {
                source: dynamixel::DecodeError::FastSegment { index: 2 },
                ..
            })
        ),
        "{e:?}"
    );
}
