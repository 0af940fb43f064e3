//! Property tests of the codec: round trips, and the streaming decoder on random and mutated
//! byte streams (100k+ cases with a fixed seed, so a failure reproduces). The decoder must
//! never panic, and must find every well-formed packet that garbage or corrupt packets
//! surround.

use dynamixel::{DecodeError, Decoder, Instruction, PacketWriter, StatusError, BROADCAST_ID};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Bytes drawn mostly from the header's alphabet, so that fake headers, stuffing patterns and
/// near-misses are common rather than one-in-four-billion.
fn nasty_byte(rng: &mut StdRng) -> u8 {
    match rng.random_range(0..10) {
        0..=2 => 0xFF,
        3..=4 => 0xFD,
        5..=6 => 0x00,
        _ => rng.random(),
    }
}

fn random_params(rng: &mut StdRng, max: usize) -> Vec<u8> {
    let n = rng.random_range(0..=max);
    (0..n).map(|_| nasty_byte(rng)).collect()
}

/// A random valid packet: its bytes and what it should decode to (id, instruction, params).
#[derive(Debug, Clone, PartialEq)]
struct Expected {
    id: u8,
    instruction: u8,
    error: Option<u8>,
    params: Vec<u8>,
}

fn random_packet(rng: &mut StdRng, max_params: usize) -> (Vec<u8>, Expected) {
    let mut buf = vec![0u8; 2 * max_params + 32];
    let id = rng.random_range(0..=252u8);
    let params = random_params(rng, max_params);
    if rng.random_bool(0.5) {
        let inst = Instruction::ALL[rng.random_range(0..Instruction::ALL.len())];
        let mut w = PacketWriter::instruction(&mut buf, id, inst);
        w.put(&params);
        let bytes = w.finish().unwrap().to_vec();
        (
            bytes,
            Expected {
                id,
                instruction: inst as u8,
                error: None,
                params,
            },
        )
    } else {
        let err: u8 = if rng.random_bool(0.8) { 0 } else { rng.random() };
        let mut w = PacketWriter::status(&mut buf, id, StatusError(err));
        w.put(&params);
        let bytes = w.finish().unwrap().to_vec();
        (
            bytes,
            Expected {
                id,
                instruction: 0x55,
                error: Some(err),
                params,
            },
        )
    }
}

/// Feeds `stream` in random chunks and returns every decoded packet and error count.
fn decode_all<const N: usize>(rng: &mut StdRng, stream: &[u8]) -> (Vec<Expected>, usize) {
    let mut d: Decoder<N> = Decoder::new();
    let mut found = Vec::new();
    let mut errors = 0;
    let mut pos = 0;
    loop {
        while let Some(r) = d.decode() {
            match r {
                Ok(p) => found.push(Expected {
                    id: p.id(),
                    instruction: if p.status().is_some() { 0x55 } else { p.kind_code() },
                    error: p.status().map(|e| e.0),
                    params: p.params().to_vec(),
                }),
                Err(DecodeError::BadLength { .. } | DecodeError::Crc { .. }) => errors += 1,
                Err(e) => panic!("unexpected error from the streaming decoder: {e}"),
            }
        }
        if pos == stream.len() {
            break;
        }
        let chunk = rng.random_range(1..=64).min(stream.len() - pos);
        let took = d.push(&stream[pos..pos + chunk]);
        assert!(took > 0 || chunk == 0, "decoder stuck with a full buffer");
        pos += took;
    }
    (found, errors)
}

trait KindCode {
    fn kind_code(&self) -> u8;
}
impl KindCode for dynamixel::Packet<'_> {
    fn kind_code(&self) -> u8 {
        match self.kind() {
            dynamixel::PacketKind::Instruction(c) => c,
            dynamixel::PacketKind::Status(_) => 0x55,
        }
    }
}

fn is_subsequence(needles: &[Expected], hay: &[Expected]) -> bool {
    let mut it = hay.iter();
    needles.iter().all(|n| it.any(|h| h == n))
}

