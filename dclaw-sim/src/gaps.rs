//! The gaps between this simulator and a real claw on its bus that a run can randomise
//! (issue 24, item 1). Each gap is drawn once per episode (the control-period jitter once per
//! step), so a policy trained across them cannot rely on any one value.
//!
//! ROBEL's `RandomDynamics` (`EnvConfig::random_dynamics`) randomises the physics only, in
//! ranges centred on its own nominal robot; it leaves the bus (latency, jitter), the encoders
//! (noise beyond quantisation) and the calibration (offsets) exact, and its servo-gain and
//! valve ranges do not reach the off-nominal claws the project tests on (valve damping 2–3×
//! nominal, 0.03 N·m of valve friction). These gaps cover those, each with one magnitude,
//! [`Gaps::robust`]; [`Gap`] names them for the command line so each can be measured alone.

use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use visa_runtime::contract::JOINTS;

use crate::sim::Params;

/// One gap, by its command-line name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Gap {
    /// Servo position gain × U(0.5, 1.5), per joint.
    ServoGain,
    /// Finger joint damping × U(0.5, 2), per joint.
    ServoDamping,
    /// Valve hinge damping × U(0.5, 3.5).
    ValveDamping,
    /// Valve hinge friction + U(0, 0.04) N·m.
    ValveFriction,
    /// The servos take each new target U(0, 1) control periods late.
    Latency,
    /// Gaussian encoder noise, σ = 0.003 rad (two ticks), on every reading.
    EncoderNoise,
    /// Each joint's calibration off by U(−0.05, 0.05) rad.
    CalibrationOffset,
    /// Each control period (1 + U(−0.1, 0.1)) × nominal.
    Jitter,
}

impl Gap {
    /// Every gap, in the order the command line lists them.
    pub const ALL: [Gap; 8] = [
        Gap::ServoGain,
        Gap::ServoDamping,
        Gap::ValveDamping,
        Gap::ValveFriction,
        Gap::Latency,
        Gap::EncoderNoise,
        Gap::CalibrationOffset,
        Gap::Jitter,
    ];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Gap::ServoGain => "servo-gain",
            Gap::ServoDamping => "servo-damping",
            Gap::ValveDamping => "valve-damping",
            Gap::ValveFriction => "valve-friction",
            Gap::Latency => "latency",
            Gap::EncoderNoise => "encoder-noise",
            Gap::CalibrationOffset => "calibration-offset",
            Gap::Jitter => "jitter",
        }
    }
}

impl core::fmt::Display for Gap {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// A gap name the command line does not know.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown gap `{0}`: expected all, none or a comma-separated list of servo-gain, servo-damping, valve-damping, valve-friction, latency, encoder-noise, calibration-offset, jitter")]
pub struct UnknownGap(pub String);

impl core::str::FromStr for Gap {
    type Err = UnknownGap;
    fn from_str(s: &str) -> Result<Gap, UnknownGap> {
        Gap::ALL
            .into_iter()
            .find(|g| g.name() == s)
            .ok_or_else(|| UnknownGap(s.to_string()))
    }
}

/// Which gaps an environment randomises, and how widely. All zero (the default) is the exact
/// simulator: an environment with no gaps draws nothing extra and steps bit for bit as before.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Gaps {
    /// Servo gain scale drawn from U(1 − w, 1 + w) per joint.
    pub servo_gain: f64,
    /// Joint damping scale drawn from U(1/(1 + w), 1 + w) per joint.
    pub servo_damping: f64,
    /// Valve damping scale drawn from U(0.5, 1 + w): real valves run stiffer than the model
    /// far more often than looser.
    pub valve_damping: f64,
    /// Valve friction added, U(0, w) N·m.
    pub valve_friction: f64,
    /// Loop latency drawn from U(0, w) control periods per episode.
    pub latency: f64,
    /// Encoder noise σ, rad, on each joint and valve reading.
    pub encoder_noise: f64,
    /// Calibration offsets U(−w, w) rad per joint.
    pub calibration_offset: f64,
    /// Control-period jitter: each period (1 + U(−w, w)) × nominal.
    pub jitter: f64,
}

