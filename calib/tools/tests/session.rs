//! `visa-calib`'s procedures leave the claw safe on every way out: torque off on every servo,
//! and registers they changed (the halved P gain of `check`) restored.

use std::sync::atomic::AtomicBool;

use calib::Calibration;
use calib_tools::{excite, write_reg, ExciteConfig, Session};
use dynamixel::bus::Bus;
use dynamixel::table;
use hil::{InProcess, Injector, VirtualBus};

fn claw() -> (Bus<InProcess>, Calibration) {
    let c = Calibration::dclaw_default();
    (
        Bus::new(InProcess::new(VirtualBus::dclaw(&c, 1_000_000, Injector::none()))),
        c,
    )
}

fn assert_safe(bus: &Bus<InProcess>, c: &Calibration) {
    let vbus = bus.transport().bus();
    for id in c.ids() {
        let s = vbus.servo(id).unwrap();
        assert!(!s.torque_enabled(), "servo {id} left with torque on");
        let gain = s.get(&table::POSITION_P_GAIN);
        assert_eq!(
            gain,
            s.model().default_value(&table::POSITION_P_GAIN),
            "servo {id} P gain"
        );
    }
}

/// A procedure that enables torque, halves a gain, then fails part way.
fn failing_procedure(bus: &mut Bus<InProcess>, c: &Calibration, stop: &AtomicBool) -> anyhow::Result<()> {
    let mut s = Session::new(bus, &c.ids(), stop);
    for j in &c.joints {
        write_reg(s.bus()?, j.id, &table::TORQUE_ENABLE, 1)?;
    }
    let gain = s.bus()?.read_register(21, &table::POSITION_P_GAIN)?.0;
    s.change(21, &table::POSITION_P_GAIN, gain / 2)?;
    anyhow::bail!("the sweep found something")
}

#[test]
fn an_error_part_way_leaves_torque_off_and_the_gain_restored() {
    let (mut bus, c) = claw();
    let stop = AtomicBool::new(false);
    let e = failing_procedure(&mut bus, &c, &stop).unwrap_err();
    assert_eq!(e.to_string(), "the sweep found something");
    assert_safe(&bus, &c);
}

#[test]
fn a_panic_part_way_leaves_torque_off() {
    let (mut bus, c) = claw();
    let stop = AtomicBool::new(false);
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let mut s = Session::new(&mut bus, &c.ids(), &stop);
        write_reg(s.bus().unwrap(), 11, &table::TORQUE_ENABLE, 1).unwrap();
        panic!("a bug");
    }));
    assert!(r.is_err());
    assert_safe(&bus, &c);
}

#[test]
fn an_interrupted_excite_stops_with_torque_off() {
    let (mut bus, c) = claw();
    // SIGINT already seen: excite stops at its first bus access after the session starts.
    let stop = AtomicBool::new(true);
    let out = std::env::temp_dir().join(format!("excite-stop-{}.mcap", std::process::id()));
    let e = excite(&mut bus, &c, &out, ExciteConfig::default(), &stop).unwrap_err();
    assert!(e.to_string().contains("interrupted"), "{e}");
    assert_safe(&bus, &c);
    let _ = std::fs::remove_file(out);
}

#[test]
fn release_reports_a_servo_whose_torque_cannot_be_confirmed_off() {
    let c = Calibration::dclaw_default();
    let spec = hil::FaultSpec::parse("unplug=31@0").unwrap();
    let mut bus = Bus::new(InProcess::new(VirtualBus::dclaw(&c, 1_000_000, Injector::new(spec, 1))));
    let stop = AtomicBool::new(false);
    let s = Session::new(&mut bus, &c.ids(), &stop);
    let e = s.release().unwrap_err().to_string();
    assert!(
        e.contains("TORQUE IS NOT CONFIRMED OFF") && e.contains("servo 31"),
        "{e}"
    );
}
