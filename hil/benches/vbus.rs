//! `cargo bench -p hil --bench vbus`: what one virtual claw costs the host.
//!
//! Prints figures; asserts nothing. Results: `hil/PERF.md`.

use std::hint::black_box;
use std::time::{Duration, Instant};

use calib::Calibration;
use dynamixel::bus::{Bus, BusConfig};
use dynamixel::{encode, Decoder};
use hil::serve::{serve, PtyLink};
use hil::{Injector, VirtualBus};

fn per_call(mut f: impl FnMut()) -> Duration {
    for _ in 0..100 {
        f();
    }
    let mut n = 0u32;
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(1) {
        f();
        n += 1;
    }
    t.elapsed() / n
}

fn main() {
    let calib = Calibration::dclaw_default();
    let ids = calib.ids();
    let mut bus = VirtualBus::dclaw(&calib, 1_000_000, Injector::none());
    let mut b = [0u8; 64];
    let req = encode::sync_read(&mut b, 126, 10, &ids).unwrap().to_vec();
    let mut d: Decoder = Decoder::new();
    let handle = per_call(|| {
        d.push(&req);
        let p = d.decode().unwrap().unwrap();
        black_box(bus.handle(&p, req.len()));
    });
    let tick = Duration::from_millis(100);
    let advance = per_call(|| bus.advance(black_box(tick)).expect("the plant stays finite"));
    println!("virtual D'Claw (10 servos, 0.5 ms physics step)");
    println!(
        "  answer one sync read of 10 × 10 bytes   {:>8.2} µs",
        handle.as_secs_f64() * 1e6
    );
    println!(
        "  advance 100 ms of plant time            {:>8.2} µs  ({:.0}× real time)",
        advance.as_secs_f64() * 1e6,
        tick.as_secs_f64() / advance.as_secs_f64()
    );

    // Round trip through `serve` on a pty, unpaced, with the real client.
    let link = std::env::temp_dir().join(format!("hil-bench-{}", std::process::id()));
    let pty = PtyLink::open(&link, 1_000_000).unwrap();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let server = {
        let stop = stop.clone();
        let calib = calib.clone();
        std::thread::spawn(move || {
            serve(
                &mut VirtualBus::dclaw(&calib, 1_000_000, Injector::none()),
                pty,
                false,
                &stop,
            )
        })
    };
    let transport = dynamixel::transport::SerialTransport::open(&link, 1_000_000).unwrap();
    let mut client = Bus::with_config(
        transport,
        BusConfig {
            margin: Duration::from_millis(50),
            ..BusConfig::default()
        },
    );
    let mut times = Vec::new();
    for _ in 0..500 {
        let t = Instant::now();
        client
            .sync_read(126, 10, &ids, |_, _, d| {
                black_box(d);
            })
            .unwrap();
        times.push(t.elapsed());
    }
    times.sort();
    println!(
        "  sync read of 10 through `hil serve` (pty, unpaced): median {:.0} µs, p99 {:.0} µs",
        times[times.len() / 2].as_secs_f64() * 1e6,
        times[times.len() * 99 / 100].as_secs_f64() * 1e6
    );
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    drop(client);
    let _ = server.join();
}
