//! Fault injection: a small spec language, parsed once, applied with a seeded RNG so that a
//! failing run can be replayed exactly.

use std::fmt;
use std::time::Duration;

use dynamixel::HardwareErrorStatus;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// The spec language, as `hil --help` shows it.
pub const SPEC_HELP: &str = "\
FAULT SPEC (--faults): items separated by ',' ';' or newlines; '@FILE' reads them from FILE ('#' starts a comment).
  drop=P[/ID]          drop a reply with probability P (only servo ID's replies with /ID)
  crc=P[/ID]           corrupt a reply's CRC
  delay=MS[@P][/ID]    hold a reply back MS more milliseconds (with probability P, default 1)
  truncate=P[/ID]      cut a reply short
  noise=P[/ID]         put 1-8 random bytes in front of a reply
  unplug=ID@T          servo ID stops answering from time T
  hw=ID:KIND@T         hardware error on servo ID from T; KIND is overload, overheat, voltage,
                       encoder or shock
  heat=ID:FACTOR       servo ID heats FACTOR times faster under load (until it overheats)
  disconnect@T         the whole bus goes silent from T (cable pulled between adapter and servos)
  hangup@T             the adapter itself disappears at T: the pseudo-terminal closes
T is in seconds since start: 2, 2.5s or 500ms. P is a probability in [0, 1].
Example: --faults 'drop=0.02,crc=0.01/31,unplug=22@5s,hw=12:overheat@3s'";

/// A fault on replies, applied per reply with a probability.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ReplyFault {
    /// The reply never leaves the servo.
    Drop,
    /// One CRC byte is flipped.
    Crc,
    /// The reply is held back this much longer.
    Delay(Duration),
    /// The reply is cut at a random point.
    Truncate,
    /// Random bytes precede the reply.
    Noise,
}

/// One item of a fault spec.
#[derive(Debug, Clone, PartialEq)]
pub enum Fault {
    /// A reply fault with probability `p`, optionally only for servo `id`.
    Reply {
        /// What happens.
        fault: ReplyFault,
        /// Probability per reply.
        p: f64,
        /// Only this servo's replies.
        id: Option<u8>,
    },
    /// Servo `id` stops answering from `at`.
    Unplug {
        /// The servo.
        id: u8,
        /// From when.
        at: Duration,
    },
    /// Hardware error `bits` on servo `id` from `at`.
    Hardware {
        /// The servo.
        id: u8,
        /// Hardware Error Status bits.
        bits: u8,
        /// From when.
        at: Duration,
    },
    /// Servo `id` heats `factor` times faster.
    Heat {
        /// The servo.
        id: u8,
        /// Multiplier of the heating rate.
        factor: f64,
    },
    /// No servo answers from `at`.
    Disconnect {
        /// From when.
        at: Duration,
    },
    /// The adapter disappears at `at`.
    Hangup {
        /// When.
        at: Duration,
    },
}

/// A spec that does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("fault spec item `{item}`: {reason}")]
pub struct SpecError {
    /// The offending item.
    pub item: String,
    /// What is wrong with it.
    pub reason: String,
}

fn parse_time(s: &str) -> Result<Duration, String> {
    let (num, scale) = if let Some(ms) = s.strip_suffix("ms") {
        (ms, 1e-3)
    } else if let Some(sec) = s.strip_suffix('s') {
        (sec, 1.0)
    } else {
        (s, 1.0)
    };
    let v: f64 = num
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a time (2, 2.5s, 500ms)"))?;
    if !(v.is_finite() && v >= 0.0) {
        return Err(format!("time `{s}` must be finite and non-negative"));
    }
    Duration::try_from_secs_f64(v * scale).map_err(|_| format!("time `{s}` is too far away to represent"))
}

fn parse_prob(s: &str) -> Result<f64, String> {
    let p: f64 = s.trim().parse().map_err(|_| format!("`{s}` is not a probability"))?;
    if !(0.0..=1.0).contains(&p) {
        return Err(format!("probability {p} is outside [0, 1]"));
    }
    Ok(p)
}

fn parse_id(s: &str) -> Result<u8, String> {
    let id: u16 = s.trim().parse().map_err(|_| format!("`{s}` is not a servo ID"))?;
    if id > dynamixel::MAX_ID as u16 {
        return Err(format!("servo ID {id} is above {}", dynamixel::MAX_ID));
    }
    Ok(id as u8)
}

