//! Byte transports under the bus client: a serial port, or an in-memory pipe for tests and
//! the in-process HIL harness. Anything that can write bytes and read them against a deadline
//! can carry the protocol.

use std::collections::VecDeque;
use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// A half-duplex byte link to a Dynamixel bus.
///
/// Like `embedded-hal`'s serial traits, this is the seam between protocol and hardware: the
/// bus client is written once against it, and a pseudo-terminal, an in-memory pipe or a
/// virtual servo plugs in.
pub trait Transport {
    /// Writes every byte (handing them to the driver; they may still be on the wire).
    fn write_all(&mut self, bytes: &[u8]) -> io::Result<()>;

    /// Reads what is available into `buf`, waiting at most until `deadline`. `Ok(0)` means the
    /// deadline passed with nothing to read.
    fn read_until(&mut self, buf: &mut [u8], deadline: Instant) -> io::Result<usize>;

    /// Discards bytes received but not yet read, so that a late reply to an earlier request
    /// cannot be taken for the next one.
    fn clear_input(&mut self) -> io::Result<()>;

    /// Baud rate, for wire-time deadlines.
    fn baud_rate(&self) -> u32;

    /// Extra delay the link adds to every reply (a USB adapter's latency timer). Added to the
    /// response deadline.
    fn latency(&self) -> Duration {
        Duration::ZERO
    }
}

impl<T: Transport + ?Sized> Transport for Box<T> {
    fn write_all(&mut self, bytes: &[u8]) -> io::Result<()> {
        (**self).write_all(bytes)
    }
    fn read_until(&mut self, buf: &mut [u8], deadline: Instant) -> io::Result<usize> {
        (**self).read_until(buf, deadline)
    }
    fn clear_input(&mut self) -> io::Result<()> {
        (**self).clear_input()
    }
    fn baud_rate(&self) -> u32 {
        (**self).baud_rate()
    }
    fn latency(&self) -> Duration {
        (**self).latency()
    }
}

/// What happened to the FTDI latency timer when a port was opened.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LatencyTimer {
    /// Not a USB-serial device with a latency timer (a pseudo-terminal, an ACM device).
    NotApplicable,
    /// Already at `ms` milliseconds, which we accept as low.
    AlreadyLow {
        /// Current setting.
        ms: u32,
    },
    /// Lowered from `from_ms` to 1 ms.
    Lowered {
        /// Setting before.
        from_ms: u32,
    },
    /// Could not be lowered; every reply may wait up to `ms` milliseconds.
    Unchanged {
        /// Current setting.
        ms: u32,
        /// The sysfs file.
        path: PathBuf,
        /// Why the write failed.
        reason: String,
    },
}

impl LatencyTimer {
    /// The delay the timer adds to replies.
    pub fn latency(&self) -> Duration {
        match self {
            LatencyTimer::NotApplicable | LatencyTimer::Lowered { .. } => Duration::ZERO,
            LatencyTimer::AlreadyLow { ms } => Duration::from_millis(*ms as u64),
            LatencyTimer::Unchanged { ms, .. } => Duration::from_millis(*ms as u64),
        }
    }

    /// A message for the user when the timer could not be set, with the fix.
    pub fn warning(&self) -> Option<String> {
        match self {
            LatencyTimer::Unchanged { ms, path, reason } => Some(format!(
                "could not set the USB latency timer to 1 ms ({reason}); every reply may wait up to {ms} ms. \
                 Fix: `echo 1 | sudo tee {}` or a udev rule setting ATTR{{latency_timer}}=\"1\"",
                path.display()
            )),
            _ => None,
        }
    }
}

/// Lowers the latency timer of the USB-serial adapter behind `port` to 1 ms, best effort.
///
/// FTDI adapters (the U2D2 among them) batch received bytes for 16 ms by default, which
/// would add 16 ms to every reply. `sysfs` is normally `/sys/bus/usb-serial/devices`.
pub fn lower_latency_timer(port: &Path, sysfs: &Path) -> LatencyTimer {
    let Some(name) = std::fs::canonicalize(port)
        .ok()
        .and_then(|p| p.file_name().map(|n| n.to_owned()))
    else {
        return LatencyTimer::NotApplicable;
    };
    let path = sysfs.join(name).join("latency_timer");
    let Ok(current) = std::fs::read_to_string(&path) else {
        return LatencyTimer::NotApplicable;
    };
    let Ok(ms) = current.trim().parse::<u32>() else {
        return LatencyTimer::NotApplicable;
    };
    if ms <= 1 {
        return LatencyTimer::AlreadyLow { ms };
    }
    match std::fs::write(&path, "1") {
        Ok(()) => LatencyTimer::Lowered { from_ms: ms },
        Err(e) => LatencyTimer::Unchanged {
            ms,
            path,
            reason: e.to_string(),
        },
    }
}

