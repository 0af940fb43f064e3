//! What a real servo's drive does beyond the ideal position law the virtual servos apply by
//! default, and which `sysid`'s model (τ = kp·e − kd·q̇, a first-order response) does not
//! contain: a current loop that lags its command, a dead band below which the drive does not
//! respond, and Coulomb friction in the gearbox, which the joint feels whether or not torque
//! is on and which Present Current does not show. With them, a HIL claw is a plant that the
//! identification cannot fit by construction, as a real claw is. A latency (the servo acting
//! on each Goal Position some time after it arrives) stands for a slow bus or adapter.

use std::time::Duration;

/// The drive's imperfections. All zero (the default) is the ideal drive.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Drive {
    /// Time constant of the current loop: the torque follows its command as a first-order lag.
    pub current_tau: Duration,
    /// Commands below this torque produce none, and larger ones lose it, N·m.
    pub deadband: f64,
    /// Coulomb friction of the gearbox at the joint, N·m (smoothed over ±0.02 rad/s).
    pub gear_friction: f64,
    /// How long after a Goal Position is written the servo starts acting on it.
    pub latency: Duration,
}

/// Speed over which the friction's sign is smoothed, rad/s (no chatter at rest).
const FRICTION_SMOOTHING: f64 = 0.02;

/// What `--drive` accepts.
pub const DRIVE_HELP: &str = "\
DRIVE SPEC (--drive): `ideal` (the default), `realistic` (current_tau=2ms,deadband=0.01,friction=0.02),
or items separated by ',': current_tau=T (2ms, 0.002s), deadband=N·m, friction=N·m,
latency=T (the servo acts on each goal position T after it is written; 100ms is one 10 Hz tick).";

impl Drive {
    /// A plausible XH430 drive: a 2 ms current loop, a 0.01 N·m dead band and 0.02 N·m of
    /// gearbox friction (about 1 % and 2 % of the stall torque).
    pub const REALISTIC: Drive = Drive {
        current_tau: Duration::from_millis(2),
        deadband: 0.01,
        gear_friction: 0.02,
        latency: Duration::ZERO,
    };

    /// Parses [`DRIVE_HELP`]'s spec; `Err` names the item.
    pub fn parse(spec: &str) -> Result<Drive, String> {
        match spec.trim() {
            "ideal" | "" => return Ok(Drive::default()),
            "realistic" => return Ok(Drive::REALISTIC),
            _ => {}
        }
        let mut d = Drive::default();
        for item in spec.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            let (key, value) = item
                .split_once('=')
                .ok_or_else(|| format!("`{item}`: expected KEY=VALUE ({DRIVE_HELP})"))?;
            // Every value, in its unit (s or N·m), within [0, 1].
            let number = |v: &str, scale: f64| -> Result<f64, String> {
                let x: f64 = v
                    .trim()
                    .parse()
                    .map_err(|_| format!("`{item}`: `{v}` is not a number"))?;
                let x = x * scale;
                if x.is_finite() && (0.0..=1.0).contains(&x) {
                    Ok(x)
                } else {
                    Err(format!("`{item}`: must be in [0, 1] (s or N·m)"))
                }
            };
            let time = |value: &str| -> Result<Duration, String> {
                let (v, scale) = match value.trim() {
                    v if v.ends_with("ms") => (&v[..v.len() - 2], 1e-3),
                    v if v.ends_with('s') => (&v[..v.len() - 1], 1.0),
                    v => (v, 1.0),
                };
                Ok(Duration::from_secs_f64(number(v, scale)?))
            };
            match key.trim() {
                "current_tau" => d.current_tau = time(value)?,
                "latency" => d.latency = time(value)?,
                "deadband" => d.deadband = number(value, 1.0)?,
                "friction" => d.gear_friction = number(value, 1.0)?,
                other => return Err(format!("unknown drive item `{other}` ({DRIVE_HELP})")),
            }
        }
        Ok(d)
    }

    /// The torque command after the dead band.
    pub fn after_deadband(&self, command: f64) -> f64 {
        if command.abs() <= self.deadband {
            0.0
        } else {
            command - self.deadband * command.signum()
        }
    }

    /// The current loop's torque after `h` seconds chasing `command` from `now`.
    pub fn follow(&self, now: f64, command: f64, h: f64) -> f64 {
        let tau = self.current_tau.as_secs_f64();
        if tau <= 0.0 {
            command
        } else {
            now + (command - now) * (1.0 - (-h / tau).exp())
        }
    }

    /// The gearbox's friction torque on a joint moving at `velocity` rad/s.
    pub fn friction(&self, velocity: f64) -> f64 {
        -self.gear_friction * (velocity / FRICTION_SMOOTHING).tanh()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_and_bad_items_are_named() {
        assert_eq!(Drive::parse("ideal"), Ok(Drive::default()));
        assert_eq!(Drive::parse("realistic"), Ok(Drive::REALISTIC));
        let d = Drive::parse("current_tau=5ms, friction=0.03").unwrap();
        assert_eq!(d.current_tau, Duration::from_millis(5));
        assert_eq!((d.deadband, d.gear_friction), (0.0, 0.03));
        assert!(Drive::parse("friction=-1").unwrap_err().contains("`friction=-1`"));
        assert!(Drive::parse("friction=nan").is_err());
        assert!(Drive::parse("current_tau=2s")
            .unwrap_err()
            .contains("must be in [0, 1]"));
        assert_eq!(
            Drive::parse("current_tau=0.002").unwrap().current_tau,
            Duration::from_millis(2)
        );
        assert!(Drive::parse("backlash=0.1")
            .unwrap_err()
            .contains("unknown drive item `backlash`"));
        assert!(Drive::parse("deadband").unwrap_err().contains("KEY=VALUE"));
        assert_eq!(
            Drive::parse("latency=100ms").unwrap().latency,
            Duration::from_millis(100)
        );
        assert!(Drive::parse("latency=3s").is_err());
    }

    #[test]
    fn each_imperfection_does_what_it_says() {
        let d = Drive::REALISTIC;
        assert_eq!(d.after_deadband(0.005), 0.0);
        assert!((d.after_deadband(0.5) - 0.49).abs() < 1e-12);
        assert!((d.after_deadband(-0.5) + 0.49).abs() < 1e-12);
        // One time constant: 63 % of the way.
        assert!((d.follow(0.0, 1.0, 0.002) - (1.0 - (-1.0f64).exp())).abs() < 1e-12);
        assert_eq!(Drive::default().follow(0.0, 1.0, 0.0005), 1.0);
        assert!((d.friction(1.0) + 0.02).abs() < 1e-6 && d.friction(0.0) == 0.0);
    }
}
