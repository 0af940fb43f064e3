//! Helpers for the cross-crate end-to-end tests: the workspace's binaries, a HIL server
//! process, and a policy model file.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use visa_runtime::contract::ActionTransform;
use visa_runtime::export::{write_model, DenseF32, ExportMeta};
use visa_runtime::model::{Activation, DType};

/// The workspace's target directory for this build profile.
fn target_dir() -> PathBuf {
    // This test binary lives in target/<profile>/deps/.
    let exe = std::env::current_exe().expect("test binary path");
    exe.parent()
        .and_then(Path::parent)
        .expect("target/<profile>")
        .to_path_buf()
}

/// Path of workspace binary `name` from package `package`, built once per test process
/// (cargo builds only the tested package's own binaries).
pub fn binary(package: &str, name: &str) -> PathBuf {
    static BUILT: std::sync::Mutex<Vec<String>> = std::sync::Mutex::new(Vec::new());
    let path = target_dir().join(name);
    let mut built = BUILT.lock().unwrap_or_else(|e| e.into_inner());
    if built.iter().any(|b| b == name) {
        return path;
    }
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let release = target_dir().file_name().is_some_and(|n| n == "release");
    let mut cmd = Command::new(cargo);
    cmd.args(["build", "-q", "-p", package, "--bin", name]);
    if release {
        cmd.arg("--release");
    }
    // Always ask cargo: it is a no-op when up to date, and never runs a stale binary.
    let ok = cmd.status().expect("run cargo").success();
    assert!(ok && path.exists(), "could not build {name} at {}", path.display());
    built.push(name.to_string());
    path
}

/// Held by tests of one binary that must not run side by side: a paced HIL session keeps
/// real-time deadlines (a sync read answered within ~27 ms), and on a 2-core machine the
/// other tests' simulators and servers can starve it past three retries. A poisoned lock
/// (a failed test) still serialises the rest.
pub fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// A unique temporary path.
pub fn temp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("visa-e2e-{}-{name}", std::process::id()))
}

/// A running `hil serve`, stopped with SIGTERM on drop.
pub struct Hil {
    /// The process.
    pub child: Child,
    /// The link clients open.
    pub link: PathBuf,
}

impl Hil {
    /// `hil serve --robot dclaw --link <tmp> ARGS`, once its device line is printed.
    pub fn dclaw(name: &str, args: &[&str]) -> Hil {
        let link = temp(&format!("{name}.pty"));
        let mut child = Command::new(binary("hil", "hil"))
            .args(["serve", "--robot", "dclaw", "--link"])
            .arg(&link)
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("spawn hil");
        let mut line = String::new();
        BufReader::new(child.stdout.take().expect("stdout"))
            .read_line(&mut line)
            .expect("device line");
        assert!(line.starts_with("/dev/"), "hil printed {line:?}");
        Hil { child, link }
    }

    /// A client on the link whose deadlines ride out a loaded machine (the server shares the
    /// cores with the other tests); a test about deadlines builds its own bus.
    pub fn patient_bus(&self) -> dynamixel::bus::Bus<dynamixel::transport::SerialTransport> {
        let config = dynamixel::bus::BusConfig {
            margin: std::time::Duration::from_millis(250),
            ..Default::default()
        };
        let transport = dynamixel::transport::SerialTransport::open(&self.link, 1_000_000).expect("open the link");
        dynamixel::bus::Bus::with_config(transport, config)
    }
}

impl Drop for Hil {
    fn drop(&mut self) {
        let _ = Command::new("kill")
            .arg("-TERM")
            .arg(self.child.id().to_string())
            .status();
        let _ = self.child.wait();
    }
}

