//! The controller's failure paths on a live virtual claw (issue 25): torque is off and start-up's
//! changes are undone on every way out; a stop request ends any phase within a tick; joint speed
//! is capped in rad/s at every rate; the fingers' bus watchdog stays fed through resets; resets
//! leave EEPROM alone; unreadable health stops the run; failed ticks leave marked gaps.
//!
//! Each test drives `Controller` in this process over [`LiveClaw`], whose servos the test can
//! inspect after the controller is gone, and which can swallow chosen requests.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use calib::Calibration;
use dynamixel::table;
use dynamixel::PacketKind;
use visa_e2e::{random_policy, temp, LiveClaw};
use visa_runtime::contract::MAX_JOINT_SPEED;
use visa_runtime::controller::log::{self, Logger};
use visa_runtime::controller::{Abort, Config, Controller, GoalMode, RunReport};
use visa_runtime::model::{DType, NoiseRng, Policy};

const WRITE: u8 = 0x03;
const FAST_SYNC_READ: u8 = 0x8A;

/// A random 22-256-256-18 policy, loaded. Its weight storage lives for the test process.
fn policy(name: &str) -> Policy<'static> {
    let p = temp(&format!("{name}.visa"));
    random_policy(&p, 4, DType::F32);
    let bytes = std::fs::read(&p).unwrap();
    let _ = std::fs::remove_file(p);
    let storage = Box::leak(vec![0f32; bytes.len() + 1024].into_boxed_slice());
    Policy::load(&bytes, storage).unwrap()
}

fn is(p: &dynamixel::Packet<'_>, code: u8) -> bool {
    p.kind() == PacketKind::Instruction(code)
}

/// Every servo of the claw: torque off, bus watchdog off, Return Delay Time and the valve's
/// operating mode as the factory left them.
fn assert_released(claw: &LiveClaw, calib: &Calibration) {
    claw.with_bus(|b| {
        for id in calib.ids() {
            let s = b.servo(id).unwrap();
            assert!(!s.torque_enabled(), "servo {id} still has torque on");
            assert_eq!(s.get(&table::BUS_WATCHDOG), 0, "servo {id}: bus watchdog left set");
            assert_eq!(
                s.get(&table::RETURN_DELAY_TIME),
                250,
                "servo {id}: return delay not restored"
            );
            assert_eq!(
                s.get(&table::OPERATING_MODE),
                3,
                "servo {id}: operating mode not restored"
            );
        }
    });
}

/// A seed whose first random valve start is more than 2.5 rad from 0 (a long valve reset).
fn far_valve_seed() -> u64 {
    (0..1000)
        .find(|&s| {
            let u = NoiseRng::new(s).uniform() as f64;
            (std::f64::consts::PI * (2.0 * u - 1.0)).abs() > 2.5
        })
        .expect("some seed")
}

#[test]
fn a_start_up_that_fails_part_way_leaves_every_servo_off_and_restored() {
    let calib = Calibration::dclaw_default();
    let claw = LiveClaw::dclaw(&calib);
    // Servo 22 never gets its torque-enable: fingers 10–21 are already on when start-up fails.
    claw.swallow(|p| p.id() == 22 && is(p, WRITE) && p.params() == [64, 0, 1]);
    let policy = policy("startup-partway");
    let stop = AtomicBool::new(false);
    let r = Controller::start(claw.clone(), calib.clone(), &policy, Config::default(), None, &stop);
    match r {
        Err(Abort::Startup(m)) => assert!(m.contains("servo 22"), "{m}"),
        Err(e) => panic!("expected a start-up error, got {e}"),
        Ok(_) => panic!("start-up succeeded with servo 22 silent"),
    }
    assert_released(&claw, &calib);
}

#[test]
fn a_stop_before_start_up_enables_nothing() {
    let calib = Calibration::dclaw_default();
    let claw = LiveClaw::dclaw(&calib);
    let policy = policy("startup-stop");
    let stop = AtomicBool::new(true);
    let r = Controller::start(claw.clone(), calib.clone(), &policy, Config::default(), None, &stop);
    assert!(matches!(r, Err(Abort::Interrupted)), "{:?}", r.err());
    assert_released(&claw, &calib);
}

#[test]
fn a_panic_in_the_loop_leaves_every_servo_off() {
    let calib = Calibration::dclaw_default();
    let claw = LiveClaw::dclaw(&calib);
    let policy = policy("panic");
    let stop = AtomicBool::new(false);
    let config = Config {
        goal: GoalMode::Fixed(0.5),
        ..Config::default()
    };
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let mut c = Controller::start(claw.clone(), calib.clone(), &policy, config, None, &stop).unwrap();
        let mut ep = c.begin_episode(0).unwrap();
        let mut report = RunReport::default();
        for _ in 0..3 {
            c.tick(&mut ep, Duration::ZERO, &mut report).unwrap();
        }
        claw.with_bus(|b| assert!(b.servo(10).unwrap().torque_enabled(), "running with torque on"));
        panic!("a bug in the loop");
    }));
    assert!(r.is_err());
    assert_released(&claw, &calib);
}

