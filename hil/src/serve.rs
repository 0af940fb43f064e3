//! `hil serve`: a virtual bus behind a pseudo-terminal, stepped in real time.
//!
//! The pty's slave side is what clients open (through the symlink), exactly as they would
//! open `/dev/ttyUSB0`; we hold the master. While no client has the slave open the master
//! reads fail, and the plant keeps moving regardless.

use std::collections::VecDeque;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use dynamixel::Decoder;
use serialport::SerialPort;

use crate::vbus::{PlantDiverged, VirtualBus};

/// How long a reply may wait for room in the pseudo-terminal before it is given up.
const WRITE_TIMEOUT: Duration = Duration::from_millis(100);

/// Why the server could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// No pseudo-terminal could be opened.
    #[error("cannot open a pseudo-terminal: {0}")]
    Pty(#[from] serialport::Error),
    /// The link path exists and is not a symlink, so we will not replace it.
    #[error("{0} exists and is not a symlink; refusing to replace it")]
    LinkOccupied(PathBuf),
    /// The link points at a pseudo-terminal that still exists: another server is using it.
    #[error("{link} points at {target}, which is still open (another `hil serve`?); stop it or choose another --link")]
    LinkInUse {
        /// The link path.
        link: PathBuf,
        /// Where it points.
        target: PathBuf,
    },
    /// The link could not be made.
    #[error("cannot create the link {path}: {source}")]
    Link {
        /// The link path.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
}

/// A running pseudo-terminal and its link.
#[derive(Debug)]
pub struct PtyLink {
    master: serialport::TTYPort,
    device: PathBuf,
    link: PathBuf,
}

impl PtyLink {
    /// Opens a pty and symlinks its device at `link`, replacing a stale symlink (one whose
    /// pseudo-terminal is gone) but never a live server's.
    pub fn open(link: &Path, baud: u32) -> Result<PtyLink, ServeError> {
        if let Ok(target) = std::fs::read_link(link) {
            if target.exists() {
                return Err(ServeError::LinkInUse {
                    link: link.to_path_buf(),
                    target,
                });
            }
        }
        let (mut master, slave) = serialport::TTYPort::pair()?;
        let device = PathBuf::from(slave.name().unwrap_or_default());
        // Clients open (and lock) the slave themselves.
        drop(slave);
        let _ = master.set_baud_rate(baud);
        match std::fs::symlink_metadata(link) {
            Ok(m) if m.file_type().is_symlink() => {
                let _ = std::fs::remove_file(link);
            }
            Ok(_) => return Err(ServeError::LinkOccupied(link.to_path_buf())),
            Err(_) => {}
        }
        std::os::unix::fs::symlink(&device, link).map_err(|source| ServeError::Link {
            path: link.to_path_buf(),
            source,
        })?;
        Ok(PtyLink {
            master,
            device,
            link: link.to_path_buf(),
        })
    }

    /// The pty device clients open.
    pub fn device(&self) -> &Path {
        &self.device
    }
}

impl Drop for PtyLink {
    fn drop(&mut self) {
        // Only remove the link if it is still ours.
        if std::fs::read_link(&self.link).is_ok_and(|t| t == self.device) {
            let _ = std::fs::remove_file(&self.link);
        }
    }
}

/// Serves `bus` on `pty` until `stop` is set. With `pace`, each reply waits for its wire-time
/// due date; without, it goes out at once (injected delays are always honoured). Returns
/// `Err` (closing the link, as a dead adapter would) if the plant diverges.
pub fn serve(bus: &mut VirtualBus, pty: PtyLink, pace: bool, stop: &Arc<AtomicBool>) -> Result<(), PlantDiverged> {
    let mut pty = Some(pty);
    let mut decoder: Decoder = Decoder::new();
    let mut in_flight: VecDeque<(Instant, Vec<u8>)> = VecDeque::new();
    let mut last = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        let now = Instant::now();
        bus.advance(now - last)?;
        last = now;
        if bus.hung_up() {
            // The adapter vanished: close the pty (clients read EIO) and remove the link.
            pty = None;
        }
        let Some(link) = pty.as_mut() else {
            std::thread::sleep(Duration::from_millis(5));
            continue;
        };
        let wait = in_flight.front().map_or(Duration::from_millis(1), |(due, _)| {
            due.saturating_duration_since(now).min(Duration::from_millis(1))
        });
        let _ = link.master.set_timeout(wait.max(Duration::from_micros(50)));
        match link.master.read(decoder.space()) {
            Ok(n) => {
                let arrived = Instant::now();
                decoder.commit(n);
                while let Some(found) = decoder.decode() {
                    let replies = bus.answer(found);
                    for r in replies {
                        let due = arrived + if pace { r.after } else { r.fault_delay };
                        in_flight.push_back((due, r.bytes));
                    }
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
            // No client has the slave open: nothing to read until one does.
            Err(_) => std::thread::sleep(Duration::from_millis(1)),
        }
        let now = Instant::now();
        if in_flight.front().is_some_and(|(due, _)| *due <= now) {
            // The read above left a timeout of as little as 50 µs on the port; a write must not
            // inherit it, or a moment's back-pressure in the pty would drop the reply.
            let _ = link.master.set_timeout(WRITE_TIMEOUT);
        }
        while in_flight.front().is_some_and(|(due, _)| *due <= now) {
            let (_, bytes) = in_flight.pop_front().expect("checked");
            if link.master.write_all(&bytes).is_err() {
                // No client has the slave open (or it stopped reading): the bytes have nowhere to go.
                in_flight.clear();
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_live_servers_link_is_never_replaced_but_a_stale_one_is() {
        let link = std::env::temp_dir().join(format!("hil-link-test-{}", std::process::id()));
        let first = PtyLink::open(&link, 1_000_000).unwrap();
        match PtyLink::open(&link, 1_000_000) {
            Err(ServeError::LinkInUse { target, .. }) => assert_eq!(target, first.device()),
            other => panic!("a second server took the link: {other:?}"),
        }
        assert_eq!(
            std::fs::read_link(&link).unwrap(),
            first.device(),
            "still the first server's"
        );
        drop(first);
        // A crashed server leaves its link behind, pointing at a terminal that is gone.
        std::os::unix::fs::symlink("/dev/pts/this-one-is-gone", &link).unwrap();
        let second = PtyLink::open(&link, 1_000_000).unwrap();
        assert_eq!(std::fs::read_link(&link).unwrap(), second.device());
    }
}
