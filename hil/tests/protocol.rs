//! Protocol semantics of the virtual bus, request by request: who answers, with what error,
//! and when.

use std::time::Duration;

use dynamixel::bus::{Bus, BusConfig, BusError};
use dynamixel::table::{self, Model};
use dynamixel::timing::{return_delay, status_len, wire_time};
use dynamixel::{encode, Decoder, ErrorNumber, PacketWriter, StatusError, BROADCAST_ID};
use hil::vbus::Reply;
use hil::{InProcess, Injector, VirtualBus};

fn vbus(ids: &[u8]) -> VirtualBus {
    VirtualBus::servos(ids, Model::Xh430V350, 1_000_000, Injector::none())
}

/// Feeds raw request bytes to the bus the way a server does.
fn request(bus: &mut VirtualBus, bytes: &[u8]) -> Vec<Reply> {
    let mut d: Decoder = Decoder::new();
    d.push(bytes);
    match d.decode().expect("one packet") {
        Err(e @ dynamixel::DecodeError::BadLength { .. }) => panic!("{e}"),
        found => bus.answer(found),
    }
}

fn status_of(reply: &Reply) -> (u8, StatusError, Vec<u8>) {
    let mut d: Decoder = Decoder::new();
    d.push(&reply.bytes);
    let p = d.decode().unwrap().unwrap();
    (p.id(), p.status().unwrap(), p.params().to_vec())
}

#[test]
fn replies_are_due_after_wire_time_and_return_delay() {
    let mut bus = vbus(&[1, 2]);
    let mut b = [0u8; 64];
    let req = encode::read(&mut b, 1, 132, 4).unwrap().to_vec();
    let r = request(&mut bus, &req);
    let expect = wire_time(req.len(), 1_000_000) + return_delay(250) + wire_time(status_len(4), 1_000_000);
    assert_eq!(r.len(), 1);
    assert_eq!(r[0].after, expect);
    // Return Delay Time 0.
    let w = encode::write(&mut b, 1, 9, &[0]).unwrap().to_vec();
    request(&mut bus, &w);
    let r = request(&mut bus, &req);
    assert_eq!(
        r[0].after,
        wire_time(req.len(), 1_000_000) + wire_time(status_len(4), 1_000_000)
    );
    // Sync read: replies follow one another, each with its servo's delay.
    let sr = encode::sync_read(&mut b, 132, 4, &[1, 2]).unwrap().to_vec();
    let r = request(&mut bus, &sr);
    assert_eq!(r.len(), 2);
    let first = wire_time(sr.len(), 1_000_000) + wire_time(status_len(4), 1_000_000);
    assert_eq!(r[0].after, first);
    assert_eq!(
        r[1].after,
        first + return_delay(250) + wire_time(status_len(4), 1_000_000)
    );
    assert_eq!((status_of(&r[0]).0, status_of(&r[1]).0), (1, 2));
}

#[test]
fn status_return_level_decides_who_answers() {
    let mut bus = vbus(&[1]);
    let mut b = [0u8; 64];
    let ping = encode::ping(&mut b, 1).unwrap().to_vec();
    let read = encode::read(&mut b, 1, 132, 4).unwrap().to_vec();
    let write = encode::write(&mut b, 1, 65, &[1]).unwrap().to_vec();
    assert_eq!(request(&mut bus, &write).len(), 1);
    request(&mut bus, encode::write(&mut b, 1, 68, &[1]).unwrap());
    assert_eq!(request(&mut bus, &write).len(), 0, "level 1: no reply to a write");
    assert_eq!(request(&mut bus, &read).len(), 1, "level 1: reads answer");
    request(&mut bus, encode::write(&mut b, 1, 68, &[0]).unwrap());
    assert_eq!(request(&mut bus, &read).len(), 0, "level 0: reads are silent");
    assert_eq!(request(&mut bus, &ping).len(), 1, "ping always answers");
    // The client knows: configured for level 1, a write does not wait for a reply.
    let mut client = Bus::with_config(InProcess::new(vbus(&[1])), BusConfig::default());
    // The write that lowers the level is already answered at the new level: not at all.
    let r = client.write_register(1, &table::STATUS_RETURN_LEVEL, 1);
    assert!(matches!(r, Err(BusError::NoReply { .. })), "{r:?}");
    client.set_config(BusConfig {
        status_return_level: 1,
        ..client.config()
    });
    client.write_register(1, &table::LED, 1).unwrap();
    assert_eq!(client.read_register(1, &table::LED).unwrap().0, 1);
}

