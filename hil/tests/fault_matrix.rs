//! Every fault `hil` can inject, against the `dynamixel` client: each gives the documented
//! typed error or recovers, and none makes a transaction outlive its deadline.

use std::time::{Duration, Instant};

use calib::Calibration;
use dynamixel::bus::{Bus, BusConfig, BusError, IdSet};
use dynamixel::table;
use dynamixel::{DecodeError, HardwareErrorStatus};
use hil::{FaultSpec, InProcess, Injector, VirtualBus};

const IDS: [u8; 10] = [10, 11, 12, 20, 21, 22, 30, 31, 32, 50];
const SLACK: Duration = Duration::from_millis(150);

fn claw(spec: &str, seed: u64) -> Bus<InProcess> {
    let faults = Injector::new(FaultSpec::parse(spec).unwrap(), seed);
    let bus = VirtualBus::dclaw(&Calibration::dclaw_default(), 1_000_000, faults);
    let config = BusConfig {
        margin: Duration::from_millis(10),
        ..BusConfig::default()
    };
    Bus::with_config(InProcess::new(bus), config)
}

fn window(bus: &Bus<InProcess>, n: usize, bytes: usize) -> Duration {
    bus.timing().response_window(7 + 1 + 4 + n + 2, n, n * bytes)
}

/// Sync read of Present Position from all ten; returns who answered, the result and how long it took.
fn sync_read(bus: &mut Bus<InProcess>) -> (IdSet, Result<(), BusError>, Duration) {
    let mut got = IdSet::new();
    let t = Instant::now();
    let r = bus.sync_read(132, 4, &IDS, |id, _, _| {
        got.insert(id);
    });
    (got, r, t.elapsed())
}

fn assert_within_deadline(bus: &Bus<InProcess>, took: Duration) {
    let w = window(bus, IDS.len(), 15);
    assert!(took < w + SLACK, "took {took:?}, deadline {w:?}");
}

#[test]
fn dropped_reply_names_the_servo() {
    let mut bus = claw("drop=1/31", 0);
    let (got, r, took) = sync_read(&mut bus);
    assert!(matches!(r, Err(BusError::NoReply { missing, garbled: None, .. }) if missing == IdSet::of(&[31])));
    assert_eq!(got.len(), 9);
    assert_within_deadline(&bus, took);
}

