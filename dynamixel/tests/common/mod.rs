//! A scripted responder for bus-client tests: it decodes each request with the crate's own
//! decoder and answers with whatever the test's handler encodes. (The faithful virtual servo
//! is the `hil` crate's job; this only plays back replies.)
#![allow(dead_code)]

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use dynamixel::table;
use dynamixel::transport::Transport;
use dynamixel::{encode, Decoder, ErrorNumber, Instruction, Packet, PacketWriter, StatusError, BROADCAST_ID};

/// Runs `handler` on every instruction packet arriving on `end`; the byte strings it returns
/// are written back in order, each after `delay`. Stops when the link closes or on drop.
pub struct Responder {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Responder {
    pub fn spawn<T, F>(end: T, delay: Duration, handler: F) -> Responder
    where
        T: Transport + Send + 'static,
        F: FnMut(Packet<'_>) -> Vec<Vec<u8>> + Send + 'static,
    {
        Self::start(end, delay, false, handler)
    }

    /// Like `spawn`, but keeps serving through link errors: the master side of a pty reads
    /// EIO while no client has the slave open, between one `dxl` process and the next.
    pub fn spawn_persistent<T, F>(end: T, handler: F) -> Responder
    where
        T: Transport + Send + 'static,
        F: FnMut(Packet<'_>) -> Vec<Vec<u8>> + Send + 'static,
    {
        Self::start(end, Duration::ZERO, true, handler)
    }

    fn start<T, F>(mut end: T, delay: Duration, persistent: bool, mut handler: F) -> Responder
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
                    Err(_) if persistent => {
                        std::thread::sleep(Duration::from_millis(1));
                        continue;
                    }
                    Err(_) => return,
                };
                d.commit(n);
                while let Some(r) = d.decode_with(|p| if p.status().is_none() { handler(p) } else { Vec::new() }) {
                    let Ok(replies) = r else { continue };
                    for reply in replies {
                        if !delay.is_zero() {
                            std::thread::sleep(delay);
                        }
                        if end.write_all(&reply).is_err() && !persistent {
                            return;
                        }
                    }
                }
            }
        });
        Responder {
            stop,
            thread: Some(thread),
        }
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
    present_block(id)[..10].try_into().unwrap()
}

/// Registers 126..147 of servo `id`: current −id, velocity 3·id, position 2048 + id,
/// trajectories 0, input voltage 12.0 V, temperature 30 + id % 10 °C.
pub fn present_block(id: u8) -> [u8; 21] {
    let mut b = [0u8; 21];
    b[0..2].copy_from_slice(&(-(id as i16)).to_le_bytes());
    b[2..6].copy_from_slice(&(id as i32 * 3).to_le_bytes());
    b[6..10].copy_from_slice(&(2048 + id as i32).to_le_bytes());
    b[18..20].copy_from_slice(&120u16.to_le_bytes());
    b[20] = 30 + id % 10;
    b
}

/// Answers like a bus of servos `ids` that hold `present_state(id)` at 126..136, model 1040,
/// and refuse writes to read-only registers. Servos not in `ids` stay silent.
pub fn claw_handler(ids: &'static [u8]) -> impl FnMut(Packet<'_>) -> Vec<Vec<u8>> + Send {
    move |p| {
        let params = p.params();
        let u16_at = |i: usize| u16::from_le_bytes([params[i], params[i + 1]]);
        let here = |id: u8| ids.contains(&id);
        match p.instruction() {
            Some(Instruction::Ping) if p.id() == BROADCAST_ID => ids
                .iter()
                .map(|&id| {
                    let mut b = [0u8; 32];
                    dynamixel::encode::ping_status(&mut b, id, StatusError::NONE, 1040, 45)
                        .unwrap()
                        .to_vec()
                })
                .collect(),
            Some(Instruction::Ping) if here(p.id()) => {
                let mut b = [0u8; 32];
                vec![
                    dynamixel::encode::ping_status(&mut b, p.id(), StatusError::NONE, 1040, 45)
                        .unwrap()
                        .to_vec(),
                ]
            }
            Some(Instruction::Read) if here(p.id()) => {
                let (addr, len) = (u16_at(0), u16_at(2));
                let state = present_state(p.id());
                if (126..136).contains(&addr) && addr + len <= 136 {
                    vec![status(
                        p.id(),
                        StatusError::NONE,
                        &state[(addr - 126) as usize..][..len as usize],
                    )]
                } else if addr == 70 {
                    // Hardware Error Status of an overheating servo 12: alert bit set.
                    let alert = p.id() == 12;
                    let hw = if alert { 0x04 } else { 0 };
                    vec![status(p.id(), StatusError::new(alert, None), &[hw])]
                } else {
                    vec![status(
                        p.id(),
                        StatusError::new(false, Some(ErrorNumber::DataRange)),
                        &[],
                    )]
                }
            }
            Some(Instruction::Write) if here(p.id()) => {
                let addr = u16_at(0);
                let err = match table::by_address(addr) {
                    Some(r) if r.access == table::Access::Read => Some(ErrorNumber::Access),
                    _ => None,
                };
                vec![status(p.id(), StatusError::new(false, err), &[])]
            }
            Some(
                Instruction::Reboot
                | Instruction::Action
                | Instruction::Clear
                | Instruction::FactoryReset
                | Instruction::RegWrite
                | Instruction::ControlTableBackup,
            ) if here(p.id()) => {
                vec![status(p.id(), StatusError::NONE, &[])]
            }
            Some(Instruction::SyncRead) => {
                let (addr, len) = (u16_at(0), u16_at(2) as usize);
                assert!(addr == 126 && len <= 21, "sync read of {addr}:{len}");
                params[4..]
                    .iter()
                    .filter(|&&id| here(id))
                    .map(|&id| status(id, StatusError::NONE, &present_block(id)[..len]))
                    .collect()
            }
            Some(Instruction::FastSyncRead) => {
                let len = u16_at(2) as usize;
                let req: Vec<u8> = params[4..].to_vec();
                if !req.iter().all(|&id| here(id)) {
                    return vec![];
                }
                let mut buf = [0u8; 512];
                let mut w = PacketWriter::fast_status(&mut buf, req.len(), req.len() * len);
                for (i, &id) in req.iter().enumerate() {
                    w.fast_segment(StatusError::NONE, id, &present_state(id)[..len], i + 1 == req.len());
                }
                vec![w.finish().unwrap().to_vec()]
            }
            Some(Instruction::BulkRead | Instruction::FastBulkRead) => {
                let entries: Vec<(u8, u16, usize)> = params
                    .chunks(5)
                    .map(|c| {
                        (
                            c[0],
                            u16::from_le_bytes([c[1], c[2]]),
                            u16::from_le_bytes([c[3], c[4]]) as usize,
                        )
                    })
                    .collect();
                let block = |id: u8, addr: u16, len: usize| present_state(id)[(addr - 126) as usize..][..len].to_vec();
                if p.instruction() == Some(Instruction::BulkRead) {
                    entries
                        .iter()
                        .filter(|e| here(e.0))
                        .map(|&(id, a, l)| status(id, StatusError::NONE, &block(id, a, l)))
                        .collect()
                } else {
                    let mut buf = [0u8; 512];
                    let total = entries.iter().map(|e| e.2).sum();
                    let mut w = PacketWriter::fast_status(&mut buf, entries.len(), total);
                    for (i, &(id, a, l)) in entries.iter().enumerate() {
                        w.fast_segment(StatusError::NONE, id, &block(id, a, l), i + 1 == entries.len());
                    }
                    vec![w.finish().unwrap().to_vec()]
                }
            }
            _ => vec![],
        }
    }
}
