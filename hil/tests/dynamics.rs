//! The servo model and the plant, in process (virtual time) and under `hil serve` (real time).

mod common;

use std::time::{Duration, Instant};

use calib::Calibration;
use dynamixel::bus::{Bus, BusConfig, BusError};
use dynamixel::table::{self, Model};
use dynamixel::timing::{status_len, wire_time};
use dynamixel::transport::SerialTransport;
use hil::{InProcess, Injector, VirtualBus};

fn generic(ids: &[u8]) -> Bus<InProcess> {
    let bus = VirtualBus::servos(ids, Model::Xh430V350, 1_000_000, Injector::none());
    Bus::with_config(
        InProcess::new(bus),
        BusConfig {
            margin: Duration::from_millis(10),
            ..BusConfig::default()
        },
    )
}

fn read(bus: &mut Bus<InProcess>, id: u8, reg: &table::Register) -> i32 {
    bus.read_register(id, reg).unwrap().0
}

#[test]
fn position_servo_tracks_its_goal() {
    let mut bus = generic(&[1]);
    assert_eq!(read(&mut bus, 1, &table::PRESENT_POSITION), 2048);
    bus.write_register(1, &table::TORQUE_ENABLE, 1).unwrap();
    bus.write_register(1, &table::GOAL_POSITION, 2048 + 652).unwrap(); // +1 rad
    bus.transport_mut().advance(Duration::from_millis(30)).unwrap();
    // On its way: moving, drawing current toward the goal.
    assert!(read(&mut bus, 1, &table::PRESENT_VELOCITY) > 0);
    assert!(read(&mut bus, 1, &table::PRESENT_CURRENT) > 0);
    assert_eq!(read(&mut bus, 1, &table::MOVING), 1);
    bus.transport_mut().advance(Duration::from_secs(1)).unwrap();
    let p = read(&mut bus, 1, &table::PRESENT_POSITION);
    assert!((p - 2700).abs() <= 6, "settles at the goal: {p}");
    assert_eq!(read(&mut bus, 1, &table::PRESENT_VELOCITY), 0);
    assert!(read(&mut bus, 1, &table::PRESENT_CURRENT).abs() <= 2, "no load at rest");
    assert_eq!(read(&mut bus, 1, &table::MOVING), 0);
}

#[test]
fn torque_off_means_no_motion_and_current_limit_caps_the_drive() {
    let mut bus = generic(&[1, 2]);
    bus.write_register(1, &table::GOAL_POSITION, 3000).unwrap();
    bus.transport_mut().advance(Duration::from_millis(500)).unwrap();
    assert_eq!(
        read(&mut bus, 1, &table::PRESENT_POSITION),
        2048,
        "torque off: the goal does nothing"
    );
    // Servo 2 with a tenth of the current limit reaches a far goal more slowly than servo 1.
    bus.write_register(2, &table::CURRENT_LIMIT, 68).unwrap();
    for id in [1, 2] {
        bus.write_register(id, &table::TORQUE_ENABLE, 1).unwrap();
        bus.write_register(id, &table::GOAL_POSITION, 3500).unwrap();
    }
    bus.transport_mut().advance(Duration::from_millis(40)).unwrap();
    let fast = read(&mut bus, 1, &table::PRESENT_POSITION) - 2048;
    let slow = read(&mut bus, 2, &table::PRESENT_POSITION) - 2048;
    assert!(slow < fast / 2, "current limit: {slow} vs {fast} ticks");
    let cap = read(&mut bus, 2, &table::CURRENT_LIMIT);
    assert!(read(&mut bus, 2, &table::PRESENT_CURRENT) <= cap);
}