#[test]
fn broadcast_semantics() {
    let mut bus = vbus(&[1, 2, 3]);
    let mut b = [0u8; 64];
    // A broadcast write reaches everyone and nobody answers.
    assert!(request(&mut bus, encode::write(&mut b, BROADCAST_ID, 65, &[1]).unwrap()).is_empty());
    assert!([1, 2, 3].iter().all(|&id| bus.servo(id).unwrap().get(&table::LED) == 1));
    // Broadcast Reg Write, then broadcast Action.
    request(&mut bus, encode::reg_write(&mut b, BROADCAST_ID, 65, &[0]).unwrap());
    assert_eq!(bus.servo(2).unwrap().get(&table::LED), 1);
    assert!(request(&mut bus, encode::action(&mut b, BROADCAST_ID).unwrap()).is_empty());
    assert!([1, 2, 3].iter().all(|&id| bus.servo(id).unwrap().get(&table::LED) == 0));
    // A broadcast ping: everyone, in ID order.
    let r = request(&mut bus, encode::ping(&mut b, BROADCAST_ID).unwrap());
    assert_eq!(r.iter().map(|r| status_of(r).0).collect::<Vec<_>>(), vec![1, 2, 3]);
    assert!(r.windows(2).all(|w| w[0].after < w[1].after));
    // A broadcast factory reset of everything is ignored (it would give every servo ID 1).
    request(&mut bus, encode::write(&mut b, 2, 9, &[7]).unwrap());
    request(
        &mut bus,
        encode::factory_reset(&mut b, BROADCAST_ID, dynamixel::FactoryResetMode::All).unwrap(),
    );
    assert_eq!(bus.ids(), vec![1, 2, 3]);
    assert_eq!(bus.servo(2).unwrap().get(&table::RETURN_DELAY_TIME), 7);
    // Broadcast reads make no sense and get no reply.
    assert!(request(&mut bus, encode::read(&mut b, BROADCAST_ID, 132, 4).unwrap()).is_empty());
}

#[test]
fn bad_requests_get_the_right_error_numbers() {
    let mut bus = vbus(&[1]);
    let mut b = [0u8; 64];
    let err = |r: &[Reply]| status_of(&r[0]).1.error();
    // An instruction the protocol does not define.
    let r = request(
        &mut bus,
        PacketWriter::raw_instruction(&mut b, 1, 0x77).finish().unwrap(),
    );
    assert_eq!(err(&r), Some(ErrorNumber::Instruction));
    // A request damaged on the wire: CRC error.
    let mut bad = encode::ping(&mut b, 1).unwrap().to_vec();
    let n = bad.len();
    bad[n - 1] ^= 1;
    assert_eq!(err(&request(&mut bus, &bad)), Some(ErrorNumber::Crc));
    // A Read without its length field.
    let mut w = PacketWriter::instruction(&mut b, 1, dynamixel::Instruction::Read);
    w.put_u16(132);
    let short = w.finish().unwrap().to_vec();
    assert_eq!(err(&request(&mut bus, &short)), Some(ErrorNumber::DataLength));
    // Action with nothing registered.
    assert_eq!(
        err(&request(&mut bus, encode::action(&mut b, 1).unwrap())),
        Some(ErrorNumber::Instruction)
    );
    // Clear errors is not an X430 feature; a bad key is a range error.
    let r = request(&mut bus, encode::clear(&mut b, 1, dynamixel::ClearOp::Errors).unwrap());
    assert_eq!(err(&r), Some(ErrorNumber::Instruction));
    let r = request(
        &mut bus,
        encode::clear(&mut b, 1, dynamixel::ClearOp::MultiTurn).unwrap(),
    );
    assert_eq!(err(&r), None);
    // Goal beyond the position limits in position mode.
    let r = request(&mut bus, encode::write(&mut b, 1, 116, &5000i32.to_le_bytes()).unwrap());
    assert_eq!(err(&r), Some(ErrorNumber::DataLimit));
    // A servo that is not there says nothing.
    assert!(request(&mut bus, encode::ping(&mut b, 9).unwrap()).is_empty());
}

