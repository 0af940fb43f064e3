//! Packet vectors for every instruction, laid out by hand from the Protocol 2.0 specification
//! (header, ID, length = parameters + 3, instruction, parameters, CRC low/high). The CRCs of
//! the ping, read, write, sync read, sync write, bulk read and status examples are the ones the
//! e-manual prints; ROBOTIS's Python SDK emits the same bytes for the same calls.

use dynamixel::encode::{self, BulkReadEntry};
use dynamixel::{BackupOp, ClearOp, Decoder, FactoryResetMode, Instruction, PacketKind, StatusError};

fn hex(s: &str) -> Vec<u8> {
    s.split_whitespace()
        .map(|b| u8::from_str_radix(b, 16).unwrap())
        .collect()
}

fn check(encoded: Result<&[u8], dynamixel::EncodeError>, expected: &str) {
    assert_eq!(encoded.unwrap(), &hex(expected)[..], "expected {expected}");
    // Every vector also decodes to what was encoded.
    let bytes = hex(expected);
    let mut d: Decoder = Decoder::new();
    d.push(&bytes);
    let p = d.decode().expect("complete").expect("valid");
    assert_eq!(p.id(), bytes[4]);
    assert!(d.decode().is_none());
}

#[test]
fn ping() {
    let mut b = [0u8; 32];
    check(encode::ping(&mut b, 1), "FF FF FD 00 01 03 00 01 19 4E");
    check(encode::ping(&mut b, 0xFE), "FF FF FD 00 FE 03 00 01 31 42");
}

#[test]
fn read_write_reg_write_action() {
    let mut b = [0u8; 32];
    // Read 4 bytes of Present Position (132 = 0x84).
    check(
        encode::read(&mut b, 1, 132, 4),
        "FF FF FD 00 01 07 00 02 84 00 04 00 1D 15",
    );
    // Write 512 to Goal Position (116 = 0x74).
    check(
        encode::write(&mut b, 1, 116, &512u32.to_le_bytes()),
        "FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89",
    );
    // Reg Write 200 to Goal Velocity (104 = 0x68).
    check(
        encode::reg_write(&mut b, 1, 104, &200u32.to_le_bytes()),
        "FF FF FD 00 01 09 00 04 68 00 C8 00 00 00 AE 8E",
    );
    check(encode::action(&mut b, 1), "FF FF FD 00 01 03 00 05 02 CE");
}

#[test]
fn maintenance_instructions() {
    let mut b = [0u8; 32];
    check(
        encode::factory_reset(&mut b, 1, FactoryResetMode::ExceptId),
        "FF FF FD 00 01 04 00 06 01 A1 E6",
    );
    check(encode::reboot(&mut b, 1), "FF FF FD 00 01 03 00 08 2F 4E");
    check(
        encode::clear(&mut b, 1, ClearOp::MultiTurn),
        "FF FF FD 00 01 08 00 10 01 44 58 4C 22 B1 DC",
    );
    // Backup: 0x01 then "CTRL"; length 8 = 5 params + 3.
    let bytes = encode::control_table_backup(&mut b, 1, BackupOp::Store)
        .unwrap()
        .to_vec();
    assert_eq!(&bytes[..13], &hex("FF FF FD 00 01 08 00 20 01 43 54 52 4C")[..]);
    let crc = dynamixel::crc::checksum(&bytes[..13]);
    assert_eq!(&bytes[13..], &crc.to_le_bytes());
}

