//! One ticks ↔ radians map for every side: the HIL's virtual claw, the runtime's reading and
//! the simulator's observation agree, and a mis-assembled claw shows up as exactly its offset.
//! The tests that drive a claw run one at a time (`one_at_a_time`): `sysid`'s paced
//! excitation has real-time deadlines that the others' servers could starve on 2 cores.

use std::process::Command;

use calib::Calibration;
use dclaw_sim::{Env, EnvConfig, Task};
use dynamixel::bus::Bus;
use dynamixel::units::Ticks;
use hil::{InProcess, Injector, VirtualBus};
use visa_e2e::{binary, one_at_a_time, random_policy, temp, Hil};
use visa_runtime::model::DType;

const TICK: f64 = 2.0 * std::f64::consts::PI / 4096.0;

/// The claw's joint angles as the runtime computes them from the bus, with `calib`.
fn runtime_view(bus: &mut Bus<InProcess>, calib: &Calibration) -> [f64; 9] {
    let ids = calib.ids();
    let mut q = [0.0; 9];
    bus.fast_sync_read(132, 4, &ids, |id, _, d| {
        if let Some(k) = ids[..9].iter().position(|&x| x == id) {
            q[k] = calib.joints[k].to_radians(Ticks(i32::from_le_bytes(d.try_into().unwrap())));
        }
    })
    .unwrap();
    q
}

#[test]
fn hil_runtime_and_simulator_agree() {
    let _serial = one_at_a_time();
    let calib = Calibration::dclaw_default();
    let vbus = VirtualBus::dclaw(&calib, 1_000_000, Injector::none());
    let truth: [f64; 9] = core::array::from_fn(|k| vbus.joint_angle(calib.joints[k].id).unwrap());
    let mut bus = Bus::new(InProcess::new(vbus));
    let seen = runtime_view(&mut bus, &calib);
    // The simulator's observation of the same pose, through the same map.
    let mut env = Env::with_calibration(EnvConfig::new(Task::TurnFixed), calib.clone());
    let obs = env.reset(0);
    for k in 0..9 {
        assert!(
            (seen[k] - truth[k]).abs() <= TICK / 2.0 + 1e-9,
            "joint {k}: runtime {} vs plant {}",
            seen[k],
            truth[k]
        );
        assert!(
            (obs.state[k] as f64 - seen[k]).abs() < 1e-6,
            "joint {k}: simulator {} vs runtime {}",
            obs.state[k],
            seen[k]
        );
    }
}

#[test]
fn a_mis_assembled_claw_reads_off_by_its_offset() {
    let _serial = one_at_a_time();
    // The true claw: finger 1's middle servo mounted 0.1 rad off, finger 3's distal reversed.
    let mut truth = Calibration::dclaw_default();
    truth.joints[1].offset += 0.1;
    truth.joints[8].scale = -1.0;
    truth.joints[8].offset = std::f64::consts::PI;
    let file = temp("misassembled.toml");
    truth.save(&file).unwrap();
    let truth = Calibration::load(&file).unwrap();
    let vbus = VirtualBus::dclaw(&truth, 1_000_000, Injector::none());
    let plant: [f64; 9] = core::array::from_fn(|k| vbus.joint_angle(truth.joints[k].id).unwrap());
    let mut bus = Bus::new(InProcess::new(vbus));
    // With the right file, the runtime sees the plant.
    let right = runtime_view(&mut bus, &truth);
    // With ROBEL's nominal file, joint 1 reads 0.1 rad off and joint 8 mirrored.
    let nominal = runtime_view(&mut bus, &Calibration::dclaw_default());
    for k in 0..9 {
        assert!((right[k] - plant[k]).abs() <= TICK / 2.0 + 1e-9);
    }
    assert!(
        (nominal[1] - (plant[1] - 0.1)).abs() <= TICK,
        "{} vs {}",
        nominal[1],
        plant[1]
    );
    assert!((nominal[0] - plant[0]).abs() <= TICK);
    assert!(
        (nominal[8] - plant[8]).abs() > 0.5,
        "a reversed servo is far off: {} vs {}",
        nominal[8],
        plant[8]
    );
    std::fs::remove_file(file).unwrap();
}

#[test]
fn runtime_and_hil_read_the_same_file() {
    let _serial = one_at_a_time();
    let file = temp("shared.toml");
    let mut c = Calibration::dclaw_default();
    c.joints[4].offset += 0.05;
    c.save(&file).unwrap();
    let hil = Hil::dclaw("calib", &["--calib", file.to_str().unwrap()]);
    let model = temp("calib.visa");
    random_policy(&model, 4, DType::F32);
    let run = |calib: &std::path::Path| {
        Command::new(binary("visa-runtime", "visa-runtime"))
            .arg("--port")
            .arg(&hil.link)
            .arg("--model")
            .arg(&model)
            .arg("--calib")
            .arg(calib)
            .args(["--episodes", "1", "--goal", "0.3"])
            .output()
            .unwrap()
    };
    let o = run(&file);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // Limits narrower than the model was trained with are refused at start-up, naming the joint.
    c.joints[2].max = 1.0;
    let narrow = temp("narrow.toml");
    c.save(&narrow).unwrap();
    let o = run(&narrow);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("servo 12") && err.contains("narrower than the model"),
        "{err}"
    );
    // A broken file is a one-line error naming the field.
    std::fs::write(&narrow, "version = 1\n").unwrap();
    let o = run(&narrow);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("--calib"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    for f in [file, narrow, model] {
        let _ = std::fs::remove_file(f);
    }
}

