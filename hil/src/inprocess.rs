//! A transport that talks straight to a [`VirtualBus`] in the same process.
//!
//! Plant time moves only when the test calls [`InProcess::advance`], so runs are
//! deterministic. Replies arrive at once unless pacing is on, except that injected delays are
//! always honoured in real time, so that a delayed reply really misses a client's deadline.

use std::collections::VecDeque;
use std::io;
use std::time::{Duration, Instant};

use dynamixel::transport::Transport;
use dynamixel::Decoder;

use crate::vbus::VirtualBus;

/// An in-process link to a virtual bus.
#[derive(Debug)]
pub struct InProcess {
    bus: VirtualBus,
    decoder: Decoder,
    inbox: VecDeque<u8>,
    in_flight: VecDeque<(Instant, Vec<u8>)>,
    pace: bool,
}

impl InProcess {
    /// A link to `bus`.
    pub fn new(bus: VirtualBus) -> InProcess {
        InProcess {
            bus,
            decoder: Decoder::new(),
            inbox: VecDeque::new(),
            in_flight: VecDeque::new(),
            pace: false,
        }
    }

    /// Holds each reply back until its wire-time due date, like a real bus.
    pub fn paced(mut self, pace: bool) -> InProcess {
        self.pace = pace;
        self
    }

    /// The bus.
    pub fn bus(&self) -> &VirtualBus {
        &self.bus
    }

    /// The bus, mutably.
    pub fn bus_mut(&mut self) -> &mut VirtualBus {
        &mut self.bus
    }

    /// Advances plant time; `Err` if the plant diverged.
    pub fn advance(&mut self, dt: Duration) -> Result<(), crate::vbus::PlantDiverged> {
        self.bus.advance(dt)
    }

    fn unplugged() -> io::Error {
        io::Error::new(
            io::ErrorKind::BrokenPipe,
            "the virtual adapter was unplugged (fault `hangup`)",
        )
    }
}

impl Transport for InProcess {
    fn write_all(&mut self, bytes: &[u8]) -> io::Result<()> {
        if self.bus.hung_up() {
            return Err(Self::unplugged());
        }
        let sent = Instant::now();
        let mut rest = bytes;
        while !rest.is_empty() {
            let n = self.decoder.push(rest);
            rest = &rest[n..];
            while let Some(found) = self.decoder.decode() {
                let replies = self.bus.answer(found);
                for r in replies {
                    let due = sent + if self.pace { r.after } else { r.fault_delay };
                    self.in_flight.push_back((due, r.bytes));
                }
            }
        }
        Ok(())
    }

    fn read_until(&mut self, buf: &mut [u8], deadline: Instant) -> io::Result<usize> {
        loop {
            if self.bus.hung_up() {
                return Err(Self::unplugged());
            }
            let now = Instant::now();
            while self.in_flight.front().is_some_and(|(due, _)| *due <= now) {
                let (_, bytes) = self.in_flight.pop_front().expect("checked");
                self.inbox.extend(bytes);
            }
            if !self.inbox.is_empty() {
                let n = buf.len().min(self.inbox.len());
                for (dst, src) in buf.iter_mut().zip(self.inbox.drain(..n)) {
                    *dst = src;
                }
                return Ok(n);
            }
            let wake = self.in_flight.front().map_or(deadline, |(due, _)| (*due).min(deadline));
            if wake <= now {
                return Ok(0);
            }
            std::thread::sleep(wake - now);
            if wake == deadline && self.in_flight.front().is_none_or(|(due, _)| *due > deadline) {
                return Ok(0);
            }
        }
    }

    fn clear_input(&mut self) -> io::Result<()> {
        // Replies still in flight will arrive later, as on a real bus.
        self.inbox.clear();
        Ok(())
    }

    fn baud_rate(&self) -> u32 {
        self.bus.baud()
    }
}
