//! `VirtualBus::handle` against random and mutated requests (seeded, so a failure
//! reproduces): it never panics, every reply is one well-formed status packet, and every
//! writable register stays inside the control table's range.

use std::time::Duration;

use dynamixel::table::{self, Access, Model};
use dynamixel::{encode, Decoder, ErrorNumber, Instruction, PacketKind, PacketWriter, BROADCAST_ID};
use hil::{Injector, VirtualBus};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

const IDS: [u8; 3] = [1, 2, 3];

fn bus() -> VirtualBus {
    VirtualBus::servos(&IDS, Model::Xh430V350, 1_000_000, Injector::none())
}

/// Feeds `bytes` to the bus as a server does and returns the replies' bytes.
fn feed(bus: &mut VirtualBus, bytes: &[u8]) -> Vec<Vec<u8>> {
    let mut d: Decoder<4096> = Decoder::new();
    let mut rest = bytes;
    let mut replies = Vec::new();
    while !rest.is_empty() {
        let n = d.push(rest);
        rest = &rest[n..];
        while let Some(found) = d.decode() {
            replies.extend(bus.answer(found).into_iter().map(|r| r.bytes));
        }
        if n == 0 {
            break;
        }
    }
    replies
}

/// An address near the interesting part of the table (registers, reserved gaps, the end).
fn address(rng: &mut StdRng) -> u16 {
    match rng.random_range(0..6) {
        0 => rng.random(),
        1 => rng.random_range(600..700),
        _ => table::X_SERIES[rng.random_range(0..table::X_SERIES.len())].address + rng.random_range(0..3),
    }
}

fn length(rng: &mut StdRng) -> u16 {
    match rng.random_range(0..8) {
        0 => 0,
        1 => rng.random(),
        2 => u16::MAX - rng.random_range(0..8),
        _ => rng.random_range(1..16),
    }
}

fn id(rng: &mut StdRng) -> u8 {
    match rng.random_range(0..6) {
        0 => BROADCAST_ID,
        1 => rng.random(),
        _ => IDS[rng.random_range(0..IDS.len())],
    }
}

/// A request: well-formed instructions with odd arguments, unknown instruction codes, or
/// random parameter bytes.
fn request(rng: &mut StdRng) -> Vec<u8> {
    let mut b = vec![0u8; 2048];
    let a = address(rng);
    let n = length(rng);
    let ids: Vec<u8> = (0..rng.random_range(0..5)).map(|_| id(rng)).collect();
    let data: Vec<u8> = (0..rng.random_range(0..12)).map(|_| rng.random()).collect();
    let out = match rng.random_range(0..10) {
        0 => encode::read(&mut b, id(rng), a, n).map(<[u8]>::to_vec),
        1 => encode::write(&mut b, id(rng), a, &data).map(<[u8]>::to_vec),
        2 => encode::sync_read(&mut b, a, n, &ids).map(<[u8]>::to_vec),
        3 => encode::fast_sync_read(&mut b, a, n, &ids).map(<[u8]>::to_vec),
        4 => encode::ping(&mut b, id(rng)).map(<[u8]>::to_vec),
        _ => {
            // Any instruction code (known or not) with random parameters.
            let code = if rng.random_bool(0.8) {
                Instruction::ALL[rng.random_range(0..Instruction::ALL.len())] as u8
            } else {
                rng.random()
            };
            let params: Vec<u8> = (0..rng.random_range(0..40)).map(|_| rng.random()).collect();
            let mut w = PacketWriter::raw_instruction(&mut b, id(rng), code);
            w.put(&params);
            w.finish().map(<[u8]>::to_vec)
        }
    };
    out.unwrap_or_default()
}

fn check_reply(bytes: &[u8]) {
    let mut d: Decoder<{ 70 * 1024 }> = Decoder::new();
    assert_eq!(d.push(bytes), bytes.len(), "reply larger than any packet");
    match d.decode() {
        Some(Ok(p)) => {
            assert!(
                matches!(p.kind(), PacketKind::Status(_)),
                "a reply that is not a status"
            );
        }
        // A fast reply whose chain broke at a listed servo that is not on the bus is the
        // prefix sent so far, as on a real bus: header, the broadcast ID, a length it falls short of.
        None if bytes.len() > 7 && bytes[..5] == [0xFF, 0xFF, 0xFD, 0x00, BROADCAST_ID] => {
            let declared = u16::from_le_bytes([bytes[5], bytes[6]]) as usize;
            assert!(bytes.len() < 7 + declared, "a complete fast reply that does not decode");
            return;
        }
        other => panic!(
            "a reply that does not decode: {other:?} ({} bytes: {:02X?}…)",
            bytes.len(),
            &bytes[..bytes.len().min(16)]
        ),
    }
    assert!(d.decode().is_none(), "more than one packet in one reply");
}

fn check_state(bus: &VirtualBus) {
    // Requests may have changed IDs (a write to ID is a valid request).
    for id in bus.ids() {
        let s = bus.servo(id).unwrap();
        for r in table::X_SERIES.iter().filter(|r| r.access == Access::ReadWrite) {
            let v = s.get(r);
            let (lo, hi) = s.model().range(r);
            // A tripped bus watchdog reads −1 (the e-manual's error value).
            let ok = (lo..=hi).contains(&v) || (r.address == table::BUS_WATCHDOG.address && v == -1);
            assert!(ok, "servo {id}: {} = {v}, outside [{lo}, {hi}]", r.name);
        }
    }
}

#[test]
fn random_and_mutated_requests_never_panic_and_every_reply_decodes() {
    let mut rng = StdRng::seed_from_u64(25);
    let mut bus = bus();
    let mut replies = 0usize;
    for k in 0..40_000 {
        let mut req = request(&mut rng);
        if req.is_empty() {
            continue;
        }
        match rng.random_range(0..4) {
            // Flip bits (the CRC then fails, mostly) ...
            0 => {
                let i = rng.random_range(0..req.len());
                req[i] ^= 1 << rng.random_range(0..8);
            }
            // ... or cut the packet short, or add a tail of noise.
            1 => req.truncate(rng.random_range(0..req.len())),
            2 => req.extend((0..rng.random_range(1..8)).map(|_| rng.random::<u8>())),
            _ => {}
        }
        for r in feed(&mut bus, &req) {
            check_reply(&r);
            replies += 1;
        }
        if k % 100 == 0 {
            bus.advance(Duration::from_millis(rng.random_range(0..50))).unwrap();
            check_state(&bus);
        }
        // A fresh claw now and then: random writes change IDs, baud rates, return levels.
        if k % 1000 == 999 {
            bus = self::bus();
        }
    }
    check_state(&bus);
    assert!(
        replies > 10_000,
        "only {replies} replies: the requests hardly reach the servos"
    );
}

#[test]
fn a_fast_read_longer_than_any_packet_is_refused_not_a_panic() {
    let mut bus = bus();
    let mut b = [0u8; 64];
    // Refused blocks keep their declared length in a fast reply: 65,531 bytes would overflow it.
    for ids in [&[1u8][..], &[1, 2, 3]] {
        let req = encode::fast_sync_read(&mut b, 0, 65_531, ids).unwrap().to_vec();
        let replies = feed(&mut bus, &req);
        assert_eq!(replies.len(), 1);
        let mut d: Decoder = Decoder::new();
        d.push(&replies[0]);
        let p = d.decode().unwrap().unwrap();
        assert_eq!(
            (p.id(), p.status().unwrap().error()),
            (1, Some(ErrorNumber::DataLength))
        );
    }
}