/// A paced virtual D'Claw served on a pseudo-terminal by a thread of this process; stopped
/// on drop.
pub struct InThreadHil {
    /// The link clients open.
    pub link: PathBuf,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl InThreadHil {
    /// Serves ROBEL's claw at 1 Mbaud, paced, on a fresh link named after `name`.
    pub fn dclaw(name: &str) -> InThreadHil {
        InThreadHil::dclaw_with_faults(name, hil::Injector::none())
    }

    /// The same claw with `faults` injected (`hil`'s fault spec, e.g. `drop=0.5/50`).
    pub fn dclaw_with_faults(name: &str, faults: hil::Injector) -> InThreadHil {
        let link = temp(&format!("{name}.pty"));
        let pty = hil::serve::PtyLink::open(&link, 1_000_000).expect("open a pty");
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            let calib = calib::Calibration::dclaw_default();
            let mut bus = hil::VirtualBus::dclaw(&calib, 1_000_000, faults);
            if let Err(e) = hil::serve::serve(&mut bus, pty, true, &flag) {
                eprintln!("in-thread hil: {e}");
            }
        });
        InThreadHil {
            link,
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for InThreadHil {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A 22-256-256-18 actor with random weights (small output weights, so that its actions
/// are moderate), written as a model file.
pub fn random_policy(path: &Path, seed: u64, dtype: DType) {
    random_policy_with(path, seed, dtype, &[256, 256]);
}

/// [`random_policy`] with the given hidden widths (the main job's actor has three).
pub fn random_policy_with(path: &Path, seed: u64, dtype: DType, hidden: &[usize]) {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut layer = |i: usize, o: usize, act: Activation, scale: f32| DenseF32 {
        inputs: i,
        outputs: o,
        weights: (0..i * o)
            .map(|_| rng.random_range(-1.0..1.0) * scale / (i as f32).sqrt())
            .collect(),
        bias: vec![0.0; o],
        activation: act,
    };
    let mut widths = vec![22];
    widths.extend(hidden);
    let mut layers: Vec<DenseF32> = widths
        .windows(2)
        .map(|w| layer(w[0], w[1], Activation::Relu, 1.0))
        .collect();
    layers.push(layer(
        *widths.last().expect("the input width"),
        18,
        Activation::Linear,
        0.5,
    ));
    std::fs::write(path, write_model(&turn_meta(), &layers, dtype).expect("serialise")).expect("write model");
}

/// A Turn model's metadata: 10 Hz, 40 steps, the absolute input, no normalisation, ROBEL's
/// action transform.
pub fn turn_meta() -> ExportMeta {
    ExportMeta {
        task: "dclaw-turn-uniform".into(),
        control_rate_hz: 10.0,
        episode_len: 40,
        input_mean: vec![0.0; 22],
        input_std: vec![1.0; 22],
        action: ActionTransform::dclaw(),
    }
}

/// A paced virtual D'Claw in this process whose plant runs in real time, shared with the test
/// so that it can look at the servos after the client has gone (even after a failed start-up
/// or a panic), with an optional filter that swallows requests (a servo that stops answering
/// one kind of request, exactly when the test wants).
#[derive(Clone)]
pub struct LiveClaw {
    inner: std::sync::Arc<std::sync::Mutex<LiveInner>>,
}

/// Decides whether a request is swallowed.
type Swallow = Box<dyn FnMut(&dynamixel::Packet<'_>) -> bool + Send>;

struct LiveInner {
    link: hil::InProcess,
    last: std::time::Instant,
    swallow: Option<Swallow>,
}

impl LiveClaw {
    /// ROBEL's claw with `calib`, no faults.
    pub fn dclaw(calib: &calib::Calibration) -> LiveClaw {
        let bus = hil::VirtualBus::dclaw(calib, 1_000_000, hil::Injector::none());
        LiveClaw {
            inner: std::sync::Arc::new(std::sync::Mutex::new(LiveInner {
                link: hil::InProcess::new(bus).paced(true),
                last: std::time::Instant::now(),
                swallow: None,
            })),
        }
    }

    /// Requests for which `f` returns true never reach the servos (no reply).
    pub fn swallow(&self, f: impl FnMut(&dynamixel::Packet<'_>) -> bool + Send + 'static) {
        self.lock().swallow = Some(Box::new(f));
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, LiveInner> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Looks at the virtual bus (plant time brought up to now first).
    pub fn with_bus<R>(&self, f: impl FnOnce(&hil::VirtualBus) -> R) -> R {
        let mut g = self.lock();
        g.catch_up();
        f(g.link.bus())
    }
}

impl LiveInner {
    fn catch_up(&mut self) {
        let now = std::time::Instant::now();
        self.link
            .advance(now - self.last)
            .expect("the virtual claw's plant stays finite");
        self.last = now;
    }
}

impl dynamixel::transport::Transport for LiveClaw {
    fn write_all(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        let mut g = self.lock();
        g.catch_up();
        if let Some(f) = g.swallow.as_mut() {
            let mut d: dynamixel::Decoder = dynamixel::Decoder::new();
            d.push(bytes);
            if let Some(Ok(p)) = d.decode() {
                if f(&p) {
                    return Ok(());
                }
            }
        }
        g.link.write_all(bytes)
    }

    fn read_until(&mut self, buf: &mut [u8], deadline: std::time::Instant) -> std::io::Result<usize> {
        // Poll in short slices so that the plant keeps moving while the client waits.
        loop {
            let mut g = self.lock();
            g.catch_up();
            let slice = (std::time::Instant::now() + std::time::Duration::from_micros(500)).min(deadline);
            let n = g.link.read_until(buf, slice)?;
            if n > 0 || slice >= deadline {
                return Ok(n);
            }
        }
    }

    fn clear_input(&mut self) -> std::io::Result<()> {
        self.lock().link.clear_input()
    }

    fn baud_rate(&self) -> u32 {
        self.lock().link.baud_rate()
    }
}