#[test]
fn group_instructions() {
    let mut b = [0u8; 64];
    check(
        encode::sync_read(&mut b, 132, 4, &[1, 2]),
        "FF FF FD 00 FE 09 00 82 84 00 04 00 01 02 CE FA",
    );
    check(
        encode::fast_sync_read(&mut b, 132, 4, &[3, 7]),
        "FF FF FD 00 FE 09 00 8A 84 00 04 00 03 07 50 FE",
    );
    let d1 = 150u32.to_le_bytes();
    let d2 = 170u32.to_le_bytes();
    check(
        encode::sync_write(&mut b, 116, 4, [(1, &d1[..]), (2, &d2[..])]),
        "FF FF FD 00 FE 11 00 83 74 00 04 00 01 96 00 00 00 02 AA 00 00 00 82 87",
    );
    let entries = [
        BulkReadEntry {
            id: 1,
            address: 132,
            length: 4,
        },
        BulkReadEntry {
            id: 2,
            address: 124,
            length: 2,
        },
    ];
    check(
        encode::bulk_read(&mut b, &entries),
        "FF FF FD 00 FE 0D 00 92 01 84 00 04 00 02 7C 00 02 00 D7 AE",
    );
    // Fast bulk read: same parameters, instruction 0x9A.
    let fast = encode::fast_bulk_read(&mut b, &entries).unwrap().to_vec();
    assert_eq!(
        &fast[..18],
        &hex("FF FF FD 00 FE 0D 00 9A 01 84 00 04 00 02 7C 00 02 00")[..]
    );
    assert_eq!(&fast[18..], &dynamixel::crc::checksum(&fast[..18]).to_le_bytes());
    // Bulk write: LED (65... here 32 = 0x20, 1 byte) of ID 1 and 1 byte at 31 of ID 2.
    check(
        encode::bulk_write(&mut b, [(1, 0x20, &[0xFF][..]), (2, 0x1F, &[0xFD][..])]),
        "FF FF FD 00 FE 0F 00 93 01 20 00 01 00 FF 02 1F 00 01 00 FD 3D D4",
    );
}

#[test]
fn sync_write_rejects_wrong_lengths() {
    let mut b = [0u8; 64];
    let e = encode::sync_write(&mut b, 116, 4, [(1, &[1u8, 2][..])]).unwrap_err();
    assert_eq!(
        e,
        dynamixel::EncodeError::DataLength {
            id: 1,
            expected: 4,
            actual: 2
        }
    );
}

#[test]
fn stuffing_on_encode() {
    let mut b = [0u8; 32];
    // Data FF FF FD 00 FF FD: the header pattern inside gains an FD; the final FF FD does not
    // follow FF FF and stays. Length 12 = 2 address + 7 stuffed data + 3.
    check(
        encode::write(&mut b, 1, 0x10, &[0xFF, 0xFF, 0xFD, 0x00, 0xFF, 0xFD]),
        "FF FF FD 00 01 0C 00 03 10 00 FF FF FD FD 00 FF FD 4C 9E",
    );
    let e = encode::write(&mut [0u8; 16], 1, 0x10, &[0; 8]).unwrap_err();
    assert_eq!(e, dynamixel::EncodeError::BufferTooSmall { capacity: 16 });
}

#[test]
fn status_vectors_decode() {
    // Ping reply: model 1030 (XM430-W210), firmware 0x26.
    let mut d: Decoder = Decoder::new();
    d.push(&hex("FF FF FD 00 01 07 00 55 00 06 04 26 65 5D"));
    let p = d.decode().unwrap().unwrap();
    assert_eq!(p.kind(), PacketKind::Status(StatusError::NONE));
    assert_eq!(p.ping_reply().unwrap(), (1030, 0x26));
    // Read reply: Present Position 166.
    d.push(&hex("FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0"));
    let p = d.decode().unwrap().unwrap();
    assert_eq!(p.params(), &[0xA6, 0, 0, 0]);
    let mut b = [0u8; 32];
    check(
        encode::ping_status(&mut b, 1, StatusError::NONE, 1030, 0x26),
        "FF FF FD 00 01 07 00 55 00 06 04 26 65 5D",
    );
    check(
        encode::status(&mut b, 1, StatusError::NONE, &166u32.to_le_bytes()),
        "FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0",
    );
}

#[test]
fn instruction_packets_decode_for_the_servo_side() {
    let mut b = [0u8; 64];
    let mut d: Decoder = Decoder::new();
    for i in Instruction::ALL {
        let mut w = dynamixel::PacketWriter::instruction(&mut b, 7, i);
        w.put(&[1, 2, 3]);
        d.push(w.finish().unwrap());
        let p = d.decode().unwrap().unwrap();
        assert_eq!(p.instruction(), Some(i));
        assert_eq!(p.params(), &[1, 2, 3]);
    }
    let raw = dynamixel::PacketWriter::raw_instruction(&mut b, 7, 0x77)
        .finish()
        .unwrap();
    d.push(raw);
    let p = d.decode().unwrap().unwrap();
    assert_eq!(p.kind(), PacketKind::Instruction(0x77));
    assert_eq!(p.instruction(), None);
}