#[test]
fn corrupted_crc_is_reported_as_garbled() {
    let mut bus = claw("crc=1/31", 0);
    let (got, r, took) = sync_read(&mut bus);
    match r {
        Err(BusError::NoReply {
            missing,
            garbled: Some(DecodeError::Crc { id: 31, .. }),
            ..
        }) => {
            assert_eq!(missing, IdSet::of(&[31]))
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(got.len(), 9);
    assert_within_deadline(&bus, took);
    // A unicast read of the same servo: same typed error.
    let mut out = [0u8; 4];
    assert!(matches!(
        bus.read(31, 132, &mut out),
        Err(BusError::NoReply { garbled: Some(_), .. })
    ));
}

#[test]
fn truncated_reply_times_out_without_hanging() {
    let mut bus = claw("truncate=1/31", 3);
    let (got, r, took) = sync_read(&mut bus);
    assert!(
        matches!(r, Err(BusError::NoReply { missing, .. }) if missing == IdSet::of(&[31])),
        "{r:?}"
    );
    assert_eq!(got.len(), 9, "later replies are still found after the cut one");
    assert_within_deadline(&bus, took);
}

#[test]
fn noise_is_skipped() {
    let mut bus = claw("noise=1", 5);
    for _ in 0..20 {
        let (got, r, _) = sync_read(&mut bus);
        r.unwrap();
        assert_eq!(got.len(), 10);
    }
    assert_eq!(bus.ping(50).unwrap().model, 1040);
}

#[test]
fn delayed_replies_fail_or_succeed_but_never_hang() {
    // Servo 50 answers last; a late reply from an earlier servo would also hold back the ones
    // after it, which wait for it on the bus.
    let mut bus = claw("delay=30@0.5/50", 9);
    let (mut ok, mut late) = (0, 0);
    for _ in 0..20 {
        let (_, r, took) = sync_read(&mut bus);
        match r {
            Ok(()) => ok += 1,
            Err(BusError::NoReply { missing, .. }) if missing == IdSet::of(&[50]) => late += 1,
            Err(e) => panic!("{e}"),
        }
        assert_within_deadline(&bus, took);
        // Let a late reply land before the next request, which then discards it.
        std::thread::sleep(Duration::from_millis(35));
    }
    assert!(ok > 0 && late > 0, "ok {ok}, late {late}");
}

#[test]
fn unplugged_servo_goes_silent_at_its_time() {
    let mut bus = claw("unplug=31@1s", 0);
    bus.transport_mut().advance(Duration::from_millis(500)).unwrap();
    sync_read(&mut bus).1.unwrap();
    bus.transport_mut().advance(Duration::from_millis(500)).unwrap();
    let (got, r, took) = sync_read(&mut bus);
    assert!(matches!(r, Err(BusError::NoReply { missing, .. }) if missing == IdSet::of(&[31])));
    assert_eq!(got.len(), 9);
    assert_within_deadline(&bus, took);
    let e = bus.ping(31).unwrap_err();
    assert_eq!(e.to_string().split(" within").next(), Some("servo 31 did not answer"));
    // A fast sync read through the silent servo breaks its shared packet: a typed error too.
    let t = Instant::now();
    let r = bus.fast_sync_read(132, 4, &IDS, |_, _, _| {});
    assert!(matches!(r, Err(BusError::NoReply { .. })), "{r:?}");
    assert!(t.elapsed() < window(&bus, 10, 8) + SLACK);
}

#[test]
fn injected_hardware_error_raises_the_alert_and_drops_torque() {
    let mut bus = claw("hw=12:overheat@0.5s", 0);
    bus.write_register(12, &table::TORQUE_ENABLE, 1).unwrap();
    bus.transport_mut().advance(Duration::from_millis(400)).unwrap();
    let (_, s) = bus.read_register(12, &table::PRESENT_POSITION).unwrap();
    assert!(!s.alert());
    bus.transport_mut().advance(Duration::from_millis(200)).unwrap();
    let (_, s) = bus.read_register(12, &table::PRESENT_POSITION).unwrap();
    assert!(s.alert(), "the alert bit is set on every reply");
    let (hw, _) = bus.read_register(12, &table::HARDWARE_ERROR_STATUS).unwrap();
    assert!(HardwareErrorStatus(hw as u8).contains(HardwareErrorStatus::OVERHEATING));
    assert_eq!(
        bus.read_register(12, &table::TORQUE_ENABLE).unwrap().0,
        0,
        "shutdown turned torque off"
    );
    // Sync reads deliver the alert per servo.
    let mut alerts = IdSet::new();
    bus.sync_read(132, 4, &IDS, |id, s, _| {
        if s.alert() {
            alerts.insert(id);
        }
    })
    .unwrap();
    assert_eq!(alerts, IdSet::of(&[12]));
    // The fault persists across a reboot, as a damaged servo's would.
    bus.reboot(12).unwrap();
    assert!(bus.ping(12).unwrap().status.alert());
}

#[test]
fn temperature_rises_under_load_until_the_servo_protects_itself() {
    let mut bus = claw("heat=11:100", 0);
    let calib = Calibration::dclaw_default();
    let j = calib.by_id(11).unwrap();
    // Drive the middle joint far past its stop: the motor stalls at its current limit.
    bus.write_register(11, &table::TORQUE_ENABLE, 1).unwrap();
    bus.write_register(11, &table::GOAL_POSITION, j.to_ticks(2.5).unwrap().0)
        .unwrap();
    let mut last = 0;
    let mut alert = false;
    for _ in 0..100 {
        bus.transport_mut().advance(Duration::from_millis(100)).unwrap();
        let (t, s) = bus.read_register(11, &table::PRESENT_TEMPERATURE).unwrap();
        if s.alert() {
            alert = true;
            break;
        }
        assert!(t >= last, "temperature only rises while stalled ({last} -> {t})");
        last = t;
    }
    assert!(alert, "no protection by {last} °C");
    let (hw, _) = bus.read_register(11, &table::HARDWARE_ERROR_STATUS).unwrap();
    assert!(
        HardwareErrorStatus(hw as u8).contains(HardwareErrorStatus::OVERHEATING),
        "{hw:#x}"
    );
    assert_eq!(bus.read_register(11, &table::TORQUE_ENABLE).unwrap().0, 0);
    // With torque off it cools again.
    let hot = bus.read_register(11, &table::PRESENT_TEMPERATURE).unwrap().0;
    bus.transport_mut().advance(Duration::from_secs(20)).unwrap();
    assert!(bus.read_register(11, &table::PRESENT_TEMPERATURE).unwrap().0 < hot);
    // An unloaded neighbour stays cool.
    assert!(bus.read_register(10, &table::PRESENT_TEMPERATURE).unwrap().0 <= 31);
}

#[test]
fn bus_disconnect_silences_everyone() {
    let mut bus = claw("disconnect@1", 0);
    bus.transport_mut().advance(Duration::from_secs(1)).unwrap();
    let (got, r, took) = sync_read(&mut bus);
    assert!(got.is_empty());
    assert!(matches!(r, Err(BusError::NoReply { missing, .. }) if missing == IdSet::of(&IDS)));
    assert_within_deadline(&bus, took);
}

#[test]
fn adapter_hangup_is_an_io_error_at_once() {
    let mut bus = claw("hangup@1", 0);
    sync_read(&mut bus).1.unwrap();
    bus.transport_mut().advance(Duration::from_secs(1)).unwrap();
    let t = Instant::now();
    assert!(matches!(sync_read(&mut bus).1, Err(BusError::Io(_))));
    assert!(t.elapsed() < SLACK);
}