#[test]
fn reboot_and_backup_over_the_bus() {
    let mut client = Bus::new(InProcess::new(vbus(&[4])));
    client.write_register(4, &table::RETURN_DELAY_TIME, 10).unwrap();
    client.control_table_backup(4, dynamixel::BackupOp::Store).unwrap();
    client.write_register(4, &table::RETURN_DELAY_TIME, 200).unwrap();
    client.control_table_backup(4, dynamixel::BackupOp::Restore).unwrap();
    assert_eq!(client.read_register(4, &table::RETURN_DELAY_TIME).unwrap().0, 10);
    client.set_config(BusConfig {
        return_delay: Duration::from_micros(20),
        ..client.config()
    });
    client.write_register(4, &table::TORQUE_ENABLE, 1).unwrap();
    // EEPROM is locked with torque on; restore needs torque off.
    let e = client
        .control_table_backup(4, dynamixel::BackupOp::Restore)
        .unwrap_err();
    assert!(matches!(e, BusError::Status { id: 4, error } if error.error() == Some(ErrorNumber::Access)));
    client.reboot(4).unwrap();
    assert_eq!(
        client.read_register(4, &table::TORQUE_ENABLE).unwrap().0,
        0,
        "reboot turns torque off"
    );
    assert_eq!(
        client.read_register(4, &table::RETURN_DELAY_TIME).unwrap().0,
        10,
        "EEPROM survives a reboot"
    );
}

/// The e-manual's Bus Watchdog: with torque on, a servo that hears no instruction meant for it
/// for longer than the set time stops, reads −1 and refuses goals until 0 is written.
#[test]
fn the_bus_watchdog_trips_on_silence_and_clears_on_zero() {
    let mut bus = vbus(&[1, 2]);
    let mut b = [0u8; 64];
    let ms = Duration::from_millis;
    let error_of = |bus: &mut VirtualBus, req: &[u8]| status_of(&request(bus, req)[0]).1.error();
    for id in [1, 2] {
        request(&mut bus, encode::write(&mut b, id, 98, &[5]).unwrap()); // 5 × 20 ms
        request(&mut bus, encode::write(&mut b, id, 64, &[1]).unwrap());
    }
    request(&mut bus, encode::write(&mut b, 2, 64, &[0]).unwrap());
    let read_wd = encode::read(&mut b, 1, 98, 1).unwrap().to_vec();
    // Fed every 60 ms, servo 1 holds; a sync read that lists it feeds it too.
    for _ in 0..5 {
        bus.advance(ms(60)).unwrap();
        let sr = encode::sync_read(&mut b, 132, 4, &[1, 2]).unwrap().to_vec();
        request(&mut bus, &sr);
    }
    assert_eq!(status_of(&request(&mut bus, &read_wd)[0]).2, vec![5]);
    // Talking only to servo 2 for 150 ms starves servo 1 (torque on), not servo 2 (torque off).
    for _ in 0..5 {
        bus.advance(ms(30)).unwrap();
        request(&mut bus, encode::ping(&mut b, 2).unwrap());
    }
    assert_eq!(status_of(&request(&mut bus, &read_wd)[0]).2, vec![0xFF], "reads −1");
    let read2 = encode::read(&mut b, 2, 98, 1).unwrap().to_vec();
    assert_eq!(
        status_of(&request(&mut bus, &read2)[0]).2,
        vec![5],
        "torque off: not watched"
    );
    let goal = encode::write(&mut b, 1, 116, &2100i32.to_le_bytes()).unwrap().to_vec();
    assert_eq!(
        error_of(&mut bus, &goal),
        Some(ErrorNumber::Access),
        "goals are read-only"
    );
    // Other registers still take writes; writing 0 clears the error and goals work again.
    assert_eq!(
        error_of(&mut bus, encode::write(&mut b, 1, 84, &[0x20, 0x03]).unwrap()),
        None
    );
    assert_eq!(error_of(&mut bus, encode::write(&mut b, 1, 98, &[0]).unwrap()), None);
    assert_eq!(error_of(&mut bus, &goal), None);
    // Switched off (0), silence does nothing.
    bus.advance(ms(500)).unwrap();
    assert_eq!(status_of(&request(&mut bus, &read_wd)[0]).2, vec![0]);
}