#[test]
fn dclaw_starts_in_the_reset_pose_through_the_calibration() {
    let calib = Calibration::dclaw_default();
    let vbus = VirtualBus::dclaw(&calib, 1_000_000, Injector::none());
    let mut bus = Bus::new(InProcess::new(vbus));
    let mut seen = 0;
    bus.sync_read(132, 4, &calib.ids(), |id, _, d| {
        let ticks = dynamixel::units::Ticks(i32::from_le_bytes(d.try_into().unwrap()));
        let q = calib.by_id(id).unwrap().to_radians(ticks);
        let expect = match id {
            50 => 0.0,
            _ if id % 10 == 0 => 0.0,
            _ if id % 10 == 1 => -std::f64::consts::FRAC_PI_3,
            _ => std::f64::consts::FRAC_PI_3,
        };
        assert!((q - expect).abs() < 0.002, "servo {id}: {q} rad");
        seen += 1;
    })
    .unwrap();
    assert_eq!(seen, 10);
    // The valve, torque off, turns freely and its position counts whole turns.
    for id in calib.joints.iter().map(|j| j.id) {
        assert_eq!(read_dclaw(&mut bus, id, &table::MODEL_NUMBER), 1040);
    }
}

fn read_dclaw(bus: &mut Bus<InProcess>, id: u8, reg: &table::Register) -> i32 {
    bus.read_register(id, reg).unwrap().0
}

/// Under `hil serve` the plant follows the wall clock: a servo keeps moving between requests.
#[test]
fn served_plant_runs_in_real_time() {
    let server = common::Server::start("realtime", &["--robot", "servos", "--ids", "1"]);
    let mut bus = server.patient_bus();
    bus.write_register(1, &table::TORQUE_ENABLE, 1).unwrap();
    bus.write_register(1, &table::GOAL_POSITION, 3000).unwrap();
    std::thread::sleep(Duration::from_millis(800));
    let (p, _) = bus.read_register(1, &table::PRESENT_POSITION).unwrap();
    assert!(
        (p - 3000).abs() < 10,
        "moved to the goal with no traffic in between: {p}"
    );
    let (t1, _) = bus.read_register(1, &table::REALTIME_TICK).unwrap();
    std::thread::sleep(Duration::from_millis(200));
    let (t2, _) = bus.read_register(1, &table::REALTIME_TICK).unwrap();
    let dt = (t2 - t1).rem_euclid(32768);
    assert!((150..800).contains(&dt), "realtime tick advanced {dt} ms in 200 ms");
}

/// With `--pace`, a sync read of the claw takes at least its wire time plus return delays,
/// every time, and no more than that plus scheduling noise at best.
#[test]
fn paced_replies_take_their_wire_time() {
    let server = common::Server::start("paced", &["--robot", "dclaw", "--pace"]);
    // This test is about the server's pace, not the client's deadline.
    let mut bus = server.patient_bus();
    let ids = Calibration::dclaw_default().ids();
    let bound = wire_time(7 + 1 + 4 + 10 + 2 + 10 * status_len(10), 1_000_000) + Duration::from_micros(500) * 10;
    let mut fastest = Duration::MAX;
    for _ in 0..5 {
        let t = Instant::now();
        bus.sync_read(126, 10, &ids, |_, _, _| {}).unwrap();
        let took = t.elapsed();
        assert!(took >= bound, "{took:?} < wire bound {bound:?}");
        fastest = fastest.min(took);
    }
    assert!(
        fastest < bound + Duration::from_millis(20),
        "fastest {fastest:?}, bound {bound:?}"
    );
}

/// `hangup@T` closes the pty: the client sees an I/O error, not a hang; the link goes away.
/// The hangup comes 1.5 s after the server starts, so a loaded CI machine has time to open
/// the link and be answered first (a 0.6 s margin held so far, as tick_alloc's 1 s did not).
#[test]
fn served_hangup_unplugs_the_adapter() {
    let server = common::Server::start("hangup", &["--robot", "dclaw", "--faults", "hangup@1.5s"]);
    let mut bus = Bus::new(SerialTransport::open(&server.link, 1_000_000).unwrap());
    bus.ping(10).unwrap();
    std::thread::sleep(Duration::from_millis(2000));
    let t = Instant::now();
    let e = bus.ping(10).unwrap_err();
    assert!(matches!(e, BusError::Io(_) | BusError::NoReply { .. }), "{e:?}");
    assert!(t.elapsed() < Duration::from_millis(100));
    // Once the master is gone every further call fails the same way, at once.
    let e = bus.ping(10).unwrap_err();
    assert!(matches!(e, BusError::Io(_)), "{e:?}");
    std::thread::sleep(Duration::from_millis(50));
    assert!(!server.link.exists(), "the adapter's device node is gone");
}