/// A serial port (a USB adapter such as the U2D2, or a pseudo-terminal) through `serialport`.
pub struct SerialTransport {
    port: Box<dyn serialport::SerialPort>,
    /// The port's descriptor, where it is known (a port opened here, or a `TTYPort`): reads
    /// then wait for data with `poll` themselves, so a deadline that passes in silence costs
    /// no heap allocation (serialport reports its own read timeout as an `io::Error` with a
    /// message, which allocates, on exactly the fault path the control loop must ride out).
    #[cfg(unix)]
    fd: Option<std::os::fd::RawFd>,
    baud: u32,
    latency: LatencyTimer,
}

impl std::fmt::Debug for SerialTransport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SerialTransport")
            .field("port", &self.port.name())
            .field("baud", &self.baud)
            .field("latency", &self.latency)
            .finish()
    }
}

impl SerialTransport {
    /// Opens `path` at `baud`, 8N1, and tries to lower its USB latency timer.
    pub fn open(path: &Path, baud: u32) -> Result<SerialTransport, serialport::Error> {
        let builder = serialport::new(path.to_string_lossy(), baud).timeout(Duration::from_millis(10));
        #[cfg(unix)]
        let mut transport = SerialTransport::from_tty(builder.open_native()?, baud);
        #[cfg(not(unix))]
        let mut transport = SerialTransport::from_port(builder.open()?, baud);
        transport.latency = lower_latency_timer(path, Path::new("/sys/bus/usb-serial/devices"));
        Ok(transport)
    }

    /// Wraps an already open port. Its reads wait through serialport's own timeout, which
    /// allocates when it expires; prefer [`SerialTransport::from_tty`] where the port is one.
    pub fn from_port(port: Box<dyn serialport::SerialPort>, baud: u32) -> SerialTransport {
        SerialTransport {
            port,
            #[cfg(unix)]
            fd: None,
            baud,
            latency: LatencyTimer::NotApplicable,
        }
    }

    /// Wraps an open terminal (e.g. one end of `serialport::TTYPort::pair`), whose reads wait
    /// on its descriptor without allocating.
    #[cfg(unix)]
    pub fn from_tty(port: serialport::TTYPort, baud: u32) -> SerialTransport {
        use std::os::fd::AsRawFd;
        let fd = port.as_raw_fd();
        SerialTransport {
            fd: Some(fd),
            ..SerialTransport::from_port(Box::new(port), baud)
        }
    }

    /// What happened to the latency timer at open.
    pub fn latency_timer(&self) -> &LatencyTimer {
        &self.latency
    }
}

/// Waits up to `timeout` for `fd` to have input (or a hang-up, which the read that follows
/// reports). `false`: the time passed, or a signal interrupted the wait (the caller's loop
/// waits again until its deadline).
#[cfg(unix)]
fn readable(fd: std::os::fd::RawFd, timeout: Duration) -> io::Result<bool> {
    use nix::poll::{PollFd, PollFlags};
    let mut fds = [PollFd::new(fd, PollFlags::POLLIN)];
    // Nanoseconds where the system has ppoll; whole milliseconds, rounded up, elsewhere.
    #[cfg(any(target_os = "linux", target_os = "android", target_os = "freebsd"))]
    let n = nix::poll::ppoll(&mut fds, Some(timeout.into()), None);
    #[cfg(not(any(target_os = "linux", target_os = "android", target_os = "freebsd")))]
    let n = nix::poll::poll(
        &mut fds,
        timeout.as_micros().div_ceil(1000).min(i32::MAX as u128) as i32,
    );
    match n {
        Ok(0) | Err(nix::errno::Errno::EINTR) => Ok(false),
        Ok(_) => Ok(true),
        Err(e) => Err(io::Error::from(e)),
    }
}

impl Transport for SerialTransport {
    fn write_all(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.port.write_all(bytes)?;
        self.port.flush()
    }

    fn read_until(&mut self, buf: &mut [u8], deadline: Instant) -> io::Result<usize> {
        let now = Instant::now();
        if now >= deadline {
            return Ok(0);
        }
        #[cfg(unix)]
        if let Some(fd) = self.fd {
            if !readable(fd, deadline - now)? {
                return Ok(0);
            }
        }
        self.port.set_timeout(deadline - now).map_err(io::Error::from)?;
        match self.port.read(buf) {
            Ok(n) => Ok(n),
            Err(e) if e.kind() == io::ErrorKind::TimedOut => Ok(0),
            Err(e) => Err(e),
        }
    }

    fn clear_input(&mut self) -> io::Result<()> {
        self.port.clear(serialport::ClearBuffer::Input).map_err(io::Error::from)
    }

    fn baud_rate(&self) -> u32 {
        self.baud
    }

    fn latency(&self) -> Duration {
        self.latency.latency()
    }
}

#[derive(Debug, Default)]
struct Channel {
    bytes: Mutex<(VecDeque<u8>, bool)>,
    ready: Condvar,
}