#[test]
fn a_stop_request_ends_a_valve_reset_within_a_tick() {
    let calib = Calibration::dclaw_default();
    let claw = LiveClaw::dclaw(&calib);
    let policy = policy("reset-stop");
    let stop = AtomicBool::new(false);
    let config = Config {
        goal: GoalMode::Random,
        seed: far_valve_seed(),
        ..Config::default()
    };
    let period = Duration::from_secs_f64(1.0 / config.rate_hz);
    let mut c = Controller::start(claw.clone(), calib.clone(), &policy, config, None, &stop).unwrap();
    let (result, waited) = std::thread::scope(|s| {
        let stopper = s.spawn(|| {
            // The fingers start at the reset pose: by now the valve is being driven.
            std::thread::sleep(Duration::from_millis(150));
            stop.store(true, Ordering::Relaxed);
            Instant::now()
        });
        let r = c.begin_episode(0);
        let returned = Instant::now();
        let asked = stopper.join().unwrap();
        (r, returned.saturating_duration_since(asked))
    });
    assert!(matches!(result, Err(Abort::Interrupted)), "{:?}", result.err());
    assert!(
        waited <= period,
        "the reset took {waited:?} to stop (a tick is {period:?})"
    );
    let valve = claw.with_bus(|b| b.joint_angle(50).unwrap());
    assert!(
        valve.abs() < 2.4,
        "the valve reached its start ({valve} rad): no stop was tested"
    );
    drop(c);
    assert_released(&claw, &calib);
}

/// The largest |target − measured joint| over a run's log, rad.
fn largest_step(rate_hz: f64, calib: Calibration, name: &str) -> f64 {
    let claw = LiveClaw::dclaw(&calib);
    let policy = policy(name);
    let stop = AtomicBool::new(false);
    let path = temp(&format!("{name}.mcap"));
    let (logger, sender) = Logger::start(&path, Default::default()).unwrap();
    let config = Config {
        rate_hz,
        goal: GoalMode::Fixed(1.0),
        episode_len: 30,
        // Wide exploration: actions all over [−1, 1], so the rate limit binds.
        explore: 3.0,
        ..Config::default()
    };
    let mut c = Controller::start(claw.clone(), calib.clone(), &policy, config, Some(sender), &stop).unwrap();
    let report = c.run().unwrap();
    assert_eq!(report.ticks, 30);
    c.shutdown().unwrap();
    drop(c);
    logger.finish().unwrap();
    let contents = log::read(&std::fs::read(&path).unwrap()).unwrap();
    let _ = std::fs::remove_file(path);
    let e = &contents.episodes[0];
    e.targets
        .iter()
        .zip(&e.joints)
        .flat_map(|(t, q)| t.iter().zip(q).map(|(t, q)| (t - q).abs() as f64))
        .fold(0.0, f64::max)
}

#[test]
fn joint_speed_is_capped_in_rad_per_second_at_every_rate() {
    // At 100 Hz the per-tick bound is a tenth of the trained 10 Hz one (0.209 rad).
    let cap = MAX_JOINT_SPEED / 100.0;
    let worst = largest_step(100.0, Calibration::dclaw_default(), "speed-100hz");
    assert!(worst <= cap + 1e-5, "{worst} rad in one 10 ms tick; cap {cap}");
    assert!(
        worst > 0.8 * cap,
        "{worst}: the limit never bound, so it was not tested"
    );
    // A calibration's slower max_velocity wins over the model's speed.
    let mut slow = Calibration::dclaw_default();
    for j in &mut slow.joints {
        j.max_velocity = 1.0;
    }
    let worst = largest_step(10.0, slow, "speed-slow-calib");
    assert!(worst <= 0.1 + 1e-5, "{worst} rad in one 100 ms tick at 1 rad/s");
}

#[test]
fn resets_keep_the_watchdog_fed_and_leave_eeprom_alone() {
    let calib = Calibration::dclaw_default();
    let claw = LiveClaw::dclaw(&calib);
    let policy = policy("watchdog");
    let stop = AtomicBool::new(false);
    // 100 Hz: the watchdog is 2 × 20 ms, shorter than any valve reset.
    let config = Config {
        rate_hz: 100.0,
        goal: GoalMode::Random,
        seed: far_valve_seed(),
        episodes: 3,
        episode_len: 20,
        ..Config::default()
    };
    let mut c = Controller::start(claw.clone(), calib.clone(), &policy, config, None, &stop).unwrap();
    let report = c.run().unwrap();
    assert_eq!(report.successes.len(), 3);
    claw.with_bus(|b| {
        for id in &calib.ids()[..9] {
            assert_eq!(
                b.servo(*id).unwrap().get(&table::BUS_WATCHDOG),
                2,
                "servo {id} watchdog"
            );
        }
    });
    c.shutdown().unwrap();
    drop(c);
    assert_released(&claw, &calib);
    claw.with_bus(|b| {
        // Start-up: valve extended position mode and Return Delay Time 0; exit: both restored.
        assert_eq!(
            b.servo(50).unwrap().eeprom_writes(),
            4,
            "the valve's EEPROM, three episodes"
        );
        assert_eq!(b.servo(21).unwrap().eeprom_writes(), 2, "a finger's EEPROM");
    });
}

