//! A scripted responder for bus-client tests: it decodes each request with the crate's own
//! decoder and answers with whatever the test's handler encodes. (The faithful virtual servo
//! is the `hil` crate's job; this only plays back replies.)
#![allow(dead_code)]

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use dynamixel::transport::Transport;
use dynamixel::{encode, Decoder, Packet, StatusError};

/// Runs `handler` on every instruction packet arriving on `end`; the byte strings it returns
/// are written back in order, each after `delay`. Stops when the link closes or on drop.
pub struct Responder {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Responder {
    pub fn spawn<T, F>(mut end: T, delay: Duration, mut handler: F) -> Responder
    where
        T: Transport + Send + 'static,
        F: FnMut(Packet<'_>) -> Vec<Vec<u8>> + Send + 'static,
    {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            let mut d: Decoder = Decoder::new();
            while !flag.load(Ordering::Relaxed) {
                let n = match end.read_until(d.space(), Instant::now() + Duration::from_millis(20)) {
                    Ok(n) => n,
                    Err(_) => return,
                };
                d.commit(n);
                while let Some(r) = d.decode_with(|p| if p.status().is_none() { handler(p) } else { Vec::new() }) {
                    let Ok(replies) = r else { continue };
                    for reply in replies {
                        if !delay.is_zero() {
                            std::thread::sleep(delay);
                        }
                        if end.write_all(&reply).is_err() {
                            return;
                        }
                    }
                }
            }
        });
        Responder { stop, thread: Some(thread) }
    }
}

impl Drop for Responder {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A status reply.
pub fn status(id: u8, error: StatusError, params: &[u8]) -> Vec<u8> {
    let mut buf = [0u8; 512];
    encode::status(&mut buf, id, error, params).unwrap().to_vec()
}

/// The 10-byte present-state block (current, velocity, position) a servo `id` reports.
pub fn present_state(id: u8) -> [u8; 10] {
    let mut b = [0u8; 10];
    b[0..2].copy_from_slice(&(-(id as i16)).to_le_bytes());
    b[2..6].copy_from_slice(&(id as i32 * 3).to_le_bytes());
    b[6..10].copy_from_slice(&(2048 + id as i32).to_le_bytes());
    b
}