impl Gaps {
    /// No gap: the exact simulator.
    pub const NONE: Gaps = Gaps {
        servo_gain: 0.0,
        servo_damping: 0.0,
        valve_damping: 0.0,
        valve_friction: 0.0,
        latency: 0.0,
        encoder_noise: 0.0,
        calibration_offset: 0.0,
        jitter: 0.0,
    };

    /// Every gap at its preset magnitude (`train --robust`). The magnitudes cover the project's
    /// off-nominal claws with room: servo gain 0.6× (weak), valve damping 2–3× and 0.03 N·m of
    /// friction (weak, stiff), 0.05 rad offsets and one tick of latency (mis-assembled), and a
    /// Dynamixel's encoder (4096 ticks a turn, a tick or two of noise).
    pub fn robust() -> Gaps {
        Gap::ALL.into_iter().fold(Gaps::NONE, |g, gap| g.with(gap))
    }

    /// These gaps and `gap` at its preset magnitude.
    pub fn with(mut self, gap: Gap) -> Gaps {
        match gap {
            Gap::ServoGain => self.servo_gain = 0.5,
            Gap::ServoDamping => self.servo_damping = 1.0,
            Gap::ValveDamping => self.valve_damping = 2.5,
            Gap::ValveFriction => self.valve_friction = 0.04,
            Gap::Latency => self.latency = 1.0,
            Gap::EncoderNoise => self.encoder_noise = 0.003,
            Gap::CalibrationOffset => self.calibration_offset = 0.05,
            Gap::Jitter => self.jitter = 0.1,
        }
        self
    }

    /// The gaps a command line names: `all`, `none`, or a comma-separated list.
    pub fn parse(list: &str) -> Result<Gaps, UnknownGap> {
        match list.trim() {
            "all" => Ok(Gaps::robust()),
            "none" | "" => Ok(Gaps::NONE),
            l => l
                .split(',')
                .map(|s| s.trim().parse::<Gap>())
                .try_fold(Gaps::NONE, |g, gap| Ok(g.with(gap?))),
        }
    }

    /// Whether any gap is on.
    pub fn any(&self) -> bool {
        *self != Gaps::NONE
    }

    /// The gaps that are on.
    pub fn enabled(&self) -> Vec<Gap> {
        Gap::ALL
            .into_iter()
            .filter(|&g| Gaps::NONE.with(g).overlaps(self))
            .collect()
    }

    fn overlaps(&self, other: &Gaps) -> bool {
        let pairs = [
            (self.servo_gain, other.servo_gain),
            (self.servo_damping, other.servo_damping),
            (self.valve_damping, other.valve_damping),
            (self.valve_friction, other.valve_friction),
            (self.latency, other.latency),
            (self.encoder_noise, other.encoder_noise),
            (self.calibration_offset, other.calibration_offset),
            (self.jitter, other.jitter),
        ];
        pairs.iter().any(|&(a, b)| a != 0.0 && b != 0.0)
    }

    /// Checks the magnitudes: finite, non-negative, a gain scale below 1 (a gain of zero
    /// leaves the fingers limp) and jitter below one period.
    pub fn check(&self) -> Result<(), String> {
        let all = [
            ("servo_gain", self.servo_gain),
            ("servo_damping", self.servo_damping),
            ("valve_damping", self.valve_damping),
            ("valve_friction", self.valve_friction),
            ("latency", self.latency),
            ("encoder_noise", self.encoder_noise),
            ("calibration_offset", self.calibration_offset),
            ("jitter", self.jitter),
        ];
        for (name, v) in all {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("gap {name} must be finite and non-negative, got {v}"));
            }
        }
        if self.servo_gain >= 1.0 || self.jitter >= 1.0 {
            return Err(format!(
                "servo_gain and jitter must stay below 1 (got {} and {})",
                self.servo_gain, self.jitter
            ));
        }
        Ok(())
    }

    /// One episode's draw, applied to `params` (the plant the episode would otherwise have).
    /// `substeps` is the nominal number of physics steps per control period.
    pub fn draw<R: Rng>(&self, rng: &mut R, params: &mut Params, substeps: usize) -> EpisodeGaps {
        let mut u = |lo: f64, hi: f64| lo + (hi - lo) * rng.random::<f64>();
        if self.servo_gain > 0.0 {
            for k in &mut params.kp {
                *k *= u(1.0 - self.servo_gain, 1.0 + self.servo_gain);
            }
        }
        if self.servo_damping > 0.0 {
            for d in &mut params.joint_damping {
                *d *= u(1.0 / (1.0 + self.servo_damping), 1.0 + self.servo_damping);
            }
        }
        if self.valve_damping > 0.0 {
            params.valve_damping *= u(0.5, 1.0 + self.valve_damping);
        }
        if self.valve_friction > 0.0 {
            params.valve_friction += u(0.0, self.valve_friction);
        }
        let latency_substeps = if self.latency > 0.0 {
            (u(0.0, self.latency) * substeps as f64).round() as usize
        } else {
            0
        };
        let offsets = if self.calibration_offset > 0.0 {
            core::array::from_fn(|_| u(-self.calibration_offset, self.calibration_offset))
        } else {
            [0.0; JOINTS]
        };
        EpisodeGaps {
            latency_substeps,
            offsets,
            encoder_noise: self.encoder_noise,
            jitter: self.jitter,
        }
    }
}