#[test]
fn one_reset_pose_everywhere() {
    assert_eq!(calib::reset_pose(), visa_runtime::contract::RESET_POSE);
    assert_eq!(dclaw_sim::task::RESET_POSE, visa_runtime::contract::RESET_POSE);
}

/// `visa-calib zero` and `valve-zero` on a claw assembled differently from ROBEL's map recover
/// how it was assembled.
#[test]
fn zero_procedures_measure_a_mis_assembled_claw() {
    let _serial = one_at_a_time();
    let mut truth = Calibration::dclaw_default();
    truth.joints[1].offset += 0.07;
    truth.joints[3].offset -= 0.05;
    truth.joints[8].offset += 0.03;
    truth.valve.offset += 0.3;
    let truth_file = temp("zero-truth.toml");
    truth.save(&truth_file).unwrap();
    let hil = Hil::dclaw("zero", &["--calib", truth_file.to_str().unwrap()]);
    // The "user" holds the claw in the reset pose: stiff servos at the true reset angles.
    {
        let mut bus = hil.patient_bus();
        for (k, j) in truth.joints.iter().enumerate() {
            bus.write_register(j.id, &dynamixel::table::POSITION_P_GAIN, 7200)
                .unwrap();
            bus.write_register(
                j.id,
                &dynamixel::table::GOAL_POSITION,
                j.to_ticks(visa_runtime::contract::RESET_POSE[k]).unwrap().0,
            )
            .unwrap();
            bus.write_register(j.id, &dynamixel::table::TORQUE_ENABLE, 1).unwrap();
        }
    }
    std::thread::sleep(std::time::Duration::from_millis(800));
    let measured = temp("zero-measured.toml");
    let calib_bin = binary("calib-tools", "visa-calib");
    let o = Command::new(&calib_bin)
        .args(["zero", "--yes", "--port"])
        .arg(&hil.link)
        .arg("--out")
        .arg(&measured)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let m = Calibration::load(&measured).unwrap();
    for k in 0..9 {
        let err = (m.joints[k].offset - truth.joints[k].offset).abs();
        // The servos hold the pose against gravity to within a few ticks.
        assert!(
            err < 8.0 * TICK,
            "joint {k}: measured offset {} vs true {} ({err} rad)",
            m.joints[k].offset,
            truth.joints[k].offset
        );
    }
    // The valve starts with its mark along +x.
    let o = Command::new(&calib_bin)
        .args(["valve-zero", "--yes", "--port"])
        .arg(&hil.link)
        .arg("--calib")
        .arg(&measured)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let m = Calibration::load(&measured).unwrap();
    assert!(
        (m.valve.offset - truth.valve.offset).abs() <= TICK,
        "valve zero {} vs {}",
        m.valve.offset,
        truth.valve.offset
    );
    let shown = Command::new(&calib_bin).arg("show").arg(&measured).output().unwrap();
    assert!(String::from_utf8_lossy(&shown.stdout).contains("finger2_base"));
    for f in [truth_file, measured] {
        let _ = std::fs::remove_file(f);
    }
}

/// `visa-calib check` passes a claw that matches its file and flags the joint that does not.
#[test]
fn check_sweeps_flag_a_wrong_offset() {
    let _serial = one_at_a_time();
    let calib_bin = binary("calib-tools", "visa-calib");
    let nominal = temp("check-nominal.toml");
    Calibration::dclaw_default().save(&nominal).unwrap();
    // The true claw: finger 2's base joint mounted 0.3 rad off, so its stop at −0.45 rad sits
    // inside the file's limits.
    let mut truth = Calibration::dclaw_default();
    truth.joints[3].offset -= 0.3;
    let truth_file = temp("check-truth.toml");
    truth.save(&truth_file).unwrap();
    for (name, hil_calib, expect_ok) in [("check-good", &nominal, true), ("check-bad", &truth_file, false)] {
        let hil = Hil::dclaw(name, &["--calib", hil_calib.to_str().unwrap()]);
        let o = Command::new(&calib_bin)
            .args([
                "check",
                "--yes",
                "--speed",
                "2",
                "--joints",
                "finger1_base,finger2_base,finger3_middle",
                "--port",
            ])
            .arg(&hil.link)
            .arg("--calib")
            .arg(&nominal)
            .output()
            .unwrap();
        let out = String::from_utf8_lossy(&o.stdout);
        assert_eq!(
            o.status.success(),
            expect_ok,
            "{name}:\n{out}\n{}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert_eq!(out.lines().count(), 3, "{out}");
        if !expect_ok {
            let bad: Vec<&str> = out.lines().filter(|l| !l.contains(": ok")).collect();
            assert_eq!(bad.len(), 1, "{out}");
            assert!(
                bad[0].starts_with("finger2_base") && bad[0].contains("HITS SOMETHING"),
                "{out}"
            );
        }
    }
    for f in [nominal, truth_file] {
        let _ = std::fs::remove_file(f);
    }
}

/// `visa-calib excite` on `hil`'s claw, then `visa-calib sysid` on its log: sysid's printout
/// and the identified plant block.
fn excite_then_sysid(hil: &Hil, name: &str) -> (String, calib::PlantParams) {
    let calib_bin = binary("calib-tools", "visa-calib");
    let log = temp(&format!("{name}-excite.mcap"));
    let o = Command::new(&calib_bin)
        .args(["excite", "--yes", "--port"])
        .arg(&hil.link)
        .arg("--out")
        .arg(&log)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let identified = temp(&format!("{name}-identified.toml"));
    let o = Command::new(&calib_bin)
        .arg("sysid")
        .arg(&log)
        .arg("--out")
        .arg(&identified)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout).into_owned();
    let plant = Calibration::load(&identified).unwrap().plant.expect("a plant block");
    (text, plant)
}

