//! Wire time: how long bytes take on the bus, so that response deadlines follow from the
//! request instead of a fixed padding.
//!
//! ROBOTIS's SDK waits `bytes × byte time + 2 × 16 ms + 2 ms` for every reply: 34 ms of padding
//! per missing servo, which is three control ticks at 100 Hz. A deadline from the bytes
//! themselves is exact on a low-latency adapter and still safe with a stated margin.

use core::time::Duration;

/// Bits per byte on the wire: start, 8 data bits, stop (8N1).
pub const BITS_PER_BYTE: u32 = 10;

/// Time for `bytes` bytes at `baud`.
pub fn wire_time(bytes: usize, baud: u32) -> Duration {
    let baud = baud.max(1) as u64;
    let bits = bytes as u64 * BITS_PER_BYTE as u64;
    Duration::from_nanos(bits * 1_000_000_000 / baud)
}

/// Return Delay Time register (address 9) in its 2 µs unit, as a duration.
pub fn return_delay(register: u8) -> Duration {
    Duration::from_micros(2 * register as u64)
}

/// Total bytes of a status packet carrying `params` parameter bytes (before any stuffing).
pub const fn status_len(params: usize) -> usize {
    crate::PREFIX_LEN + 1 + 1 + params + 2
}

/// Total bytes of the shared fast-read reply for segments of `data` bytes in all, from `n`
/// servos.
pub const fn fast_status_len(n: usize, data: usize) -> usize {
    crate::PREFIX_LEN + 1 + 4 * n + data
}

/// How long after a request is written to expect the last byte of its replies: the request's
/// own wire time, then for each replying servo its return delay and its reply's wire time,
/// then `margin` for the host's scheduler and USB adapter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Timing {
    /// Bus baud rate.
    pub baud: u32,
    /// The servos' configured Return Delay Time.
    pub return_delay: Duration,
    /// Added once per transaction.
    pub margin: Duration,
}

impl Timing {
    /// Deadline offset for a request of `request_bytes` answered by `replies` servos sending
    /// `reply_bytes` in all.
    pub fn response_window(&self, request_bytes: usize, replies: usize, reply_bytes: usize) -> Duration {
        wire_time(request_bytes + reply_bytes, self.baud) + self.return_delay * replies as u32 + self.margin
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wire_time_at_one_megabaud_is_ten_microseconds_a_byte() {
        assert_eq!(wire_time(1, 1_000_000), Duration::from_micros(10));
        assert_eq!(wire_time(100, 1_000_000), Duration::from_millis(1));
        assert_eq!(
            wire_time(11, 57_600),
            Duration::from_nanos(110 * 1_000_000_000 / 57_600)
        );
    }

    #[test]
    fn window_adds_each_part_once() {
        let t = Timing {
            baud: 1_000_000,
            return_delay: Duration::from_micros(4),
            margin: Duration::from_micros(500),
        };
        // Sync read of 10 servos × 10 bytes: request 7+1+4+10+2 = 24 bytes, replies 10 × 21 bytes.
        let request = 24;
        let replies = 10 * status_len(10);
        assert_eq!(status_len(10), 21);
        let w = t.response_window(request, 10, replies);
        assert_eq!(w, Duration::from_micros((24 + 210) * 10 + 40 + 500));
    }
}