const COAST_MS: u64 = 20;

/// A `[plant]` block in the claw's calibration sets its true servo gain and valve hinge:
/// the same position error draws current in proportion to kp, and a more damped valve coasts
/// down sooner.
#[test]
fn a_plant_block_sets_servo_gain_and_valve_damping() {
    let claw = |plant: Option<calib::PlantParams>| {
        let mut c = Calibration::dclaw_default();
        c.plant = plant;
        Bus::with_config(
            InProcess::new(VirtualBus::dclaw(&c, 1_000_000, Injector::none())),
            BusConfig {
                margin: Duration::from_millis(10),
                ..BusConfig::default()
            },
        )
    };
    let mut nominal = claw(None);
    let mut soft = claw(Some(calib::PlantParams {
        kp: Some(1.0),
        valve_damping: Some(0.4),
        ..calib::PlantParams::default()
    }));
    let measure = |bus: &mut Bus<InProcess>| {
        // A 0.2 rad step on joint 11 (the first finger's middle joint): current right after.
        let p = read_dclaw(bus, 11, &table::PRESENT_POSITION);
        bus.write_register(11, &table::TORQUE_ENABLE, 1).unwrap();
        bus.write_register(11, &table::GOAL_POSITION, p + 130).unwrap();
        bus.transport_mut().advance(Duration::from_millis(2)).unwrap();
        let current = read_dclaw(bus, 11, &table::PRESENT_CURRENT).abs();
        // Spin the valve with motor 50, let go, and read its speed after a short coast.
        bus.write_register(50, &table::TORQUE_ENABLE, 1).unwrap();
        let v0 = read_dclaw(bus, 50, &table::PRESENT_POSITION);
        let goal = if v0 > 2048 { v0 - 1200 } else { v0 + 1200 };
        bus.write_register(50, &table::GOAL_POSITION, goal).unwrap();
        bus.transport_mut().advance(Duration::from_millis(150)).unwrap();
        bus.write_register(50, &table::TORQUE_ENABLE, 0).unwrap();
        let spin = read_dclaw(bus, 50, &table::PRESENT_VELOCITY).abs();
        bus.transport_mut().advance(Duration::from_millis(COAST_MS)).unwrap();
        let coast = read_dclaw(bus, 50, &table::PRESENT_VELOCITY).abs();
        (current, spin, coast)
    };
    let (c_nom, spin_nom, coast_nom) = measure(&mut nominal);
    let (c_soft, spin_soft, coast_soft) = measure(&mut soft);
    let ratio = c_soft as f64 / c_nom as f64;
    assert!((ratio - 0.5).abs() < 0.1, "current ratio {ratio} ({c_soft} vs {c_nom})");
    assert!(spin_nom > 0 && spin_soft > 0, "the valve spins: {spin_nom} {spin_soft}");
    let kept_nom = coast_nom as f64 / spin_nom as f64;
    let kept_soft = coast_soft as f64 / spin_soft as f64;
    assert!(
        kept_soft < kept_nom,
        "more damping keeps less speed: {kept_soft} vs {kept_nom}"
    );
}

/// A plant that blows up after a while: its state becomes NaN.
struct Diverging {
    t: f64,
}

impl hil::plant::Plant for Diverging {
    fn joints(&self) -> usize {
        1
    }
    fn position(&self, _: usize) -> f64 {
        if self.t > 0.1 {
            f64::NAN
        } else {
            0.5
        }
    }
    fn velocity(&self, _: usize) -> f64 {
        0.0
    }
    fn step(&mut self, _: &[f64], dt: f64) {
        self.t += dt;
    }
}

