//! The control tick makes no heap allocation: a counting global allocator watches the
//! controller's thread through fifty ticks at 100 Hz over a pseudo-terminal to the HIL claw,
//! with exploration noise and MCAP logging on; and again across the moment the valve's servo
//! stops answering, so that reads time out, are retried and ticks fail.

use std::collections::BTreeMap;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use calib::Calibration;
use dynamixel::transport::SerialTransport;
use visa_e2e::{random_policy, temp, InThreadHil};
use visa_runtime::controller::log::Logger;
use visa_runtime::controller::{Config, Controller, GoalMode, RunReport, TorqueNotOff};
use visa_runtime::model::{DType, Policy};

#[path = "../../dynamixel/tests/support/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::allocations_during;

#[test]
fn ticks_allocate_nothing() {
    let (report, off) = fifty_ticks("alloc", hil::Injector::none(), 3, None).expect("no fault to outlast");
    assert_eq!(off, Ok(()), "every servo confirms torque off");
    // On a loaded machine the in-thread claw can miss a tick's read deadline; such a tick
    // holds (counted as failed, no action) and is no test of the hot path, so most must run.
    assert!(
        report.ticks >= 40,
        "only {} of 53 ticks read the bus in time",
        report.ticks
    );
}

#[test]
fn failing_reads_allocate_nothing() {
    // The valve's servo is unplugged at `at` on the claw's clock, which starts when the claw
    // does; the counted ticks pause half way until it has surely happened. Start-up takes
    // about 0.1 s here, but a loaded machine has stretched it past a second, and an unplug
    // during start-up is a different test, so a later unplug is tried then.
    let run = [1, 3, 9].into_iter().find_map(|s| {
        let at = Duration::from_secs(s);
        let spec = hil::FaultSpec::parse(&format!("unplug=50@{s}s")).unwrap();
        fifty_ticks("alloc-unplug", hil::Injector::new(spec, 7), u32::MAX, Some(at))
    });
    let (report, off) = run.expect("start-up outlasted even a 9 s unplug");
    // The unplugged valve servo cannot confirm its torque is off, and the shutdown says so.
    let off = off.unwrap_err();
    assert_eq!(off.ids, vec![50], "{off}");
    assert!(
        report.failed_ticks >= 25,
        "{} ticks failed: the unplug did not bite",
        report.failed_ticks
    );
    assert!(report.ticks >= 3, "no tick before the unplug succeeded");
}

/// Fifty-three ticks on a claw with `faults`, the last fifty counted; panics on any
/// allocation among them; returns the report and the shutdown's verdict on the torque.
/// Aborts after `max_failed_ticks` consecutive failures. With `fault_at`, the counted ticks
/// stop half way and wait (allocation-free) until 0.3 s past that time on the claw's clock;
/// `None` then says start-up and the first three ticks did not finish well before it.
fn fifty_ticks(
    name: &str,
    faults: hil::Injector,
    max_failed_ticks: u32,
    fault_at: Option<Duration>,
) -> Option<(RunReport, Result<(), TorqueNotOff>)> {
    // The claw's clock starts after `t0`, so `t0 + fault_at` is never early.
    let t0 = Instant::now();
    let hil = InThreadHil::dclaw_with_faults(name, faults);
    let link = hil.link.clone();
    let model = temp(&format!("{name}.visa"));
    random_policy(&model, 2, DType::F16);
    let bytes = std::fs::read(&model).unwrap();
    let mut storage = vec![0f32; bytes.len() + 1024];
    let policy = Policy::load(&bytes, &mut storage).unwrap();
    let log_path = temp(&format!("{name}.mcap"));
    let (logger, sender) = Logger::start(&log_path, BTreeMap::new()).unwrap();
    let config = Config {
        rate_hz: 100.0,
        explore: 0.3,
        goal: GoalMode::Fixed(1.0),
        max_failed_ticks,
        ..Config::default()
    };
    let no_signal = AtomicBool::new(false);
    let transport = SerialTransport::open(&link, 1_000_000).unwrap();
    let too_late = || {
        let late = fault_at.is_some_and(|at| t0.elapsed() + Duration::from_millis(200) >= at);
        if late {
            eprintln!(
                "start-up took {:?}, too close to the fault at {fault_at:?}",
                t0.elapsed()
            );
        }
        late
    };
    let mut c = match Controller::start(
        transport,
        Calibration::dclaw_default(),
        &policy,
        config,
        Some(sender),
        &no_signal,
    ) {
        Err(_) if too_late() => return None,
        started => started.unwrap(),
    };
    let mut report = RunReport {
        lateness_us: Vec::with_capacity(128),
        ..RunReport::default()
    };
    let started = c.begin_episode(0).and_then(|mut ep| {
        for _ in 0..3 {
            c.tick(&mut ep, Duration::ZERO, &mut report)?;
        }
        Ok(ep)
    });
    if too_late() {
        return None;
    }
    let mut ep = started.unwrap_or_else(|e| panic!("start-up failed: {e:?}"));
    let pause_until = fault_at.map(|at| t0 + at + Duration::from_millis(300));
    let allocations = allocations_during(|| {
        for k in 0..50 {
            if let (25, Some(until)) = (k, pause_until) {
                std::thread::sleep(until.saturating_duration_since(Instant::now()));
            }
            c.tick(&mut ep, Duration::ZERO, &mut report).unwrap();
            std::thread::sleep(Duration::from_millis(2));
        }
    });
    assert_eq!(report.ticks + report.failed_ticks, 53);
    assert_eq!(allocations, 0, "{allocations} heap allocations in 50 ticks");
    let off = c.shutdown();
    drop(c.take_log());
    drop(c);
    let stats = logger.finish().unwrap();
    assert_eq!(
        stats.messages,
        3 * report.ticks + report.failed_ticks + 1,
        "three messages a tick that ran, a gap event a tick that failed, and the episode start"
    );
    drop(hil);
    let _ = std::fs::remove_file(log_path);
    Some((report, off))
}