/// A damaged request that arrives in one read with another packet is answered on its own
/// length's timing, not the whole chunk's.
#[test]
fn a_corrupt_request_is_timed_by_its_own_length() {
    let mut bus = vbus(&[1, 2]);
    let mut b = [0u8; 64];
    let ping = encode::ping(&mut b, 2).unwrap().to_vec();
    let mut read = encode::read(&mut b, 1, 132, 4).unwrap().to_vec();
    let n = read.len();
    read[n - 1] ^= 0x55;
    let chunk = [ping.clone(), read.clone()].concat();
    let mut d: Decoder = Decoder::new();
    d.push(&chunk);
    assert_eq!(bus.answer(d.decode().unwrap()).len(), 1, "the ping");
    let r = bus.answer(d.decode().unwrap());
    assert_eq!(status_of(&r[0]).1.error(), Some(ErrorNumber::Crc));
    let expect = wire_time(read.len(), 1_000_000) + return_delay(250) + wire_time(status_len(0), 1_000_000);
    assert_eq!(r[0].after, expect);
}

/// A servo cut off the bus hears nothing, however often the host writes to it: its watchdog
/// trips and it holds where it is, which is the watchdog's purpose.
#[test]
fn an_unplugged_servo_trips_its_watchdog() {
    let spec = hil::FaultSpec::parse("unplug=2@100ms").unwrap();
    let mut bus = VirtualBus::servos(&[1, 2], Model::Xh430V350, 1_000_000, Injector::new(spec, 1));
    let mut b = [0u8; 64];
    for id in [1, 2] {
        request(&mut bus, encode::write(&mut b, id, 98, &[5]).unwrap());
        request(&mut bus, encode::write(&mut b, id, 64, &[1]).unwrap());
    }
    for _ in 0..10 {
        bus.advance(Duration::from_millis(40)).unwrap();
        request(&mut bus, encode::sync_read(&mut b, 132, 4, &[1, 2]).unwrap());
    }
    assert_eq!(bus.servo(1).unwrap().get(&table::BUS_WATCHDOG), 5, "servo 1 is fed");
    assert!(
        bus.servo(2).unwrap().watchdog_tripped(),
        "servo 2 has been silent for 300 ms"
    );
}

/// Sync and bulk writes reach every servo they list, block by block, and a packet cut short
/// applies its complete blocks only.
#[test]
fn sync_and_bulk_writes_reach_the_servos_they_list() {
    let mut bus = vbus(&[1, 2, 3]);
    let mut b = [0u8; 128];
    let led = |bus: &VirtualBus, id: u8| bus.servo(id).unwrap().get(&table::LED);
    let entries = [(1u8, &[1u8][..]), (3, &[1])];
    let sw = encode::sync_write(&mut b, 65, 1, entries).unwrap().to_vec();
    assert!(request(&mut bus, &sw).is_empty(), "no replies");
    assert_eq!((led(&bus, 1), led(&bus, 2), led(&bus, 3)), (1, 0, 1));
    // Bulk: LED of 2, Profile Velocity of 3 (4 bytes at 112).
    let bw = encode::bulk_write(&mut b, [(2u8, 65u16, &[1u8][..]), (3, 112, &100i32.to_le_bytes()[..])])
        .unwrap()
        .to_vec();
    assert!(request(&mut bus, &bw).is_empty());
    assert_eq!(led(&bus, 2), 1);
    assert_eq!(bus.servo(3).unwrap().get(&table::PROFILE_VELOCITY), 100);
    // A bulk write whose second block is cut short: the first applies, the second does not.
    let mut w = PacketWriter::instruction(&mut b, BROADCAST_ID, dynamixel::Instruction::BulkWrite);
    w.put(&[1, 65, 0, 1, 0, 0]).put(&[2, 112, 0, 4, 0, 7, 0]);
    let cut = w.finish().unwrap().to_vec();
    request(&mut bus, &cut);
    assert_eq!(led(&bus, 1), 0, "the complete first block");
    assert_eq!(
        bus.servo(2).unwrap().get(&table::PROFILE_VELOCITY),
        0,
        "the truncated block"
    );
}