/// What one episode drew, beyond its physics parameters.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EpisodeGaps {
    /// Physics steps of each control period for which the servos still hold the last target.
    pub latency_substeps: usize,
    /// Joint reading minus true joint angle, rad: the calibration's error.
    pub offsets: [f64; JOINTS],
    /// Encoder noise σ, rad.
    pub encoder_noise: f64,
    /// Control-period jitter (fraction of a period).
    pub jitter: f64,
}

impl EpisodeGaps {
    /// Physics steps in this control period (jitter drawn now), at least one.
    pub fn substeps<R: Rng>(&self, rng: &mut R, nominal: usize) -> usize {
        if self.jitter == 0.0 {
            return nominal;
        }
        let scale = 1.0 + self.jitter * (2.0 * rng.random::<f64>() - 1.0);
        ((nominal as f64 * scale).round() as usize).max(1)
    }

    /// A reading of `true_angle` through joint `i`'s miscalibrated, noisy encoder.
    pub fn read<R: Rng>(&self, rng: &mut R, i: usize, true_angle: f64) -> f64 {
        let offset = if i < JOINTS { self.offsets[i] } else { 0.0 };
        let noise = if self.encoder_noise > 0.0 {
            let z: f64 = StandardNormal.sample(rng);
            self.encoder_noise * z
        } else {
            0.0
        };
        true_angle + offset + noise
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn draws_stay_inside_their_ranges() {
        let gaps = Gaps::robust();
        let nominal = Params::default();
        let (mut lo_gain, mut hi_gain) = (f64::INFINITY, 0.0f64);
        for seed in 0..2000 {
            let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
            let mut p = Params::default();
            let e = gaps.draw(&mut rng, &mut p, 40);
            for j in 0..JOINTS {
                let g = p.kp[j] / nominal.kp[j];
                assert!((0.5..=1.5).contains(&g), "gain scale {g}");
                lo_gain = lo_gain.min(g);
                hi_gain = hi_gain.max(g);
                let d = p.joint_damping[j] / nominal.joint_damping[j];
                assert!((0.5..=2.0).contains(&d), "damping scale {d}");
                assert!(e.offsets[j].abs() <= 0.05);
            }
            let v = p.valve_damping / nominal.valve_damping;
            assert!((0.5..=3.5).contains(&v), "valve damping scale {v}");
            assert!((0.0..=0.04).contains(&(p.valve_friction - nominal.valve_friction)));
            assert!(e.latency_substeps <= 40);
            for _ in 0..5 {
                let n = e.substeps(&mut rng, 40);
                assert!((36..=44).contains(&n), "{n} substeps");
            }
        }
        // The draws fill their range.
        assert!(lo_gain < 0.52 && hi_gain > 1.48, "{lo_gain}..{hi_gain}");
    }

    #[test]
    fn no_gaps_draw_nothing() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let mut p = Params::default();
        let e = Gaps::NONE.draw(&mut rng, &mut p, 40);
        assert_eq!(p, Params::default());
        assert_eq!(e, EpisodeGaps::default());
        assert_eq!(e.substeps(&mut rng, 40), 40);
        assert_eq!(e.read(&mut rng, 0, 0.25), 0.25);
    }
}