/// System identification against a claw whose servo gain and valve damping are set away from
/// nominal (kp 1.4 instead of 2, valve damping 0.05 instead of 0.1): `excite` then `sysid`
/// recover both within 10 %; a runtime log alone (no coast-downs) still gives the gain.
#[test]
fn sysid_recovers_an_off_nominal_plant() {
    let _serial = one_at_a_time();
    let mut truth = Calibration::dclaw_default();
    truth.plant = Some(calib::PlantParams {
        kp: Some(1.4),
        valve_damping: Some(0.05),
        ..calib::PlantParams::default()
    });
    let truth_file = temp("sysid-truth.toml");
    truth.save(&truth_file).unwrap();
    let hil = Hil::dclaw("sysid", &["--pace", "--calib", truth_file.to_str().unwrap()]);
    let calib_bin = binary("calib-tools", "visa-calib");
    let (text, plant) = excite_then_sysid(&hil, "sysid");
    assert!(
        text.contains("fit error") && text.contains("valve hinge: damping"),
        "{text}"
    );
    let kp = plant.kp.unwrap();
    let damping = plant.valve_damping.unwrap();
    assert!((kp - 1.4).abs() < 0.14, "kp {kp}\n{text}");
    assert!((damping - 0.05).abs() < 0.005, "valve damping {damping}\n{text}");
    assert!(plant.time_constant.is_some_and(|t| t > 0.0 && t < 1.0), "{plant:?}");
    // This claw's servos act on a goal at once.
    assert!(plant.delay.is_some_and(|d| d < 0.02), "{plant:?}\n{text}");

    // A runtime log of a few episodes: the gain alone.
    let m = temp("sysid-policy.visa");
    random_policy(&m, 3, DType::F32);
    let logs = temp("sysid-runtime-logs");
    let o = Command::new(binary("visa-runtime", "visa-runtime"))
        .arg("--port")
        .arg(&hil.link)
        .arg("--model")
        .arg(&m)
        .args(["--episodes", "1", "--explore", "0.5", "--margin-ms", "20", "--log"])
        .arg(&logs)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let runtime_log = std::fs::read_dir(&logs).unwrap().next().unwrap().unwrap().path();
    let from_runtime = temp("sysid-from-runtime.toml");
    let o = Command::new(&calib_bin)
        .arg("sysid")
        .arg(&runtime_log)
        .arg("--out")
        .arg(&from_runtime)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("valve: not identified"));
    let plant = Calibration::load(&from_runtime).unwrap().plant.unwrap();
    let kp = plant.kp.unwrap();
    assert!((kp - 1.4).abs() < 0.14, "kp from a runtime log {kp}");
    assert_eq!(plant.valve_damping, None);
    // And the dead time: none on this claw.
    assert!(plant.delay.is_some_and(|d| d < 0.05), "{plant:?}");
    drop(hil);

    // A claw whose servos act on each goal 100 ms after it is written: sysid finds the dead
    // time, and with it the gain (read against the goal in force, not the one just written).
    let late = Hil::dclaw(
        "sysid-late",
        &[
            "--pace",
            "--calib",
            truth_file.to_str().unwrap(),
            "--drive",
            "latency=100ms",
        ],
    );
    let (text, plant) = excite_then_sysid(&late, "sysid-late");
    assert!(text.contains("dead time") && text.contains(" ms"), "{text}");
    let delay = plant.delay.expect("a dead time");
    assert!((0.08..=0.13).contains(&delay), "dead time {delay}\n{text}");
    let kp = plant.kp.unwrap();
    assert!((kp - 1.4).abs() < 0.14, "kp behind a dead time {kp}\n{text}");
}
