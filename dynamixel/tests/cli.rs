//! The `dxl` binary end to end: each documented command line against a scripted bus on a
//! pseudo-terminal, checking output, JSON and exit status.

mod common;

use std::process::{Command, Output};

use common::{claw_handler, Responder};
use dynamixel::transport::SerialTransport;
use serialport::SerialPort;

const CLAW: [u8; 10] = [10, 11, 12, 20, 21, 22, 30, 31, 32, 50];

/// A pty whose device side answers like the claw; returns the path `dxl` should open.
fn bus() -> (Responder, String) {
    let (master, slave) = serialport::TTYPort::pair().unwrap();
    let path = slave.name().unwrap();
    // Each dxl process opens (and locks) the slave itself.
    drop(slave);
    let r = Responder::spawn_persistent(SerialTransport::from_tty(master, 1_000_000), claw_handler(&CLAW));
    (r, path)
}

fn dxl(path: &str, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dxl"))
        .args(["--port", path, "--margin-ms", "100"])
        .args(args)
        .output()
        .unwrap()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn ping_read_write_reboot() {
    let (_r, path) = bus();
    let o = dxl(&path, &["ping", "10"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(stdout(&o).trim(), "servo 10: model 1040 (XH430-V350), firmware 45");

    let o = dxl(&path, &["ping", "21", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["model"], 1040);
    assert_eq!(v["model_name"], "XH430-V350");

    // Present Position of servo 21 is 2048 + 21 ticks: raw and radians.
    let o = dxl(&path, &["read", "21", "present_position"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let expect = format!(
        "servo 21 present_position = 2069 ({:.4} rad)",
        2069.0 * std::f64::consts::TAU / 4096.0
    );
    assert_eq!(stdout(&o).trim(), expect);

    // Present Current is -21 units; the model's 1.34 mA unit converts it.
    let o = dxl(&path, &["read", "21", "present_current", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["raw"], -21);
    assert_eq!(v["unit"], "mA");
    assert!((v["value"].as_f64().unwrap() + 21.0 * 1.34).abs() < 1e-3);

    let o = dxl(&path, &["read", "10", "126:10", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["length"], 10);
    assert_eq!(v["bytes"].as_array().unwrap().len(), 10);

    let o = dxl(&path, &["write", "10", "goal_position", "2000"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = dxl(&path, &["reboot", "10"]);
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn failures_are_one_line_and_non_zero() {
    let (_r, path) = bus();
    for (args, needle) in [
        (&["ping", "99"][..], "servo 99 did not answer"),
        (&["read", "99", "present_position"], "servo 99 did not answer"),
        (&["write", "11", "116:4", "5"], ""),
        (&["write", "11", "present_position", "5"], "read-only"),
        (&["write", "11", "led", "300"], "does not fit"),
        (&["read", "11", "nonsense"], "unknown register"),
        (&["read", "11", "600:4"], "data range error"),
    ] {
        let o = dxl(&path, args);
        if needle.is_empty() {
            assert!(o.status.success(), "{args:?}: {}", stderr(&o));
            continue;
        }
        assert_eq!(o.status.code(), Some(1), "{args:?}");
        let err = stderr(&o);
        assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}

#[test]
fn scan_finds_the_claw() {
    let (_r, path) = bus();
    let o = dxl(&path, &["scan", "--ids", "10-32", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let ids: Vec<u64> = v
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["id"].as_u64().unwrap())
        .collect();
    assert_eq!(ids, vec![10, 11, 12, 20, 21, 22, 30, 31, 32]);
    let o = dxl(&path, &["scan", "--ids", "48-52", "--sequential"]);
    assert!(stdout(&o).contains("XH430-V350"), "{}", stdout(&o));
    let o = dxl(&path, &["scan", "--ids", "1-5", "--sequential"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("no servo answered"));
}

#[test]
fn monitor_prints_a_table() {
    let (_r, path) = bus();
    let o = dxl(
        &path,
        &["monitor", "--ids", "10-12,50,99", "--rate", "50", "--count", "3"],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    assert_eq!(out.matches("dxl monitor").count(), 3);
    let last = out.rsplit("dxl monitor").next().unwrap();
    assert!(last.contains("no reply"), "{last}");
    assert!(last.contains("servo 99 did not answer"), "{last}");
    let row = last.lines().find(|l| l.trim_start().starts_with("50 ")).unwrap();
    let cols: Vec<&str> = row.split_whitespace().collect();
    let pos: f64 = cols[1].parse().unwrap();
    assert!((pos - 2098.0 * std::f64::consts::TAU / 4096.0).abs() < 1e-3, "{row}");
    assert_eq!(cols[4], "12.0", "{row}");
    assert_eq!(cols[5], "30", "{row}");
}
