//! `cargo bench -p dynamixel --bench codec`: CPU cost of one D'Claw bus cycle, and the time a
//! sync read takes over a pseudo-terminal against a responder paced like a 1 Mbaud bus.
//!
//! Prints figures; asserts nothing. Method and results: `dynamixel/PERF.md`.

use std::hint::black_box;
use std::time::{Duration, Instant};

use dynamixel::bus::{Bus, BusConfig};
use dynamixel::timing::{self, wire_time};
use dynamixel::transport::{SerialTransport, Transport};
use dynamixel::{encode, Decoder, Instruction, StatusError};

const IDS: [u8; 10] = [10, 11, 12, 20, 21, 22, 30, 31, 32, 50];

fn state(id: u8) -> [u8; 10] {
    let mut b = [0u8; 10];
    b[6..10].copy_from_slice(&(2048 + id as i32).to_le_bytes());
    b
}

/// Runs `f` in batches until a second has passed; returns nanoseconds per call.
fn per_call(mut f: impl FnMut()) -> f64 {
    for _ in 0..10_000 {
        f();
    }
    let mut n = 0u64;
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(1) {
        for _ in 0..10_000 {
            f();
        }
        n += 10_000;
    }
    t.elapsed().as_nanos() as f64 / n as f64
}

fn main() {
    let goals: [[u8; 4]; 10] = core::array::from_fn(|i| (1000 + 10 * i as i32).to_le_bytes());
    let mut tx = [0u8; 128];
    let encode_ns = per_call(|| {
        let p = encode::sync_write(
            black_box(&mut tx),
            116,
            4,
            IDS.iter().copied().zip(goals.iter().map(|g| &g[..])),
        )
        .unwrap();
        black_box(p);
    });

    let mut wire = Vec::new();
    for &id in &IDS {
        let mut b = [0u8; 32];
        wire.extend_from_slice(encode::status(&mut b, id, StatusError::NONE, &state(id)).unwrap());
    }
    let mut decoder: Decoder<512> = Decoder::new();
    let decode_ns = per_call(|| {
        decoder.push(black_box(&wire));
        let mut sum = 0i32;
        while let Some(Ok(p)) = decoder.decode() {
            let d = p.params();
            sum = sum.wrapping_add(i32::from_le_bytes([d[6], d[7], d[8], d[9]]));
        }
        black_box(sum);
    });
    println!("codec (one D'Claw cycle, 10 servos)");
    println!(
        "  encode sync write of 10 goal positions  {:>8.0} ns  ({} bytes)",
        encode_ns,
        7 + 1 + 4 + 50 + 2
    );
    println!(
        "  decode sync read of 10 × 10-byte replies {:>7.0} ns  ({} bytes)",
        decode_ns,
        wire.len()
    );
    println!(
        "  encode + decode                          {:>7.0} ns  (target < 2000 ns)",
        encode_ns + decode_ns
    );

    paced_pty(0);
    paced_pty(250);
}

/// A sync read of 10 servos × 10 bytes over a pty, against a responder that releases each
/// reply when a real 1 Mbaud bus would have finished sending it.
fn paced_pty(return_delay_register: u8) {
    const BAUD: u32 = 1_000_000;
    let return_delay = timing::return_delay(return_delay_register);
    let (master, slave) = serialport::TTYPort::pair().expect("pty pair");
    let mut device = SerialTransport::from_tty(master, BAUD);
    let responder = std::thread::spawn(move || {
        let mut d: Decoder = Decoder::new();
        let mut out = Vec::new();
        loop {
            let n = match device.read_until(d.space(), Instant::now() + Duration::from_millis(200)) {
                Ok(0) | Err(_) => return,
                Ok(n) => n,
            };
            let arrived = Instant::now();
            d.commit(n);
            while let Some(Ok(p)) = d.decode() {
                if p.instruction() != Some(Instruction::SyncRead) {
                    continue;
                }
                // The request takes its wire time to arrive; each servo then waits its return
                // delay and sends its reply, one after another.
                let mut due = arrived + wire_time(7 + 1 + p.params().len() + 2, BAUD);
                out.clear();
                for &id in &p.params()[4..] {
                    let mut b = [0u8; 32];
                    let r = encode::status(&mut b, id, StatusError::NONE, &state(id)).unwrap();
                    due += return_delay + wire_time(r.len(), BAUD);
                    out.push((due, r.to_vec()));
                }
            }
            for (due, bytes) in &out {
                while Instant::now() < *due {
                    std::hint::spin_loop();
                }
                if device.write_all(bytes).is_err() {
                    return;
                }
            }
        }
    });
    let config = BusConfig {
        return_delay,
        margin: Duration::from_millis(20),
        status_return_level: 2,
    };
    let mut bus = Bus::with_config(SerialTransport::from_tty(slave, BAUD), config);
    let request = 7 + 1 + 4 + IDS.len() + 2;
    let replies = IDS.len() * timing::status_len(10);
    let bound = wire_time(request + replies, BAUD) + return_delay * IDS.len() as u32;
    let mut times = Vec::new();
    for _ in 0..300 {
        let t = Instant::now();
        bus.sync_read(126, 10, &IDS, |_, _, d| {
            black_box(d);
        })
        .expect("sync read");
        times.push(t.elapsed());
    }
    times.sort();
    let pct = |q: f64| times[((times.len() - 1) as f64 * q) as usize];
    println!(
        "sync read, 10 servos × 10 bytes, pty paced at 1 Mbaud, Return Delay Time {} µs",
        return_delay.as_micros()
    );
    println!(
        "  wire + return delay {:>7.0} µs | measured median {:>7.0} µs, p99 {:>7.0} µs | ROBOTIS SDK timeout per missing reply: 34 ms",
        bound.as_secs_f64() * 1e6,
        pct(0.5).as_secs_f64() * 1e6,
        pct(0.99).as_secs_f64() * 1e6,
    );
    drop(bus);
    let _ = responder.join();
}