fn parse_item(item: &str) -> Result<Fault, String> {
    let (key, value) = match item.split_once('=') {
        Some((k, v)) => (k.trim(), v.trim()),
        None => match item.split_once('@') {
            Some((k, t)) => {
                let at = parse_time(t.trim())?;
                return match k.trim() {
                    "disconnect" => Ok(Fault::Disconnect { at }),
                    "hangup" => Ok(Fault::Hangup { at }),
                    other => Err(format!("unknown fault `{other}`")),
                };
            }
            None => return Err("expected KEY=VALUE or KEY@TIME".into()),
        },
    };
    let scoped = |v: &str| -> Result<(String, Option<u8>), String> {
        match v.split_once('/') {
            Some((a, id)) => Ok((a.to_string(), Some(parse_id(id)?))),
            None => Ok((v.to_string(), None)),
        }
    };
    let reply = |fault: ReplyFault, v: &str| -> Result<Fault, String> {
        let (p, id) = scoped(v)?;
        Ok(Fault::Reply {
            fault,
            p: parse_prob(&p)?,
            id,
        })
    };
    match key {
        "drop" => reply(ReplyFault::Drop, value),
        "crc" => reply(ReplyFault::Crc, value),
        "truncate" => reply(ReplyFault::Truncate, value),
        "noise" => reply(ReplyFault::Noise, value),
        "delay" => {
            let (v, id) = scoped(value)?;
            let (ms, p) = match v.split_once('@') {
                Some((ms, p)) => (ms.to_string(), parse_prob(p)?),
                None => (v.clone(), 1.0),
            };
            let ms: f64 = ms
                .trim()
                .trim_end_matches("ms")
                .parse()
                .map_err(|_| format!("`{ms}` is not a delay in ms"))?;
            if !(ms.is_finite() && ms >= 0.0) {
                return Err("delay must be finite and non-negative".into());
            }
            let delay = Duration::try_from_secs_f64(ms / 1e3).map_err(|_| format!("delay `{ms}` ms is too long"))?;
            Ok(Fault::Reply {
                fault: ReplyFault::Delay(delay),
                p,
                id,
            })
        }
        "unplug" => {
            let (id, t) = value.split_once('@').ok_or("expected unplug=ID@T")?;
            Ok(Fault::Unplug {
                id: parse_id(id)?,
                at: parse_time(t.trim())?,
            })
        }
        "hw" => {
            let (idkind, t) = value.split_once('@').ok_or("expected hw=ID:KIND@T")?;
            let (id, kind) = idkind.split_once(':').ok_or("expected hw=ID:KIND@T")?;
            let bits = match kind.trim() {
                "overload" => HardwareErrorStatus::OVERLOAD,
                "overheat" | "overheating" => HardwareErrorStatus::OVERHEATING,
                "voltage" => HardwareErrorStatus::INPUT_VOLTAGE,
                "encoder" => HardwareErrorStatus::MOTOR_ENCODER,
                "shock" => HardwareErrorStatus::ELECTRICAL_SHOCK,
                other => {
                    return Err(format!(
                        "unknown hardware error `{other}` (overload, overheat, voltage, encoder, shock)"
                    ))
                }
            };
            Ok(Fault::Hardware {
                id: parse_id(id)?,
                bits,
                at: parse_time(t.trim())?,
            })
        }
        "heat" => {
            let (id, f) = value.split_once(':').ok_or("expected heat=ID:FACTOR")?;
            let factor: f64 = f.trim().parse().map_err(|_| format!("`{f}` is not a factor"))?;
            if !(factor.is_finite() && factor >= 0.0) {
                return Err("heat factor must be finite and non-negative".into());
            }
            Ok(Fault::Heat {
                id: parse_id(id)?,
                factor,
            })
        }
        other => Err(format!("unknown fault `{other}`")),
    }
}

/// A parsed fault spec.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FaultSpec {
    /// The items, in order.
    pub faults: Vec<Fault>,
}

impl FaultSpec {
    /// Parses a spec (not `@FILE`; see [`FaultSpec::load`]).
    pub fn parse(spec: &str) -> Result<FaultSpec, SpecError> {
        let mut faults = Vec::new();
        for line in spec.lines() {
            let line = line.split('#').next().unwrap_or("");
            for item in line.split([',', ';']).map(str::trim).filter(|s| !s.is_empty()) {
                faults.push(parse_item(item).map_err(|reason| SpecError {
                    item: item.to_string(),
                    reason,
                })?);
            }
        }
        Ok(FaultSpec { faults })
    }