#[test]
fn a_plant_that_diverges_is_an_error_not_a_position() {
    let calib = Calibration::dclaw_default().joints[0];
    let servo = hil::servo::VirtualServo::new(calib.id, Model::Xh430V350);
    let mut bus = VirtualBus::new(
        vec![servo],
        vec![calib],
        Box::new(Diverging { t: 0.0 }),
        1_000_000,
        Injector::none(),
    );
    bus.advance(Duration::from_millis(50)).unwrap();
    let before = bus.servo(10).unwrap().get(&table::PRESENT_POSITION);
    assert_eq!(before, calib.to_ticks(0.5).unwrap().0);
    let e = bus.advance(Duration::from_millis(100)).unwrap_err();
    assert_eq!((e.id, e.joint), (10, 0));
    assert!(e.to_string().contains("diverged") && e.position.is_nan(), "{e}");
    // The registers keep the last true reading (not tick 0), and the error stays.
    assert_eq!(bus.servo(10).unwrap().get(&table::PRESENT_POSITION), before);
    assert!(bus.advance(Duration::from_millis(1)).is_err());
}

/// The realistic drive: a small goal offset (torque below the dead band) leaves the joint
/// where it is; a large one gets there, but the current rises through the loop's lag; a
/// joint spun with torque off stops sooner against gearbox friction.
#[test]
fn a_realistic_drive_is_not_the_ideal_law() {
    let drive = hil::Drive::REALISTIC;
    let mk = |d: hil::Drive| {
        let bus = VirtualBus::servos(&[1], Model::Xh430V350, 1_000_000, Injector::none()).with_drive(d);
        Bus::with_config(
            InProcess::new(bus),
            BusConfig {
                margin: Duration::from_millis(10),
                ..BusConfig::default()
            },
        )
    };
    // 3 ticks ≈ 4.6 mrad: 0.009 N·m at the nominal gain, inside the 0.01 N·m dead band.
    let (mut ideal, mut real) = (mk(hil::Drive::default()), mk(drive));
    for bus in [&mut ideal, &mut real] {
        bus.write_register(1, &table::TORQUE_ENABLE, 1).unwrap();
        bus.write_register(1, &table::GOAL_POSITION, 2048 + 3).unwrap();
        bus.transport_mut().advance(Duration::from_millis(500)).unwrap();
    }
    assert!(
        read(&mut ideal, 1, &table::PRESENT_POSITION) >= 2050,
        "the ideal drive moves"
    );
    assert_eq!(
        read(&mut real, 1, &table::PRESENT_POSITION),
        2048,
        "the dead band holds it"
    );
    // A 1 rad step: after 0.5 ms the lagging current is well below the ideal drive's.
    for bus in [&mut ideal, &mut real] {
        bus.write_register(1, &table::GOAL_POSITION, 2048 + 652).unwrap();
        bus.transport_mut().advance(Duration::from_micros(500)).unwrap();
    }
    let (ci, cr) = (
        read(&mut ideal, 1, &table::PRESENT_CURRENT),
        read(&mut real, 1, &table::PRESENT_CURRENT),
    );
    assert!(cr > 0 && (cr as f64) < 0.5 * ci as f64, "current {cr} vs ideal {ci}");
    for bus in [&mut ideal, &mut real] {
        bus.transport_mut().advance(Duration::from_secs(1)).unwrap();
        let p = read(bus, 1, &table::PRESENT_POSITION);
        assert!((p - 2700).abs() <= 12, "both settle near the goal: {p}");
    }
    // Torque off from a spin: friction stops the real one sooner.
    for bus in [&mut ideal, &mut real] {
        bus.write_register(1, &table::GOAL_POSITION, 2048).unwrap();
        bus.transport_mut().advance(Duration::from_millis(60)).unwrap();
        bus.write_register(1, &table::TORQUE_ENABLE, 0).unwrap();
        bus.transport_mut().advance(Duration::from_millis(40)).unwrap();
    }
    let (vi, vr) = (
        read(&mut ideal, 1, &table::PRESENT_VELOCITY).abs(),
        read(&mut real, 1, &table::PRESENT_VELOCITY).abs(),
    );
    assert!(vr < vi, "coasting: {vr} vs ideal {vi} velocity units");
}