#[test]
fn round_trip_with_stuffing() {
    let mut rng = StdRng::seed_from_u64(1);
    let mut stuffed = 0;
    for _ in 0..20_000 {
        let (bytes, expected) = random_packet(&mut rng, 80);
        if bytes.len() > 7 + 3 + expected.params.len() + expected.error.map_or(0, |_| 1) {
            stuffed += 1;
        }
        let mut d: Decoder = Decoder::new();
        d.push(&bytes);
        let p = d.decode().unwrap().unwrap();
        assert_eq!(p.id(), expected.id);
        assert_eq!(p.params(), &expected.params[..]);
        assert_eq!(p.status().map(|e| e.0), expected.error);
        assert!(d.decode().is_none());
        assert_eq!(d.garbage_skipped(), 0);
    }
    assert!(
        stuffed > 1000,
        "the generator must exercise stuffing ({stuffed} stuffed packets)"
    );
}

#[test]
fn fast_reply_round_trip() {
    let mut rng = StdRng::seed_from_u64(2);
    for _ in 0..5_000 {
        let n = rng.random_range(1..=12usize);
        let lengths: Vec<usize> = (0..n).map(|_| rng.random_range(0..=12)).collect();
        let segs: Vec<(u8, u8, Vec<u8>)> = lengths
            .iter()
            .map(|&l| {
                (
                    rng.random(),
                    rng.random_range(0..=252),
                    (0..l).map(|_| nasty_byte(&mut rng)).collect(),
                )
            })
            .collect();
        let mut buf = [0u8; 512];
        let mut w = PacketWriter::fast_status(&mut buf, n, lengths.iter().sum());
        for (i, (err, id, data)) in segs.iter().enumerate() {
            w.fast_segment(StatusError(*err), *id, data, i + 1 == n);
        }
        let bytes = w.finish().unwrap().to_vec();
        let mut d: Decoder = Decoder::new();
        d.push(&bytes);
        let p = d.decode().unwrap().unwrap();
        assert!(p.is_fast_reply());
        assert_eq!(p.id(), BROADCAST_ID);
        let got: Vec<_> = p.fast_segments(lengths.iter().copied()).map(|s| s.unwrap()).collect();
        assert_eq!(got.len(), n);
        for (g, (err, id, data)) in got.iter().zip(&segs) {
            assert_eq!((g.error.0, g.id, g.data), (*err, *id, &data[..]));
        }
        // A wrong layout is an error, not a panic or a short read.
        let mut wrong = lengths.clone();
        wrong[0] += 1;
        assert!(p.fast_segments(wrong).any(|s| s.is_err()));
        let mut fewer = lengths.clone();
        fewer.pop();
        assert!(p.fast_segments(fewer).any(|s| s.is_err()));
    }
}

#[test]
fn packets_survive_garbage() {
    let mut rng = StdRng::seed_from_u64(3);
    let cases = 100_000;
    for case in 0..cases {
        let mut stream = Vec::new();
        let mut expected = Vec::new();
        for _ in 0..rng.random_range(0..4) {
            stream.extend((0..rng.random_range(0..24)).map(|_| nasty_byte(&mut rng)));
            if rng.random_bool(0.2) {
                // A fake header with a random length inside the garbage.
                stream.extend_from_slice(&[
                    0xFF,
                    0xFF,
                    0xFD,
                    0x00,
                    rng.random(),
                    rng.random(),
                    rng.random_range(0..2),
                ]);
            }
            let (bytes, e) = random_packet(&mut rng, 24);
            stream.extend(bytes);
            expected.push(e);
        }
        stream.extend((0..rng.random_range(0..16)).map(|_| nasty_byte(&mut rng)));
        let (found, _) = decode_all::<256>(&mut rng, &stream);
        assert!(
            is_subsequence(&expected, &found),
            "case {case}: packets lost in garbage\nstream {stream:02X?}\nexpected {expected:?}\nfound {found:?}"
        );
    }
}