    /// Parses a spec, or reads it from a file when it starts with `@`.
    pub fn load(spec: &str) -> Result<FaultSpec, SpecError> {
        match spec.strip_prefix('@') {
            Some(path) => {
                let text = std::fs::read_to_string(path).map_err(|e| SpecError {
                    item: spec.to_string(),
                    reason: format!("cannot read the fault file: {e}"),
                })?;
                Self::parse(&text)
            }
            None => Self::parse(spec),
        }
    }
}

impl fmt::Display for FaultSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} fault(s)", self.faults.len())
    }
}

/// What to do to one reply, decided by [`Injector::reply`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ReplyPlan {
    /// Do not send it.
    pub drop: bool,
    /// Flip a CRC byte.
    pub corrupt_crc: bool,
    /// Send only this many bytes.
    pub truncate_at: Option<usize>,
    /// Random bytes to send first.
    pub noise: usize,
    /// Extra delay.
    pub delay: Duration,
}

/// Applies a [`FaultSpec`] with a seeded RNG.
#[derive(Debug, Clone)]
pub struct Injector {
    spec: FaultSpec,
    rng: StdRng,
}

impl Injector {
    /// An injector for `spec`, seeded.
    pub fn new(spec: FaultSpec, seed: u64) -> Injector {
        Injector {
            spec,
            rng: StdRng::seed_from_u64(seed),
        }
    }

    /// No faults.
    pub fn none() -> Injector {
        Self::new(FaultSpec::default(), 0)
    }

    /// The spec.
    pub fn spec(&self) -> &FaultSpec {
        &self.spec
    }

    /// Whether servo `id` answers at time `t`.
    pub fn answers(&self, id: u8, t: Duration) -> bool {
        !self.spec.faults.iter().any(|f| match *f {
            Fault::Unplug { id: i, at } => i == id && t >= at,
            Fault::Disconnect { at } => t >= at,
            _ => false,
        })
    }

    /// Whether the adapter has disappeared at `t`.
    pub fn hung_up(&self, t: Duration) -> bool {
        self.spec
            .faults
            .iter()
            .any(|f| matches!(*f, Fault::Hangup { at } if t >= at))
    }

    /// Hardware error bits due on servo `id` at `t`.
    pub fn hardware(&self, id: u8, t: Duration) -> u8 {
        self.spec
            .faults
            .iter()
            .filter_map(|f| match *f {
                Fault::Hardware { id: i, bits, at } if i == id && t >= at => Some(bits),
                _ => None,
            })
            .fold(0, |a, b| a | b)
    }

    /// Heating multiplier of servo `id`.
    pub fn heat_factor(&self, id: u8) -> f64 {
        self.spec
            .faults
            .iter()
            .filter_map(|f| match *f {
                Fault::Heat { id: i, factor } if i == id => Some(factor),
                _ => None,
            })
            .fold(1.0, |a, b| a * b)
    }

    /// Decides what happens to a `len`-byte reply from servo `id`.
    pub fn reply(&mut self, id: u8, len: usize) -> ReplyPlan {
        self.reply_from(&[id], len)
    }

    /// Decides what happens to one reply that carries data of the servos `ids` (one, or a
    /// fast read's segments): each fault item is drawn once per reply, and a fault scoped to
    /// one servo applies when that servo is among `ids`.
    pub fn reply_from(&mut self, ids: &[u8], len: usize) -> ReplyPlan {
        let mut plan = ReplyPlan::default();
        for f in &self.spec.faults {
            let Fault::Reply { fault, p, id: only } = *f else {
                continue;
            };
            if only.is_some_and(|o| !ids.contains(&o)) || !self.rng.random_bool(p) {
                continue;
            }
            match fault {
                ReplyFault::Drop => plan.drop = true,
                ReplyFault::Crc => plan.corrupt_crc = true,
                ReplyFault::Delay(d) => plan.delay += d,
                ReplyFault::Truncate => plan.truncate_at = Some(self.rng.random_range(1..len.max(2))),
                ReplyFault::Noise => plan.noise = self.rng.random_range(1..=8),
            }
        }
        plan
    }

