//! Helpers for tests that run `hil serve` as a separate process, as users do.
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use dynamixel::bus::{Bus, BusConfig};
use dynamixel::transport::SerialTransport;

/// A running `hil serve`, stopped with SIGTERM on drop.
pub struct Server {
    pub child: Child,
    pub device: PathBuf,
    pub link: PathBuf,
}

/// A fresh link path under the temp directory.
pub fn link_path(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("hil-test-{}-{name}", std::process::id()))
}

impl Server {
    /// Starts `hil serve --link <tmp> ARGS` and waits for the device line.
    pub fn start(name: &str, args: &[&str]) -> Server {
        let link = link_path(name);
        let mut child = Command::new(env!("CARGO_BIN_EXE_hil"))
            .arg("serve")
            .arg("--link")
            .arg(&link)
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn hil serve");
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .expect("device line");
        let device = PathBuf::from(line.trim());
        assert!(
            device.starts_with("/dev/"),
            "first stdout line is the device path: {line:?}"
        );
        assert_eq!(
            std::fs::read_link(&link).unwrap(),
            device,
            "the link points at the device"
        );
        Server { child, device, link }
    }

    /// A client on the link whose deadlines ride out a loaded machine (the server shares the
    /// cores with the other tests); a test about deadlines builds its own bus.
    pub fn patient_bus(&self) -> Bus<SerialTransport> {
        let config = BusConfig {
            margin: Duration::from_millis(250),
            ..BusConfig::default()
        };
        Bus::with_config(
            SerialTransport::open(&self.link, 1_000_000).expect("open the link"),
            config,
        )
    }

    /// Sends SIGTERM and waits; returns whether it exited cleanly.
    pub fn stop(&mut self) -> bool {
        let _ = Command::new("kill")
            .arg("-TERM")
            .arg(self.child.id().to_string())
            .status();
        self.child.wait().map(|s| s.success()).unwrap_or(false)
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            self.stop();
        }
    }
}

/// The `dxl` binary from the `dynamixel` crate, built if this test run has not built it.
pub fn dxl() -> PathBuf {
    let path = Path::new(env!("CARGO_BIN_EXE_hil")).with_file_name("dxl");
    if !path.exists() {
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let ok = Command::new(cargo)
            .args(["build", "-p", "dynamixel", "--bin", "dxl"])
            .status()
            .expect("run cargo to build dxl")
            .success();
        assert!(ok && path.exists(), "could not build dxl at {}", path.display());
    }
    path
}