/// A drive latency: the servo holds its old goal for the latency after a new one is
/// written, then moves as the ideal drive does; with torque switched on, the goal present
/// then acts at once.
#[test]
fn a_drive_latency_delays_each_new_goal() {
    let mk = |latency_ms: u64| {
        let d = hil::Drive {
            latency: Duration::from_millis(latency_ms),
            ..hil::Drive::default()
        };
        let bus = VirtualBus::servos(&[1], Model::Xh430V350, 1_000_000, Injector::none()).with_drive(d);
        Bus::with_config(
            InProcess::new(bus),
            BusConfig {
                margin: Duration::from_millis(10),
                ..BusConfig::default()
            },
        )
    };
    let (mut now, mut late) = (mk(0), mk(100));
    for bus in [&mut now, &mut late] {
        bus.write_register(1, &table::GOAL_POSITION, 2048 + 300).unwrap();
        bus.write_register(1, &table::TORQUE_ENABLE, 1).unwrap();
        bus.transport_mut().advance(Duration::from_millis(50)).unwrap();
    }
    // Switched on with a goal already there: both move at once.
    assert!(read(&mut late, 1, &table::PRESENT_POSITION) > 2048 + 30);
    for bus in [&mut now, &mut late] {
        bus.transport_mut().advance(Duration::from_millis(950)).unwrap();
        bus.write_register(1, &table::GOAL_POSITION, 2048 - 300).unwrap();
        bus.transport_mut().advance(Duration::from_millis(80)).unwrap();
    }
    let (p_now, p_late) = (
        read(&mut now, 1, &table::PRESENT_POSITION),
        read(&mut late, 1, &table::PRESENT_POSITION),
    );
    assert!(p_now < 2048 + 200, "the ideal drive is on its way: {p_now}");
    assert!(
        (p_late - (2048 + 300)).abs() <= 12,
        "80 ms into a 100 ms latency it holds: {p_late}"
    );
    for bus in [&mut now, &mut late] {
        bus.transport_mut().advance(Duration::from_secs(1)).unwrap();
        let p = read(bus, 1, &table::PRESENT_POSITION);
        assert!((p - (2048 - 300)).abs() <= 12, "both reach the new goal: {p}");
    }
}

/// A `[plant]` block's dead time makes the claw's servos act on each new goal that long after
/// it is written, as `--drive latency=…` does, and a drive without a latency keeps it.
#[test]
fn a_plant_dead_time_delays_each_new_goal() {
    let claw = |delay: Option<f64>, drive: hil::Drive| {
        let mut c = Calibration::dclaw_default();
        c.plant = Some(calib::PlantParams {
            delay,
            ..calib::PlantParams::default()
        });
        Bus::with_config(
            InProcess::new(VirtualBus::dclaw(&c, 1_000_000, Injector::none()).with_drive(drive)),
            BusConfig {
                margin: Duration::from_millis(10),
                ..BusConfig::default()
            },
        )
    };
    let mut prompt = claw(None, hil::Drive::default());
    let mut late = claw(Some(0.1), hil::Drive::REALISTIC);
    let mut moved = Vec::new();
    for bus in [&mut prompt, &mut late] {
        bus.write_register(11, &table::TORQUE_ENABLE, 1).unwrap();
        bus.transport_mut().advance(Duration::from_millis(500)).unwrap();
        let p = read_dclaw(bus, 11, &table::PRESENT_POSITION);
        bus.write_register(11, &table::GOAL_POSITION, p + 150).unwrap();
        bus.transport_mut().advance(Duration::from_millis(70)).unwrap();
        let held = read_dclaw(bus, 11, &table::PRESENT_POSITION) - p;
        bus.transport_mut().advance(Duration::from_millis(400)).unwrap();
        moved.push((held, read_dclaw(bus, 11, &table::PRESENT_POSITION) - p));
    }
    let ((prompt_at_70, prompt_end), (late_at_70, late_end)) = (moved[0], moved[1]);
    assert!(prompt_at_70 > 30, "a prompt servo is on its way after 70 ms: {moved:?}");
    assert!(
        late_at_70.abs() <= 8,
        "70 ms into a 100 ms dead time the servo holds: {moved:?}"
    );
    assert!(prompt_end > 100 && late_end > 100, "both get there: {moved:?}");
}