#[test]
fn mutated_streams_never_panic_and_spare_intact_packets() {
    let mut rng = StdRng::seed_from_u64(4);
    let cases = 100_000;
    let mut false_positives = 0;
    for case in 0..cases {
        let mut stream = Vec::new();
        let mut intact = Vec::new();
        let mut mutated = Vec::new();
        for _ in 0..rng.random_range(1..5) {
            let (mut bytes, e) = random_packet(&mut rng, 24);
            if rng.random_bool(0.5) {
                mutated.push(e);
                let i = rng.random_range(0..bytes.len());
                match rng.random_range(0..4) {
                    0 => bytes[i] ^= 1 << rng.random_range(0..8),
                    1 => bytes[i] = bytes[i].wrapping_add(rng.random_range(1..=255)),
                    2 => {
                        bytes.remove(i);
                    }
                    _ => bytes.truncate(i),
                }
            } else {
                intact.push(e);
            }
            stream.extend(bytes);
        }
        let (found, _) = decode_all::<128>(&mut rng, &stream);
        // A packet shortened by a byte can borrow the first byte of the next one and pass its
        // CRC (when that byte equals the one it lost): the stream is then truly ambiguous and
        // the next packet is lost with it. Only a packet decoded from a mutation may cost an
        // intact one; a decoded packet that matches no original is a CRC false positive.
        let extra = found.iter().filter(|f| !intact.contains(f)).count();
        false_positives += found
            .iter()
            .filter(|f| !intact.contains(f) && !mutated.contains(f))
            .count();
        let lost = intact.iter().filter(|e| !found.contains(e)).count();
        assert!(
            lost <= extra,
            "case {case}: an intact packet was lost\nstream {stream:02X?}\nintact {intact:?}\nfound {found:?}"
        );
    }
    assert!(
        false_positives < cases / 1000,
        "{false_positives} corrupt packets passed as valid"
    );
}

#[test]
fn random_bytes_never_panic() {
    let mut rng = StdRng::seed_from_u64(5);
    for _ in 0..20_000 {
        let stream: Vec<u8> = (0..rng.random_range(0..300)).map(|_| nasty_byte(&mut rng)).collect();
        decode_all::<64>(&mut rng, &stream);
        let mut scratch = [0u8; 300];
        let _ = dynamixel::Packet::parse(&stream, &mut scratch);
    }
}

#[test]
fn impossible_lengths_are_typed_errors() {
    // Length 2: below instruction + CRC.
    let mut d: Decoder<64> = Decoder::new();
    d.push(&[0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x02, 0x00, 0x01, 0x00]);
    assert_eq!(d.decode(), Some(Err(DecodeError::BadLength { length: 2 })));
    // Length beyond the buffer: rejected at once instead of waiting for bytes that never fit.
    let mut d: Decoder<64> = Decoder::new();
    d.push(&[0xFF, 0xFF, 0xFD, 0x00, 0x01, 0xFF, 0x00]);
    assert_eq!(d.decode(), Some(Err(DecodeError::BadLength { length: 255 })));
    // A status packet without its error byte.
    let mut buf = [0u8; 16];
    let mut w = PacketWriter::raw_instruction(&mut buf, 1, 0x55);
    w.put(&[]);
    let bytes = w.finish().unwrap().to_vec();
    let mut d: Decoder<64> = Decoder::new();
    d.push(&bytes);
    assert!(matches!(d.decode(), Some(Err(DecodeError::BadLength { length: 3 }))));
}

#[test]
fn crc_error_then_resync() {
    let mut b = [0u8; 32];
    let good = dynamixel::encode::ping_status(&mut b, 3, StatusError::NONE, 1040, 45)
        .unwrap()
        .to_vec();
    let mut bad = good.clone();
    bad[9] ^= 0x10;
    let mut d: Decoder = Decoder::new();
    d.push(&bad);
    d.push(&good);
    assert!(matches!(d.decode(), Some(Err(DecodeError::Crc { id: 3, .. }))));
    assert_eq!(d.decode().unwrap().unwrap().ping_reply().unwrap(), (1040, 45));
}
