//! The control tick makes no heap allocation: a counting global allocator watches the
//! controller's thread through fifty ticks at 100 Hz over a pseudo-terminal to the HIL claw,
//! with exploration noise and MCAP logging on.

use std::collections::BTreeMap;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use calib::Calibration;
use dynamixel::transport::SerialTransport;
use visa_e2e::{random_policy, temp, InThreadHil};
use visa_runtime::controller::log::Logger;
use visa_runtime::controller::{Config, Controller, GoalMode, RunReport};
use visa_runtime::model::{DType, Policy};

#[path = "../../dynamixel/tests/support/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::allocations_during;

#[test]
fn ticks_allocate_nothing() {
    let hil = InThreadHil::dclaw("alloc");
    let link = hil.link.clone();
    let model = temp("alloc.visa");
    random_policy(&model, 2, DType::F16);
    let bytes = std::fs::read(&model).unwrap();
    let mut storage = vec![0f32; bytes.len() + 1024];
    let policy = Policy::load(&bytes, &mut storage).unwrap();
    let log_path = temp("alloc.mcap");
    let (logger, sender) = Logger::start(&log_path, BTreeMap::new()).unwrap();
    let config = Config {
        rate_hz: 100.0,
        explore: 0.3,
        goal: GoalMode::Fixed(1.0),
        ..Config::default()
    };
    let no_signal = AtomicBool::new(false);
    let transport = SerialTransport::open(&link, 1_000_000).unwrap();
    let mut c = Controller::start(
        transport,
        Calibration::dclaw_default(),
        &policy,
        config,
        Some(sender),
        &no_signal,
    )
    .unwrap();
    let mut ep = c.begin_episode(0).unwrap();
    let mut report = RunReport {
        lateness_us: Vec::with_capacity(128),
        ..RunReport::default()
    };
    for _ in 0..3 {
        c.tick(&mut ep, Duration::ZERO, &mut report).unwrap();
    }
    let allocations = allocations_during(|| {
        for _ in 0..50 {
            c.tick(&mut ep, Duration::ZERO, &mut report).unwrap();
            std::thread::sleep(Duration::from_millis(2));
        }
    });
    // On a loaded machine the in-thread claw can miss a tick's read deadline; such a tick
    // holds (counted as failed, no action) and is no test of the hot path, so most must run.
    assert_eq!(report.ticks + report.failed_ticks, 53);
    assert!(
        report.ticks >= 40,
        "only {} of 53 ticks read the bus in time",
        report.ticks
    );
    assert_eq!(allocations, 0, "{allocations} heap allocations in 50 ticks");
    c.torque_off();
    drop(c.take_log());
    drop(c);
    let stats = logger.finish().unwrap();
    assert_eq!(
        stats.messages,
        3 * report.ticks + 1,
        "three messages a tick that ran and the episode start"
    );
    drop(hil);
    let _ = std::fs::remove_file(log_path);
}