    /// `n` random noise bytes.
    pub fn noise_bytes(&mut self, n: usize) -> Vec<u8> {
        (0..n).map(|_| self.rng.random()).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_every_item() {
        let s = FaultSpec::parse(
            "drop=0.1, crc=1/31; delay=5@0.5, truncate=0.2/10\nnoise=0.3 # comment\nunplug=22@5s, hw=12:overheat@500ms, heat=11:20, disconnect@10, hangup@12.5s",
        )
        .unwrap();
        assert_eq!(s.faults.len(), 10);
        assert_eq!(
            s.faults[1],
            Fault::Reply {
                fault: ReplyFault::Crc,
                p: 1.0,
                id: Some(31)
            }
        );
        assert_eq!(
            s.faults[2],
            Fault::Reply {
                fault: ReplyFault::Delay(Duration::from_millis(5)),
                p: 0.5,
                id: None
            }
        );
        assert_eq!(
            s.faults[5],
            Fault::Unplug {
                id: 22,
                at: Duration::from_secs(5)
            }
        );
        assert_eq!(
            s.faults[6],
            Fault::Hardware {
                id: 12,
                bits: HardwareErrorStatus::OVERHEATING,
                at: Duration::from_millis(500)
            }
        );
        assert_eq!(
            s.faults[9],
            Fault::Hangup {
                at: Duration::from_secs_f64(12.5)
            }
        );
    }

    #[test]
    fn bad_items_name_themselves() {
        for (spec, needle) in [
            ("drop=2", "outside [0, 1]"),
            ("drip=0.1", "unknown fault `drip`"),
            ("unplug=22", "expected unplug=ID@T"),
            ("hw=12:melted@1", "unknown hardware error"),
            ("unplug=300@1", "above 252"),
            ("crash@1", "unknown fault"),
            ("nonsense", "expected KEY=VALUE"),
        ] {
            let e = FaultSpec::parse(spec).unwrap_err();
            assert!(e.to_string().contains(needle), "{spec}: {e}");
        }
        assert!(FaultSpec::load("@/nonexistent/faults.txt")
            .unwrap_err()
            .reason
            .contains("cannot read"));
    }

    #[test]
    fn times_and_delays_beyond_any_duration_are_refused_not_a_panic() {
        for spec in [
            "unplug=22@1e20",
            "hw=12:overload@1e300s",
            "disconnect@1e25ms",
            "delay=1e300",
        ] {
            let e = FaultSpec::parse(spec).unwrap_err();
            assert!(e.reason.contains("too"), "{spec}: {}", e.reason);
        }
    }

    #[test]
    fn the_help_names_every_hardware_error_kind() {
        for kind in ["overload", "overheat", "voltage", "encoder", "shock"] {
            assert!(SPEC_HELP.contains(kind), "{kind}");
            assert!(FaultSpec::parse(&format!("hw=11:{kind}@1")).is_ok(), "{kind}");
        }
    }

    #[test]
    fn a_shared_fast_reply_draws_each_fault_once() {
        let ids: Vec<u8> = (10..20).collect();
        let mut i = Injector::new(FaultSpec::parse("drop=0.2").unwrap(), 3);
        let dropped = (0..10_000).filter(|_| i.reply_from(&ids, 148).drop).count();
        assert!(
            (1700..2300).contains(&dropped),
            "{dropped}: one draw per reply, not one per servo"
        );
        let mut i = Injector::new(FaultSpec::parse("crc=1/15").unwrap(), 3);
        assert!(
            i.reply_from(&ids, 148).corrupt_crc,
            "a scoped fault applies when its servo is in the reply"
        );
        assert!(!i.reply_from(&[30, 31], 148).corrupt_crc);
    }

    #[test]
    fn injection_is_seeded_and_scoped() {
        let spec = FaultSpec::parse("drop=0.5/31,unplug=22@1s,hw=12:overload@2,disconnect@9").unwrap();
        let run = |seed| {
            let mut i = Injector::new(spec.clone(), seed);
            (0..64).map(|_| i.reply(31, 20).drop).collect::<Vec<_>>()
        };
        assert_eq!(run(7), run(7));
        assert_ne!(run(7), run(8));
        let mut i = Injector::new(spec, 1);
        assert!((0..100).all(|_| !i.reply(30, 20).drop), "other servos untouched");
        assert!(i.answers(22, Duration::from_millis(999)) && !i.answers(22, Duration::from_secs(1)));
        assert_eq!(i.hardware(12, Duration::from_secs(1)), 0);
        assert_eq!(i.hardware(12, Duration::from_secs(2)), HardwareErrorStatus::OVERLOAD);
        assert!(!i.answers(10, Duration::from_secs(9)));
    }
}
