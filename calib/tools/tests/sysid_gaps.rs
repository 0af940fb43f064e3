//! `sysid` never pairs a tick with one across a gap in the log: a failed tick leaves no record,
//! and pairing the ticks on either side would fit a gain to a command that was never in force.

use std::collections::BTreeMap;

use calib::Calibration;
use calib_tools::{identify, XH430_TORQUE_CONSTANT};
use visa_runtime::controller::log::{EpisodeEvent, Logger, TickRecord};

const KP: f64 = 2.0;
const KD: f64 = 0.05;

#[test]
fn no_servo_sample_spans_a_gap() {
    let c = Calibration::dclaw_default();
    let path = std::env::temp_dir().join(format!("sysid-gap-{}.mcap", std::process::id()));
    let meta = BTreeMap::from([("calibration".to_string(), c.to_toml())]);
    let (logger, mut tx) = Logger::start(&path, meta).unwrap();
    tx.episode(
        0,
        EpisodeEvent::Start {
            episode: 0,
            goal: 0.0,
            valve: 0.0,
        },
    );
    // Each tick's current is the servo law on the previous tick's target: τ = kp·e − kd·v.
    let target = |t: u32| 0.3 * (t as f32 * 0.7).sin();
    let q = |t: u32| 0.2 * (t as f32 * 0.45).cos();
    let v = |t: u32| 0.4 * (t as f32 * 1.3).sin();
    for t in 0..60u32 {
        let gap = t % 10 == 5;
        if gap {
            // The tick failed: its target was sent (in force for the next read), nothing logged.
            tx.episode(t as u64 * 100, EpisodeEvent::Gap { episode: 0, step: t });
            continue;
        }
        let prev = if t == 0 { 0.0 } else { target(t - 1) };
        let torque = KP * (prev - q(t)) as f64 - KD * v(t) as f64;
        let ma = (torque / XH430_TORQUE_CONSTANT * 1000.0) as f32;
        tx.tick(&TickRecord {
            time_ns: t as u64 * 100_000_000,
            step: t,
            joints: [q(t); 9],
            velocities: [v(t); 9],
            currents: [ma; 9],
            targets: [target(t); 9],
            ..TickRecord::default()
        });
    }
    drop(tx);
    logger.finish().unwrap();
    let id = identify(std::slice::from_ref(&path), None, XH430_TORQUE_CONSTANT).unwrap();
    let _ = std::fs::remove_file(&path);
    assert!(
        id.warnings.iter().any(|w| w.contains("gaps at step(s)")),
        "{:?}",
        id.warnings
    );
    for j in &id.joints {
        let fit = j.servo.expect("a fit");
        // Exact data: any sample across a gap would pull the fit off the true law.
        assert!(
            (fit.kp - KP).abs() < 1e-3 && (fit.kd - KD).abs() < 1e-3,
            "{}: {fit:?}",
            j.name
        );
        assert_eq!(
            fit.samples,
            60 - 6 - 1 - 6,
            "{}: every tick with a logged predecessor",
            j.name
        );
    }
}
