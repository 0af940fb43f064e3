//! Real clients against `hil serve` over a pseudo-terminal: ROBOTIS's own Python SDK, and this
//! project's `dxl`, running the same scenarios.

mod common;

use std::process::Command;

use common::{dxl, Server};

/// CI installs `dynamixel-sdk` (see `.ci/run`); a machine without it fails here rather than
/// skipping, so that the conformance claim is always tested.
#[test]
fn robotis_python_sdk_accepts_the_virtual_servos() {
    for pace in [false, true] {
        let mut args = vec!["--robot", "servos", "--ids", "1-3"];
        if pace {
            args.push("--pace");
        }
        let mut server = Server::start(if pace { "sdk-paced" } else { "sdk" }, &args);
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/sdk_conformance.py");
        let out = Command::new("python3")
            .arg(script)
            .arg(&server.link)
            .output()
            .expect("run python3");
        let stdout = String::from_utf8_lossy(&out.stdout);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            !stderr.contains("ModuleNotFoundError"),
            "ROBOTIS's SDK is not installed: `python3 -m pip install dynamixel-sdk`\n{stderr}"
        );
        assert!(out.status.success(), "pace={pace}\n{stdout}\n{stderr}");
        assert!(stdout.contains("19 passed, 0 failed"), "{stdout}");
        assert!(server.stop(), "hil serve exits cleanly on SIGTERM");
        assert!(!server.link.exists(), "the link is removed on exit");
    }
}

fn run(link: &std::path::Path, args: &[&str]) -> (bool, String, String) {
    // A generous reply margin: CI machines are loaded, and this tests behaviour, not latency.
    let out = Command::new(dxl())
        .arg("--port")
        .arg(link)
        .args(["--margin-ms", "100"])
        .args(args)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn ok(link: &std::path::Path, args: &[&str]) -> String {
    let (success, stdout, stderr) = run(link, args);
    assert!(success, "dxl {args:?}: {stderr}");
    stdout
}

#[test]
fn dxl_passes_the_same_scenarios() {
    let server = Server::start("dxl", &["--robot", "servos", "--ids", "1-3", "--pace"]);
    let link = &server.link;
    assert!(ok(link, &["ping", "1"]).contains("model 1040 (XH430-V350)"));
    let scan = ok(link, &["scan", "--ids", "0-10", "--json"]);
    let v: serde_json::Value = serde_json::from_str(&scan).unwrap();
    assert_eq!(v.as_array().unwrap().len(), 3);

    assert_eq!(
        ok(link, &["read", "1", "operating_mode"]).trim(),
        "servo 1 operating_mode = 3"
    );
    assert!(ok(link, &["read", "1", "current_limit"]).starts_with("servo 1 current_limit = 689 ("));
    assert!(ok(link, &["read", "1", "max_position_limit"]).starts_with("servo 1 max_position_limit = 4095"));

    ok(link, &["write", "2", "led", "1"]);
    assert_eq!(ok(link, &["read", "2", "led"]).trim(), "servo 2 led = 1");
    ok(link, &["write", "2", "position_p_gain", "640"]);
    assert_eq!(ok(link, &["read", "2", "84:2"]).trim(), "servo 2 position_p_gain = 640");
    ok(link, &["write", "2", "goal_position", "2500"]);
    assert!(ok(link, &["read", "2", "goal_position"]).starts_with("servo 2 goal_position = 2500 ("));

    let (success, _, stderr) = run(link, &["write", "1", "led", "2"]);
    assert!(
        !success && stderr.contains("servo 1 answered: data range error"),
        "{stderr}"
    );
    let (success, _, stderr) = run(link, &["write", "1", "116:4", "5000"]);
    assert!(!success && stderr.contains("data limit error"), "{stderr}");

    ok(link, &["sync-write", "goal_position", "1=1000", "2=2000", "3=3000"]);
    for fast in [false, true] {
        let mut args = vec!["sync-read", "goal_position", "--ids", "1-3", "--json"];
        if fast {
            args.push("--fast");
        }
        let v: serde_json::Value = serde_json::from_str(&ok(link, &args)).unwrap();
        let raws: Vec<i64> = v
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["raw"].as_i64().unwrap())
            .collect();
        assert_eq!(raws, vec![1000, 2000, 3000], "fast={fast}");
    }
    ok(link, &["bulk-write", "1:led=1", "3:position_p_gain=700"]);
    for fast in [false, true] {
        let mut args = vec!["bulk-read", "1:led", "2:goal_position", "3:position_p_gain", "--json"];
        if fast {
            args.push("--fast");
        }
        let v: serde_json::Value = serde_json::from_str(&ok(link, &args)).unwrap();
        let raws: Vec<i64> = v
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["raw"].as_i64().unwrap())
            .collect();
        assert_eq!(raws, vec![1, 2000, 700], "fast={fast}");
    }
    ok(link, &["reboot", "1"]);
    assert_eq!(ok(link, &["read", "1", "led"]).trim(), "servo 1 led = 0");
    let (success, _, stderr) = run(link, &["ping", "9"]);
    assert!(
        !success && stderr.trim().lines().count() == 1 && stderr.contains("servo 9 did not answer"),
        "{stderr}"
    );
}

#[test]
fn serve_refuses_bad_invocations() {
    let hil = env!("CARGO_BIN_EXE_hil");
    let link = common::link_path("occupied");
    std::fs::write(&link, "not a link").unwrap();
    let out = Command::new(hil)
        .args(["serve", "--robot", "dclaw", "--link"])
        .arg(&link)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("is not a symlink; refusing to replace it"));
    assert_eq!(std::fs::read_to_string(&link).unwrap(), "not a link");
    std::fs::remove_file(&link).unwrap();
    for (args, needle) in [
        (&["--robot", "dclaw", "--ids", "1"][..], "--ids is for --robot servos"),
        (&["--robot", "servos"], "--robot servos needs --ids"),
        (
            &["--robot", "servos", "--ids", "1", "--model", "7"],
            "unknown model number 7",
        ),
        (&["--robot", "dclaw", "--faults", "drop=3"], "outside [0, 1]"),
    ] {
        let out = Command::new(hil)
            .args(["serve", "--link"])
            .arg(&link)
            .args(args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(needle), "{args:?}: {err}");
        assert!(!link.exists());
    }
}