#[test]
fn health_that_cannot_be_read_stops_the_run() {
    let calib = Calibration::dclaw_default();
    let claw = LiveClaw::dclaw(&calib);
    // The once-a-second temperature and voltage read (address 144) never comes back.
    claw.swallow(|p| is(p, FAST_SYNC_READ) && p.params()[..2] == [144, 0]);
    let policy = policy("health");
    let stop = AtomicBool::new(false);
    let config = Config {
        goal: GoalMode::Fixed(0.5),
        episode_len: 40,
        max_failed_ticks: 2,
        ..Config::default()
    };
    let mut c = Controller::start(claw.clone(), calib.clone(), &policy, config, None, &stop).unwrap();
    match c.run() {
        Err(a @ Abort::Health { .. }) => {
            assert!(a.to_string().contains("unreadable 2 times in a row"), "{a}");
            assert!(a.to_string().starts_with("servo 10: "), "{a}");
            assert_eq!(a.exit_code(), 5);
        }
        r => panic!("expected a health abort, got {r:?}"),
    }
    drop(c);
    assert_released(&claw, &calib);
}

#[test]
fn failed_ticks_leave_marked_gaps_that_the_reader_keeps() {
    let calib = Calibration::dclaw_default();
    let claw = LiveClaw::dclaw(&calib);
    // Ticks 10 and 11 (100 ms each) find the bus silent to their reads.
    let t0 = std::sync::Arc::new(std::sync::Mutex::new(None::<Instant>));
    let t = t0.clone();
    claw.swallow(move |p| {
        let started = *t.lock().unwrap();
        is(p, FAST_SYNC_READ)
            && started
                .is_some_and(|s| (Duration::from_millis(1020)..Duration::from_millis(1180)).contains(&s.elapsed()))
    });
    let policy = policy("gaps");
    let stop = AtomicBool::new(false);
    let path = temp("gaps.mcap");
    let (logger, sender) = Logger::start(&path, Default::default()).unwrap();
    let config = Config {
        goal: GoalMode::Fixed(0.5),
        episode_len: 20,
        max_failed_ticks: 5,
        ..Config::default()
    };
    let mut c = Controller::start(claw.clone(), calib.clone(), &policy, config, Some(sender), &stop).unwrap();
    let mut ep = c.begin_episode(0).unwrap();
    let mut report = RunReport::default();
    let start = Instant::now();
    *t0.lock().unwrap() = Some(start);
    for k in 0..20u32 {
        let due = start + Duration::from_millis(100) * k;
        std::thread::sleep(due.saturating_duration_since(Instant::now()));
        c.tick(&mut ep, Duration::ZERO, &mut report).unwrap();
    }
    c.end_episode(&ep, &mut report).unwrap();
    c.shutdown().unwrap();
    drop(c);
    logger.finish().unwrap();
    assert!(report.failed_ticks >= 1, "no tick failed: the gap was not made");
    let contents = log::read(&std::fs::read(&path).unwrap()).unwrap();
    let _ = std::fs::remove_file(path);
    let e = &contents.episodes[0];
    assert_eq!(e.gaps.len() as u64, report.failed_ticks, "{:?}", e.gaps);
    assert_eq!(e.steps.len() as u64, report.ticks);
    // Every step is either recorded or a marked gap, and no segment spans a gap.
    let mut all: Vec<u32> = e.steps.iter().chain(&e.gaps).copied().collect();
    all.sort_unstable();
    assert_eq!(all, (0..20).collect::<Vec<_>>());
    let segments = e.segments();
    assert!(segments.len() >= 2, "{segments:?}");
    for r in &segments {
        let steps = &e.steps[r.clone()];
        assert!(steps.windows(2).all(|w| w[1] == w[0] + 1), "{steps:?}");
    }
    assert!(!e.contiguous());
}

/// An episode starts with the valve at rest, as the simulator's do: the reset holds the
/// valve on its motor until it has stopped at the start angle, then lets it go. (Released
/// while still arriving, it used to coast into the first ticks: 1.1 rad/s here, 0.17–0.34
/// rad/s in the logs of the HIL claws with the realistic drive.)
#[test]
fn episodes_start_with_the_valve_at_rest() {
    let calib = Calibration::dclaw_default();
    let claw = LiveClaw::dclaw(&calib);
    let policy = policy("valve-at-rest");
    let stop = AtomicBool::new(false);
    let config = Config {
        goal: GoalMode::Random,
        seed: far_valve_seed(),
        ..Config::default()
    };
    let mut c = Controller::start(claw.clone(), calib.clone(), &policy, config, None, &stop).unwrap();
    for episode in 0..3 {
        c.begin_episode(episode).unwrap();
        let (v, torque) = claw.with_bus(|b| {
            let valve = b.servo(50).unwrap().get(&table::TORQUE_ENABLE);
            (b.plant().velocity(9), valve)
        });
        assert_eq!(torque, 0, "the valve is free once the episode starts");
        assert!(v.abs() < 0.06, "episode {episode}: the valve starts at {v} rad/s");
    }
    c.shutdown().unwrap();
}