/// One end of an in-memory, full-duplex byte pipe; see [`pipe`].
#[derive(Debug)]
pub struct PipeEnd {
    rx: Arc<Channel>,
    tx: Arc<Channel>,
    baud: u32,
}

/// A connected pair of in-memory transports: what one end writes, the other reads. Dropping
/// or [closing](PipeEnd::close) an end makes the other's reads fail like an unplugged cable.
pub fn pipe(baud: u32) -> (PipeEnd, PipeEnd) {
    let a = Arc::new(Channel::default());
    let b = Arc::new(Channel::default());
    (
        PipeEnd {
            rx: a.clone(),
            tx: b.clone(),
            baud,
        },
        PipeEnd { rx: b, tx: a, baud },
    )
}

impl PipeEnd {
    /// Disconnects both directions.
    pub fn close(&self) {
        for ch in [&self.rx, &self.tx] {
            if let Ok(mut g) = ch.bytes.lock() {
                g.1 = true;
            }
            ch.ready.notify_all();
        }
    }

    fn disconnected() -> io::Error {
        io::Error::new(io::ErrorKind::BrokenPipe, "the other end of the pipe is closed")
    }
}

impl Transport for PipeEnd {
    fn write_all(&mut self, bytes: &[u8]) -> io::Result<()> {
        let mut g = self.tx.bytes.lock().map_err(|_| Self::disconnected())?;
        if g.1 {
            return Err(Self::disconnected());
        }
        g.0.extend(bytes);
        self.tx.ready.notify_all();
        Ok(())
    }

    fn read_until(&mut self, buf: &mut [u8], deadline: Instant) -> io::Result<usize> {
        let mut g = self.rx.bytes.lock().map_err(|_| Self::disconnected())?;
        loop {
            if !g.0.is_empty() {
                let n = buf.len().min(g.0.len());
                for (dst, src) in buf.iter_mut().zip(g.0.drain(..n)) {
                    *dst = src;
                }
                return Ok(n);
            }
            if g.1 {
                return Err(Self::disconnected());
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(0);
            }
            g = self
                .rx
                .ready
                .wait_timeout(g, deadline - now)
                .map_err(|_| Self::disconnected())?
                .0;
        }
    }

    fn clear_input(&mut self) -> io::Result<()> {
        let mut g = self.rx.bytes.lock().map_err(|_| Self::disconnected())?;
        g.0.clear();
        Ok(())
    }

    fn baud_rate(&self) -> u32 {
        self.baud
    }
}

impl Drop for PipeEnd {
    fn drop(&mut self) {
        self.close();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pipe_carries_bytes_both_ways_and_times_out() {
        let (mut a, mut b) = pipe(1_000_000);
        a.write_all(&[1, 2, 3]).unwrap();
        let mut buf = [0u8; 8];
        let n = b
            .read_until(&mut buf, Instant::now() + Duration::from_millis(100))
            .unwrap();
        assert_eq!(&buf[..n], &[1, 2, 3]);
        b.write_all(&[9]).unwrap();
        assert_eq!(
            a.read_until(&mut buf, Instant::now() + Duration::from_millis(100))
                .unwrap(),
            1
        );
        let t = Instant::now();
        assert_eq!(a.read_until(&mut buf, t + Duration::from_millis(20)).unwrap(), 0);
        assert!(t.elapsed() >= Duration::from_millis(20));
        a.close();
        assert_eq!(
            b.read_until(&mut buf, Instant::now()).unwrap_err().kind(),
            io::ErrorKind::BrokenPipe
        );
    }

    #[test]
    fn latency_timer_via_fake_sysfs() {
        let dir = std::env::temp_dir().join(format!("dxl-latency-{}", std::process::id()));
        let dev = dir.join("dev");
        std::fs::create_dir_all(&dev).unwrap();
        let port = dev.join("ttyUSB7");
        std::fs::write(&port, "").unwrap();
        let sysfs = dir.join("sys");
        std::fs::create_dir_all(sysfs.join("ttyUSB7")).unwrap();
        let timer = sysfs.join("ttyUSB7").join("latency_timer");
        std::fs::write(&timer, "16\n").unwrap();
        assert_eq!(
            lower_latency_timer(&port, &sysfs),
            LatencyTimer::Lowered { from_ms: 16 }
        );
        assert_eq!(std::fs::read_to_string(&timer).unwrap(), "1");
        assert_eq!(lower_latency_timer(&port, &sysfs), LatencyTimer::AlreadyLow { ms: 1 });
        // Not a USB-serial device.
        let other = dev.join("pts3");
        std::fs::write(&other, "").unwrap();
        assert_eq!(lower_latency_timer(&other, &sysfs), LatencyTimer::NotApplicable);
        let unchanged = LatencyTimer::Unchanged {
            ms: 16,
            path: timer.clone(),
            reason: "Permission denied".into(),
        };
        assert!(unchanged.warning().unwrap().contains("16 ms"));
        assert_eq!(unchanged.latency(), Duration::from_millis(16));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
