//! `cargo bench -p visa-e2e --bench runtime`: the controller's figures against the HIL claw.
//!
//! 1. policy inference per tick (the 22-256-256-18 and the main job's 22-256-256-256-18 actors),
//!    median and p99;
//! 2. the bus time of one read-infer-write cycle at 1 Mbaud, the harness pacing every reply at
//!    wire speed, against the bound computed from the bytes sent and received; and apart, the
//!    once-a-second health ticks, which add two fast sync reads;
//! 3. loop jitter (tick start lateness) at 100 Hz over a 4 s episode.
//!
//! Prints figures; asserts nothing. Results: `visa-runtime/PERF.md`.

use std::hint::black_box;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use calib::Calibration;
use dynamixel::timing::{fast_status_len, wire_time};
use dynamixel::transport::SerialTransport;
use visa_e2e::{random_policy, random_policy_with, temp, InThreadHil};
use visa_runtime::controller::{Config, Controller, GoalMode, RunReport};
use visa_runtime::model::{DType, Policy, Sampling, Scratch};

fn pct(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Median and p99 of one deterministic inference, in µs.
fn inference_times(hidden: &[usize]) -> (usize, f64, f64) {
    let model = temp("bench-infer.visa");
    random_policy_with(&model, 3, DType::F32, hidden);
    let bytes = std::fs::read(&model).unwrap();
    let mut storage = vec![0f32; bytes.len() + 1024];
    let policy = Policy::load(&bytes, &mut storage).unwrap();
    let mut scratch = Scratch::default();
    let (state, goal) = ([0.1f32; 20], [1.0f32, 0.0]);
    for _ in 0..2000 {
        black_box(policy.act(&state, &goal, &mut scratch, Sampling::Deterministic));
    }
    let mut t: Vec<f64> = (0..20_000)
        .map(|_| {
            let s = Instant::now();
            black_box(policy.act(black_box(&state), &goal, &mut scratch, Sampling::Deterministic));
            s.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    (policy.parameters(), pct(&mut t, 0.5), pct(&mut t, 0.99))
}

fn main() {
    // 1. Inference: the paper's 256×256 actor and the main job's 256×256×256 one.
    for hidden in [&[256, 256][..], &[256, 256, 256]] {
        let (params, median, p99) = inference_times(hidden);
        let shape: Vec<String> = hidden.iter().map(|w| w.to_string()).collect();
        println!(
            "inference, 22-{}-18 actor ({params} parameters): median {median:.1} µs, p99 {p99:.1} µs (target p99 <= 20 µs)",
            shape.join("-")
        );
    }
    let model = temp("bench.visa");
    random_policy(&model, 3, DType::F32);
    let bytes = std::fs::read(&model).unwrap();
    let mut storage = vec![0f32; bytes.len() + 1024];
    let policy = Policy::load(&bytes, &mut storage).unwrap();

    // A paced HIL claw on a pty, in this process.
    let hil = InThreadHil::dclaw("bench");
    let link = hil.link.clone();
    let no_signal = AtomicBool::new(false);

    // 2. Bus cycle at 10 Hz.
    let config = Config {
        rate_hz: 10.0,
        goal: GoalMode::Fixed(1.0),
        ..Config::default()
    };
    let transport = SerialTransport::open(&link, 1_000_000).unwrap();
    let mut c = Controller::start(
        transport,
        Calibration::dclaw_default(),
        &policy,
        config,
        None,
        &no_signal,
    )
    .unwrap();
    let mut ep = c.begin_episode(0).unwrap();
    let mut report = RunReport {
        lateness_us: Vec::with_capacity(512),
        ..RunReport::default()
    };
    let write_bytes = 7 + 1 + 4 + 9 * 5 + 2;
    let read_bytes = (7 + 1 + 4 + 10 + 2) + fast_status_len(10, 100);
    let bound = wire_time(read_bytes + write_bytes, 1_000_000).as_secs_f64() * 1e6;
    let write_wire = wire_time(write_bytes, 1_000_000).as_secs_f64() * 1e6;
    let (mut cycles, mut health_cycles) = (Vec::new(), Vec::new());
    for k in 0..300 {
        let s = Instant::now();
        c.tick(&mut ep, Duration::ZERO, &mut report).unwrap();
        // The bus is busy until the sync write's bytes are out.
        let cycle = s.elapsed().as_secs_f64() * 1e6 + write_wire;
        // Every rate-th tick also reads temperatures, voltages and the bus watchdogs (two
        // fast sync reads more): timed apart, since the bound below is the plain cycle's.
        if (k + 1) % 10 != 0 {
            cycles.push(cycle);
        } else {
            health_cycles.push(cycle);
        }
        std::thread::sleep(Duration::from_millis(3));
    }
    let (med, p99) = (pct(&mut cycles, 0.5), pct(&mut cycles, 0.99));
    println!(
        "read-infer-write cycle, 10 servos, fast sync read + sync write, paced 1 Mbaud: median {med:.0} µs, p99 {p99:.0} µs; \
         wire-time bound {bound:.0} µs ({read_bytes} + {write_bytes} bytes); median/bound {:.2} (target <= 1.25)",
        med / bound
    );
    let (hmed, hp99) = (pct(&mut health_cycles, 0.5), pct(&mut health_cycles, 0.99));
    println!(
        "health ticks (one in ten at 10 Hz: the cycle plus a fast sync read of voltage and temperature and one of the watchdogs), {} of them: median {hmed:.0} µs, p99 {hp99:.0} µs",
        health_cycles.len()
    );
    c.shutdown().expect("torque off");
    drop(c);

    // 3. Jitter at 100 Hz.
    let config = Config {
        rate_hz: 100.0,
        episode_len: 400,
        goal: GoalMode::Fixed(1.0),
        ..Config::default()
    };
    let transport = SerialTransport::open(&link, 1_000_000).unwrap();
    let mut c = Controller::start(
        transport,
        Calibration::dclaw_default(),
        &policy,
        config,
        None,
        &no_signal,
    )
    .unwrap();
    let r = c.run().unwrap();
    c.shutdown().expect("torque off");
    let mut late: Vec<f64> = r.lateness_us.iter().map(|&x| x as f64).collect();
    println!(
        "100 Hz loop, {} ticks: start lateness median {:.0} µs, p99 {:.0} µs, max {:.0} µs, {} overruns (target p99 <= 1000 µs)",
        late.len(),
        pct(&mut late, 0.5),
        pct(&mut late, 0.99),
        pct(&mut late, 1.0),
        r.overruns
    );
    let rss = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("VmRSS")).map(|l| l.to_string()))
        .unwrap_or_default();
    println!("this benchmark process (controller and HIL together): {rss}");
    drop(c);
    drop(hil);
}
