//! The controller: start-up checks, the fixed-rate tick, ROBEL-style episodes, and the fault
//! policy, on any [`Transport`] (a serial port, or the HIL harness in process).

pub mod log;

use std::time::{Duration, Instant};

use calib::Calibration;
use dynamixel::bus::{retry_transient, Bus, BusConfig, BusError};
use dynamixel::table::{self, Model};
use dynamixel::transport::Transport;
use dynamixel::units::{Ticks, VelocityUnits};
use dynamixel::{HardwareErrorStatus, StatusError};

pub use crate::contract::TaskKind;
use crate::contract::{wrap_angle, ActionTransform, ObservationInput, JOINTS};
use crate::model::{NoiseRng, Policy, Sampling, Scratch};
use log::{EpisodeEvent, LogSender, TickRecord};

/// Where each episode's goal comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GoalMode {
    /// This angle, rad.
    Fixed(f64),
    /// Uniform in (−π, π].
    Random,
    /// The angle of the guide motor (ID 60), which a person sets by hand.
    Guide,
}

/// How the controller runs.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Task.
    pub task: TaskKind,
    /// Goal choice.
    pub goal: GoalMode,
    /// Episodes to run.
    pub episodes: u32,
    /// Steps per episode.
    pub episode_len: u32,
    /// Exploration: scale of the policy's own σ (0 = deterministic).
    pub explore: f32,
    /// Seed for goals and exploration.
    pub seed: u64,
    /// Consecutive failed ticks before giving up.
    pub max_failed_ticks: u32,
    /// Hottest a servo may get, °C.
    pub max_temperature_c: i32,
    /// Lowest supply voltage, V.
    pub min_voltage_v: f64,
    /// Slack added to every reply deadline for the host and the adapter. Longer than the
    /// worst delivery delay of the link, shorter than half a tick.
    pub margin: Duration,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            rate_hz: 10.0,
            task: TaskKind::Turn,
            goal: GoalMode::Random,
            episodes: 1,
            episode_len: 40,
            explore: 0.0,
            seed: 0,
            max_failed_ticks: 3,
            max_temperature_c: 70,
            min_voltage_v: 10.0,
            margin: Duration::from_millis(5),
        }
    }
}

/// Why a run stopped early. Each maps to its own exit code.
#[derive(Debug, thiserror::Error)]
pub enum Abort {
    /// Start-up found a problem; every servo was turned off again and start-up's changes undone
    /// (the message says so, or names a servo that could not confirm it).
    #[error("start-up: {0}")]
    Startup(String),
    /// The bus failed for too many consecutive ticks.
    #[error("bus failure: {0}")]
    Bus(String),
    /// A servo reported a hardware error.
    #[error("servo {id}: hardware error: {cause}")]
    Hardware {
        /// The servo.
        id: u8,
        /// What it reported.
        cause: String,
    },
    /// A servo ran too hot or its supply sagged, or its health could not be read.
    #[error("servo {id}: {cause}")]
    Health {
        /// The servo.
        id: u8,
        /// Temperature or voltage, with the limit.
        cause: String,
    },
    /// The policy produced an action with no joint goal: NaN, infinite, or out of range.
    #[error("the policy produced a bad action: {0}")]
    BadAction(String),
    /// SIGINT or SIGTERM asked the run to stop (not a fault).
    #[error("interrupted")]
    Interrupted,
}

/// Exit code when torque could not be confirmed off at exit, whatever else happened: the claw
/// may still be powered and needs a person.
pub const EXIT_TORQUE_NOT_OFF: i32 = 7;

impl Abort {
    /// The process exit code: 0 interrupted, 2 start-up, 3 bus, 4 hardware error,
    /// 5 temperature or voltage, 6 a bad action ([`EXIT_TORQUE_NOT_OFF`] overrides them all).
    pub fn exit_code(&self) -> i32 {
        match self {
            Abort::Interrupted => 0,
            Abort::Startup(_) => 2,
            Abort::Bus(_) => 3,
            Abort::Hardware { .. } => 4,
            Abort::Health { .. } => 5,
            Abort::BadAction(_) => 6,
        }
    }
}

/// Set once any controller in this process could not confirm torque off (see
/// [`torque_in_doubt`]).
static TORQUE_IN_DOUBT: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Whether a controller's shutdown in this process (including one run by a drop while a panic
/// unwound) could not confirm torque off on some servo: the binary then exits with
/// [`EXIT_TORQUE_NOT_OFF`] whatever else happened.
pub fn torque_in_doubt() -> bool {
    TORQUE_IN_DOUBT.load(std::sync::atomic::Ordering::Relaxed)
}

/// Torque could not be confirmed off: the servos named either refused the write, did not
/// answer, or still read Torque Enable 1.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("torque is not confirmed off on servo(s) {ids:?}: {reason}")]
pub struct TorqueNotOff {
    /// The servos in doubt.
    pub ids: Vec<u8>,
    /// The first failure met.
    pub reason: String,
}

/// What start-up changed on the servos, to put back at exit.
#[derive(Debug, Clone, Copy, Default)]
struct Restore {
    /// Return Delay Time before start-up, per servo in bus order (EEPROM).
    return_delay: [Option<i32>; 10],
    /// Bus Watchdog before start-up, per finger servo (RAM; `None` where it was not set).
    watchdog: [Option<i32>; JOINTS],
    /// The valve's Operating Mode before start-up, if start-up switched it to extended position.
    valve_mode: Option<i32>,
}

/// What a finished run reports.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunReport {
    /// Final |angle error| per episode, rad.
    pub angle_errors: Vec<f64>,
    /// Success per episode.
    pub successes: Vec<bool>,
    /// Ticks run.
    pub ticks: u64,
    /// Ticks that started late by more than half a period.
    pub overruns: u64,
    /// Ticks whose bus transaction failed (and were retried or skipped).
    pub failed_ticks: u64,
    /// Worst tick start lateness, µs.
    pub worst_late_us: f64,
    /// Whether a signal stopped the run.
    pub interrupted: bool,
    /// Start lateness of each tick, µs (for jitter figures).
    pub lateness_us: Vec<f32>,
}

/// One episode in progress.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Episode {
    /// Episode number.
    pub number: u32,
    /// Ticks taken.
    pub step: u32,
    /// Goal angle now, rad.
    pub goal: f64,
    /// Goal velocity (Screw), rad/s.
    pub goal_velocity: f64,
    /// The previous action.
    pub last_action: [f32; JOINTS],
    /// The previous valve angle, rad.
    pub last_valve: f64,
    /// Consecutive failed reads.
    pub failures: u32,
}

/// The guide motor's ID.
pub const GUIDE_ID: u8 = 60;
/// How slowly the valve must be turning (rad/s) for a reset to let it go: two of Present
/// Velocity's 0.024 rad/s steps.
const VALVE_AT_REST: f64 = 0.05;

/// The block read every tick: Present Current, Velocity, Position (10 bytes from 126).
const STATE_BLOCK: (u16, u16) = table::PRESENT_STATE;

/// Servo readings of one tick, in bus order (nine joints, then the valve).
#[derive(Debug, Clone, Copy, Default)]
struct Reading {
    position: [i32; 10],
    velocity: [i32; 10],
    current: [i16; 10],
    alert: [bool; 10],
}

/// A run of the policy on the bus.
pub struct Controller<'p, T: Transport> {
    bus: Bus<T>,
    calib: Calibration,
    ids: [u8; 10],
    models: [Model; 10],
    policy: &'p Policy<'p>,
    transform: ActionTransform,
    config: Config,
    scratch: Scratch,
    rng: NoiseRng,
    log: Option<LogSender>,
    start: Instant,
    epoch_ns: u64,
    stop: &'p std::sync::atomic::AtomicBool,
    restore: Restore,
    /// Whether [`Controller::shutdown`] has run (drop then does nothing more).
    released: bool,
    /// Per servo, consecutive health reads it was missing from.
    health_missed: [u32; 10],
}

fn startup_err(id: u8, what: impl std::fmt::Display) -> Abort {
    Abort::Startup(format!("servo {id}: {what}"))
}

impl<'p, T: Transport> Controller<'p, T> {
    /// Runs the start-up checks and enables torque. On any error, and on SIGINT/SIGTERM
    /// meanwhile, every servo's torque is turned off and what start-up changed is put back
    /// before the error returns (the half-built controller's drop does it).
    pub fn start(
        transport: T,
        calib: Calibration,
        policy: &'p Policy<'p>,
        config: Config,
        log: Option<LogSender>,
        stop: &'p std::sync::atomic::AtomicBool,
    ) -> Result<Self, Abort> {
        if !(config.rate_hz > 0.0 && config.rate_hz <= 1000.0) {
            return Err(Abort::Startup(format!(
                "rate {} Hz is outside (0, 1000]",
                config.rate_hz
            )));
        }
        // The calibration must be the one the policy was trained with, and the joints' speed
        // limit holds in rad/s at this rate, not per tick of the model's rate.
        let trained = policy.action.transform();
        for (i, j) in calib.joints.iter().enumerate() {
            if j.min > trained.min[i] + 1e-3 || j.max < trained.max[i] - 1e-3 {
                return Err(startup_err(
                    j.id,
                    format!(
                        "calibrated limits [{:.3}, {:.3}] rad are narrower than the model's [{:.3}, {:.3}]",
                        j.min, j.max, trained.min[i], trained.max[i]
                    ),
                ));
            }
        }
        let speed_limit = calib
            .joints
            .iter()
            .map(|j| j.max_velocity)
            .fold(f64::INFINITY, f64::min);
        let transform = trained.at_rate(policy.control_rate_hz as f64, config.rate_hz, speed_limit);
        let rate = policy.control_rate_hz as f64;
        if (rate - config.rate_hz).abs() > 1e-6 {
            eprintln!(
                "visa-runtime: running at {} Hz; the model was trained at {rate} Hz (joint speed still capped at {:.3} rad/s)",
                config.rate_hz,
                transform.max_step * config.rate_hz
            );
        }
        let bus = Bus::with_config(
            transport,
            BusConfig {
                margin: config.margin,
                ..BusConfig::default()
            },
        );
        let ids = calib.ids();
        let mut c = Controller {
            bus,
            calib,
            ids,
            models: [Model::Xh430V350; 10],
            policy,
            transform,
            rng: NoiseRng::new(config.seed),
            config,
            scratch: Scratch::default(),
            log,
            start: Instant::now(),
            epoch_ns: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos() as u64),
            stop,
            restore: Restore::default(),
            released: false,
            health_missed: [0; 10],
        };
        // On a failure, turn torque off and restore before saying so; the message tells
        // whether every servo confirmed it (one that never answered cannot).
        if let Err(a) = c.prepare() {
            let off = c.shutdown();
            return Err(match (a, off) {
                (Abort::Startup(m), Ok(())) => Abort::Startup(format!("{m}; torque off")),
                (Abort::Startup(m), Err(t)) => Abort::Startup(format!(
                    "{m}; torque off except on servo(s) {:?}, which cannot confirm it ({})",
                    t.ids, t.reason
                )),
                (other, _) => other,
            });
        }
        Ok(c)
    }

    /// Start-up proper: every servo answers with a known model and no hardware error; torque
    /// off, position mode (the valve in extended position, once), Return Delay Time 0, the
    /// fingers' bus watchdog; then hold the present pose and enable the fingers.
    fn prepare(&mut self) -> Result<(), Abort> {
        let ids = self.ids;
        // 1. Every servo answers, with a model we know.
        for (k, &id) in ids.iter().enumerate() {
            self.check_stop()?;
            let bus = &mut self.bus;
            let p = retry_transient(3, || bus.ping(id)).map_err(|e| startup_err(id, e))?;
            self.models[k] = Model::from_number(p.model).ok_or_else(|| {
                startup_err(
                    id,
                    format!(
                        "model number {} is not an X-series servo this runtime supports",
                        p.model
                    ),
                )
            })?;
            if p.status.alert() {
                let (hw, _) = retry_transient(3, || bus.read_register(id, &table::HARDWARE_ERROR_STATUS))
                    .map_err(|e| startup_err(id, e))?;
                return Err(startup_err(
                    id,
                    format!(
                        "reports a hardware error ({}); power-cycle or reboot it",
                        HardwareErrorStatus(hw as u8)
                    ),
                ));
            }
        }
        // 2. Torque off, the operating mode, Return Delay Time 0.
        let position = table::operating_mode::POSITION as i32;
        let extended = table::operating_mode::EXTENDED_POSITION as i32;
        for (k, &id) in ids.iter().enumerate() {
            self.check_stop()?;
            let bus = &mut self.bus;
            retry_transient(3, || bus.write_register(id, &table::TORQUE_ENABLE, 0)).map_err(|e| startup_err(id, e))?;
            let (mode, _) =
                retry_transient(3, || bus.read_register(id, &table::OPERATING_MODE)).map_err(|e| startup_err(id, e))?;
            let is_valve = k == 9;
            if is_valve && mode == position {
                // The valve turns many times: extended position mode, set once per run (an
                // EEPROM write), so that resets never rewrite EEPROM.
                retry_transient(3, || bus.write_register(id, &table::OPERATING_MODE, extended))
                    .map_err(|e| startup_err(id, e))?;
                self.restore.valve_mode = Some(mode);
            } else if !(mode == position || (is_valve && mode == extended)) {
                let expected = if is_valve {
                    "3 (position) or 4 (extended position)"
                } else {
                    "3 (position)"
                };
                return Err(startup_err(
                    id,
                    format!(
                        "operating mode {mode}, expected {expected}; set it with `dxl write {id} operating_mode 3`"
                    ),
                ));
            }
            let (delay, _) = retry_transient(3, || bus.read_register(id, &table::RETURN_DELAY_TIME))
                .map_err(|e| startup_err(id, e))?;
            if delay != 0 {
                retry_transient(3, || bus.write_register(id, &table::RETURN_DELAY_TIME, 0))
                    .map_err(|e| startup_err(id, e))?;
                self.restore.return_delay[k] = Some(delay);
            }
        }
        self.bus.set_config(BusConfig {
            return_delay: Duration::ZERO,
            ..self.bus.config()
        });
        // 3. The fingers' bus watchdog: three periods, so a dead host stops them within three
        // ticks. Every phase keeps every finger fed (ticks, resets, waits).
        let watchdog = ((3.0 / self.config.rate_hz) / 0.02).ceil().clamp(1.0, 127.0) as i32;
        for (k, &id) in ids[..JOINTS].iter().enumerate() {
            let bus = &mut self.bus;
            let before = match retry_transient(3, || bus.read_register(id, &table::BUS_WATCHDOG)) {
                Ok((v, _)) => v.max(0),
                Err(BusError::Status { .. }) => {
                    eprintln!("visa-runtime: servo {id} has no bus watchdog; continuing without it");
                    continue;
                }
                Err(e) => return Err(startup_err(id, e)),
            };
            match retry_transient(3, || bus.write_register(id, &table::BUS_WATCHDOG, watchdog)) {
                Ok(_) => self.restore.watchdog[k] = Some(before),
                Err(BusError::Status { .. }) => {
                    eprintln!("visa-runtime: servo {id} refused a bus watchdog; continuing without it")
                }
                Err(e) => return Err(startup_err(id, e)),
            }
        }
        // 4. Hold the present pose, then torque on.
        self.check_stop()?;
        let r = self.read_retrying().map_err(|e| Abort::Startup(e.to_string()))?;
        for (k, &id) in ids[..JOINTS].iter().enumerate() {
            self.check_stop()?;
            let goal = r.position[k];
            let bus = &mut self.bus;
            retry_transient(3, || bus.write_register(id, &table::GOAL_POSITION, goal))
                .map_err(|e| startup_err(id, e))?;
            retry_transient(3, || bus.write_register(id, &table::TORQUE_ENABLE, 1)).map_err(|e| startup_err(id, e))?;
        }
        Ok(())
    }

    /// `Err(Interrupted)` once SIGINT/SIGTERM has asked the run to stop.
    fn check_stop(&self) -> Result<(), Abort> {
        if self.stop.load(std::sync::atomic::Ordering::Relaxed) {
            Err(Abort::Interrupted)
        } else {
            Ok(())
        }
    }

    /// The bus (tests and tools).
    pub fn bus_mut(&mut self) -> &mut Bus<T> {
        &mut self.bus
    }

    fn read(&mut self) -> Result<Reading, BusError> {
        let mut r = Reading::default();
        let ids = self.ids;
        self.bus
            .fast_sync_read(STATE_BLOCK.0, STATE_BLOCK.1, &ids, |id, status: StatusError, d| {
                if let (Some(k), Some(s)) = (ids.iter().position(|&x| x == id), table::PresentState::decode(d)) {
                    r.current[k] = s.current;
                    r.velocity[k] = s.velocity;
                    r.position[k] = s.position;
                    r.alert[k] = status.alert();
                }
            })?;
        Ok(r)
    }

    fn read_retrying(&mut self) -> Result<Reading, BusError> {
        retry_transient(3, || self.read())
    }

    fn angles(&self, r: &Reading) -> ([f64; JOINTS], f64) {
        let joints = core::array::from_fn(|k| self.calib.joints[k].to_radians(Ticks(r.position[k])));
        (joints, self.calib.valve.to_radians(Ticks(r.position[9])))
    }

    /// Turns torque off on every servo and reads Torque Enable back from each; `Err` names
    /// every servo that refused, did not answer or still reads 1. Safe to call again.
    pub fn torque_off(&mut self) -> Result<(), TorqueNotOff> {
        let mut doubt = TorqueNotOff {
            ids: Vec::new(),
            reason: String::new(),
        };
        let note = |id: u8, why: String, d: &mut TorqueNotOff| {
            if !d.ids.contains(&id) {
                d.ids.push(id);
            }
            if d.reason.is_empty() {
                d.reason = why;
            }
        };
        for &id in &self.ids {
            let bus = &mut self.bus;
            if let Err(e) = retry_transient(3, || bus.write_register(id, &table::TORQUE_ENABLE, 0)) {
                note(id, format!("servo {id}: {e}"), &mut doubt);
            }
        }
        for &id in &self.ids {
            let bus = &mut self.bus;
            match retry_transient(3, || bus.read_register(id, &table::TORQUE_ENABLE)) {
                Ok((0, _)) => {}
                Ok((v, _)) => note(id, format!("servo {id} reads Torque Enable {v}"), &mut doubt),
                Err(e) => note(id, format!("servo {id}: Torque Enable unreadable ({e})"), &mut doubt),
            }
        }
        if doubt.ids.is_empty() {
            Ok(())
        } else {
            Err(doubt)
        }
    }

    /// Ends the run on the servos: torque off (verified), then what start-up changed put back
    /// (bus watchdog, Return Delay Time, the valve's operating mode). Restoring is best effort
    /// and reported on stderr; the torque is what the result is about. Runs once; the
    /// controller's drop calls it if nobody did.
    pub fn shutdown(&mut self) -> Result<(), TorqueNotOff> {
        if self.released {
            return Ok(());
        }
        self.released = true;
        let torque = self.torque_off();
        let ids = self.ids;
        let r = self.restore;
        let bus = &mut self.bus;
        let mut failed = Vec::new();
        for (k, before) in r.watchdog.iter().enumerate() {
            // Writing 0 first also clears a tripped watchdog (−1), which a write of the old value could not.
            if let Some(before) = *before {
                let id = ids[k];
                let ok = retry_transient(3, || bus.write_register(id, &table::BUS_WATCHDOG, 0)).is_ok()
                    && (before == 0
                        || retry_transient(3, || bus.write_register(id, &table::BUS_WATCHDOG, before)).is_ok());
                if !ok {
                    failed.push(format!("servo {id} bus watchdog"));
                }
            }
        }
        if torque.is_ok() {
            // EEPROM: writable only with torque off.
            if let Some(mode) = r.valve_mode {
                let id = ids[9];
                if retry_transient(3, || bus.write_register(id, &table::OPERATING_MODE, mode)).is_err() {
                    failed.push(format!("servo {id} operating mode"));
                }
            }
            for (k, delay) in r.return_delay.iter().enumerate() {
                if let Some(delay) = *delay {
                    let id = ids[k];
                    if retry_transient(3, || bus.write_register(id, &table::RETURN_DELAY_TIME, delay)).is_err() {
                        failed.push(format!("servo {id} return delay time"));
                    }
                }
            }
        }
        if !failed.is_empty() {
            eprintln!("visa-runtime: could not restore {}", failed.join(", "));
        }
        if torque.is_err() {
            TORQUE_IN_DOUBT.store(true, std::sync::atomic::Ordering::Relaxed);
        }
        torque
    }

    fn hardware_abort(&mut self, k: usize) -> Abort {
        let id = self.ids[k];
        let cause = match self.bus.read_register(id, &table::HARDWARE_ERROR_STATUS) {
            Ok((hw, _)) => HardwareErrorStatus(hw as u8).to_string(),
            Err(e) => format!("alert bit set, status unreadable ({e})"),
        };
        Abort::Hardware { id, cause }
    }

    /// Temperature and voltage of every servo, and the fingers' bus watchdog, once a second.
    ///
    /// A servo left out of the read is not a pass: once one has been missing from
    /// `max_failed_ticks` health reads in a row the run stops, because it can no longer see
    /// that servo overheat. (Per servo, so that a noisy bus losing a reply now and then does
    /// not stop a run.) A tripped watchdog stops it at once: that servo now refuses every goal,
    /// silently, since sync writes have no reply. A watchdog read that fails is tried again at
    /// the next health tick.
    fn health(&mut self) -> Result<(), Abort> {
        let mut worst: Option<Abort> = None;
        let (max_t, min_v) = (self.config.max_temperature_c, self.config.min_voltage_v);
        let mut seen = [false; 10];
        let ids = self.ids;
        // Fast sync reads: one reply packet each, so a health tick costs little more bus time
        // than a plain one (two plain sync reads took about 6 ms over a pty at 1 Mbaud).
        let read = self
            .bus
            .fast_sync_read(table::PRESENT_INPUT_VOLTAGE.address, 3, &ids, |id, _, d| {
                if let Some(k) = ids.iter().position(|&x| x == id) {
                    seen[k] = true;
                }
                let volts = u16::from_le_bytes([d[0], d[1]]) as f64 * 0.1;
                let temp = d[2] as i32;
                if temp > max_t {
                    worst.get_or_insert(Abort::Health {
                        id,
                        cause: format!("temperature {temp} °C above the {max_t} °C limit"),
                    });
                } else if volts < min_v {
                    worst.get_or_insert(Abort::Health {
                        id,
                        cause: format!("supply {volts:.1} V below the {min_v:.1} V limit"),
                    });
                }
            });
        if let Some(a) = worst {
            return Err(a);
        }
        for (k, missed) in self.health_missed.iter_mut().enumerate() {
            *missed = if seen[k] { 0 } else { *missed + 1 };
        }
        if let Some(k) = (0..10).find(|&k| self.health_missed[k] >= self.config.max_failed_ticks) {
            let why = read.err().map_or_else(|| "no reply".to_string(), |e| e.to_string());
            return Err(Abort::Health {
                id: ids[k],
                cause: format!(
                    "temperature and voltage unreadable {} times in a row ({why}): the run cannot see this servo's health",
                    self.health_missed[k]
                ),
            });
        }
        let watched: heapless::Vec<u8, JOINTS> = (0..JOINTS)
            .filter(|&k| self.restore.watchdog[k].is_some())
            .map(|k| ids[k])
            .collect();
        let mut tripped = None;
        let _ = self
            .bus
            .fast_sync_read(table::BUS_WATCHDOG.address, 1, &watched, |id, _, d| {
                if d[0] as i8 == -1 {
                    tripped.get_or_insert(id);
                }
            });
        match tripped {
            Some(id) => Err(Abort::Bus(format!(
                "servo {id}: its bus watchdog tripped (no instruction for three periods); it refuses goals until cleared"
            ))),
            None => Ok(()),
        }
    }

    /// Log time: nanoseconds since the Unix epoch (MCAP's convention), on the monotonic clock
    /// from the run's start so that a wall-clock jump cannot reorder the log.
    fn elapsed_ns(&self) -> u64 {
        self.epoch_ns + self.start.elapsed().as_nanos() as u64
    }

    /// How long the reset's waits sleep between polls: 20 ms, or half a control period when that
    /// is shorter. The fingers' bus watchdog is three periods (40 ms at 100 Hz, in its 20 ms
    /// units), so a 20 ms sleep plus a read, overshot on a loaded host, could starve it.
    fn reset_poll(&self) -> Duration {
        Duration::from_secs_f64((0.5 / self.config.rate_hz).min(0.02))
    }

    /// Moves the listed servos to `targets` (rad, bus order for the nine joints) and waits up
    /// to `timeout` for them to arrive within `tol`.
    fn move_joints(
        &mut self,
        which: &[usize],
        targets: &[f64; JOINTS],
        timeout: Duration,
        tol: f64,
    ) -> Result<bool, Abort> {
        let mut goals = [[0u8; 4]; JOINTS];
        for &k in which {
            let t = self.calib.joints[k]
                .to_ticks(targets[k])
                .map_err(|e| Abort::Bus(e.to_string()))?;
            goals[k] = t.0.to_le_bytes();
        }
        let ids = self.ids;
        self.bus
            .sync_write(
                table::GOAL_POSITION.address,
                4,
                which.iter().map(|&k| (ids[k], &goals[k][..])),
            )
            .map_err(|e| Abort::Bus(e.to_string()))?;
        let t = Instant::now();
        let poll = self.reset_poll();
        while t.elapsed() < timeout {
            // Polls every servo (which also feeds the fingers' watchdog) and a stop request.
            std::thread::sleep(poll);
            self.check_stop()?;
            if let Ok(r) = self.read() {
                let (q, _) = self.angles(&r);
                if which.iter().all(|&k| (q[k] - targets[k]).abs() < tol) {
                    return Ok(true);
                }
            }
        }
        Ok(false)
    }

    /// ROBEL's reset: turn the valve back with its motor, then the claw's middle joints, then
    /// all joints to the reset pose, with up to three tries.
    fn reset(&mut self, valve_start: Option<f64>) -> Result<(), Abort> {
        let reset = crate::contract::RESET_POSE;
        let middles = [1, 4, 7];
        let all: [usize; 9] = core::array::from_fn(|k| k);
        let mut ok = false;
        for _ in 0..3 {
            self.move_joints(&middles, &reset, Duration::from_millis(1000), 0.1)?;
            if self.move_joints(&all, &reset, Duration::from_millis(1500), 0.1)? {
                ok = true;
                break;
            }
        }
        if !ok {
            eprintln!("visa-runtime: the claw did not reach its reset pose after 3 tries; continuing");
        }
        // Valve: torque on, drive to the start angle (shortest way), torque off again so it
        // spins freely. It is in extended position mode for the whole run (start-up).
        let Some(valve_start) = valve_start else { return Ok(()) };
        let v = self.calib.valve;
        let r = self.read_retrying().map_err(|e| Abort::Bus(e.to_string()))?;
        let now = v.to_radians(Ticks(r.position[9]));
        let target = now + wrap_angle(valve_start - now);
        let goal = v
            .to_ticks(target)
            .map_err(|e| Abort::Bus(format!("valve reset: {e}")))?;
        let id = v.id;
        let bus = &mut self.bus;
        retry_transient(3, || bus.write_register(id, &table::GOAL_POSITION, goal.0))
            .and_then(|_| retry_transient(3, || bus.write_register(id, &table::TORQUE_ENABLE, 1)))
            .map_err(|e| Abort::Bus(format!("valve reset: {e}")))?;
        let t = Instant::now();
        let mut outcome = Ok(());
        let poll = self.reset_poll();
        while t.elapsed() < Duration::from_secs(10) {
            std::thread::sleep(poll);
            if let Err(a) = self.check_stop() {
                outcome = Err(a);
                break;
            }
            // All servos, not just the valve: the fingers' watchdog must not starve. The
            // valve is let go only once it has stopped there: the simulator starts its
            // episodes with the valve at rest, and one released while still arriving coasts
            // into the first ticks (by up to 1 rad/s on the ideal claw).
            if let Ok(r) = self.read() {
                let speed = v.to_joint_velocity(VelocityUnits(r.velocity[9]).to_rad_per_sec().0 as f64);
                if (v.to_radians(Ticks(r.position[9])) - target).abs() < 0.05 && speed.abs() < VALVE_AT_REST {
                    break;
                }
            }
        }
        let b = &mut self.bus;
        retry_transient(3, || b.write_register(id, &table::TORQUE_ENABLE, 0))
            .map_err(|e| Abort::Bus(format!("valve reset: cannot release the valve: {e}")))?;
        outcome
    }

    fn choose_goal(&mut self) -> f64 {
        match self.config.goal {
            GoalMode::Fixed(g) => g,
            GoalMode::Random => core::f64::consts::PI * (2.0 * self.rng.uniform() as f64 - 1.0),
            GoalMode::Guide => match self.bus.read_register(GUIDE_ID, &table::PRESENT_POSITION) {
                Ok((p, _)) => wrap_angle(Ticks(p).to_radians().0 as f64 - core::f64::consts::PI),
                Err(e) => {
                    eprintln!("visa-runtime: guide motor {GUIDE_ID} unreadable ({e}); goal 0");
                    0.0
                }
            },
        }
    }

    /// Resets the robot and starts episode `episode`.
    pub fn begin_episode(&mut self, episode: u32) -> Result<Episode, Abort> {
        // Start as ROBEL's Turn does: a fixed goal starts the valve at 0; a random goal
        // starts it anywhere; a hand-set goal leaves it where it is.
        let valve_start = match self.config.goal {
            GoalMode::Fixed(_) => Some(0.0),
            GoalMode::Random => Some(core::f64::consts::PI * (2.0 * self.rng.uniform() as f64 - 1.0)),
            GoalMode::Guide => None,
        };
        self.reset(valve_start)?;
        let goal = self.choose_goal();
        let goal_velocity = self.config.task.goal_speed();
        let r0 = self.read_retrying().map_err(|e| Abort::Bus(e.to_string()))?;
        let (_, valve) = self.angles(&r0);
        let t = self.elapsed_ns();
        if let Some(l) = self.log.as_mut() {
            l.episode(
                t,
                EpisodeEvent::Start {
                    episode,
                    goal: goal as f32,
                    valve: valve as f32,
                },
            );
        }
        Ok(Episode {
            number: episode,
            step: 0,
            goal,
            goal_velocity,
            last_action: [0.0; JOINTS],
            last_valve: valve,
            failures: 0,
        })
    }

    /// One control tick: read, observe, infer, transform, write, check, log. Allocation-free.
    /// `late` is how far past its deadline the tick started.
    pub fn tick(&mut self, ep: &mut Episode, late: Duration, report: &mut RunReport) -> Result<(), Abort> {
        let started = Instant::now();
        let period = Duration::from_secs_f64(1.0 / self.config.rate_hz);
        if late > period / 2 {
            report.overruns += 1;
        }
        report.worst_late_us = report.worst_late_us.max(late.as_secs_f64() * 1e6);
        if report.lateness_us.len() < report.lateness_us.capacity() {
            report.lateness_us.push(late.as_secs_f64() as f32 * 1e6);
        }
        ep.goal += ep.goal_velocity / self.config.rate_hz;
        ep.step += 1;
        // Read, retrying inside the tick budget.
        let mut reading = self.read();
        while reading.as_ref().is_err_and(BusError::is_transient) && started.elapsed() < period / 2 {
            reading = self.read();
        }
        let read_done = Instant::now();
        let r = match reading {
            Ok(r) => {
                ep.failures = 0;
                r
            }
            Err(e) => {
                report.failed_ticks += 1;
                ep.failures += 1;
                // The log says where its gap is, so that no reader stitches across it.
                let t = self.elapsed_ns();
                if let Some(l) = self.log.as_mut() {
                    l.episode(
                        t,
                        EpisodeEvent::Gap {
                            episode: ep.number,
                            step: ep.step - 1,
                        },
                    );
                }
                if matches!(e, BusError::Io(_)) || ep.failures >= self.config.max_failed_ticks {
                    return Err(Abort::Bus(format!(
                        "{} consecutive failed ticks; last: {e}",
                        ep.failures
                    )));
                }
                return Ok(());
            }
        };
        if let Some(k) = r.alert.iter().position(|&a| a) {
            return Err(self.hardware_abort(k));
        }
        let (joints, valve) = self.angles(&r);
        let input = ObservationInput {
            joints,
            valve,
            last_action: ep.last_action,
            goal: ep.goal,
        };
        let state = input.state();
        let g = input.goal();
        let t_infer = Instant::now();
        let action = if self.config.explore > 0.0 {
            let scale = self.config.explore;
            self.policy.act(
                &state,
                &g,
                &mut self.scratch,
                Sampling::Stochastic {
                    rng: &mut self.rng,
                    scale,
                },
            )
        } else {
            self.policy.act(&state, &g, &mut self.scratch, Sampling::Deterministic)
        };
        let infer_us = t_infer.elapsed().as_secs_f64() * 1e6;
        let targets = self
            .transform
            .apply(&action, &joints)
            .map_err(|e| Abort::BadAction(e.to_string()))?;
        // ROBEL's transform, then the calibrated limits.
        let mut goals = [[0u8; 4]; JOINTS];
        for (k, slot) in goals.iter_mut().enumerate() {
            let j = &self.calib.joints[k];
            let t = j
                .to_ticks(targets[k].clamp(j.min, j.max))
                .map_err(|e| Abort::BadAction(e.to_string()))?;
            *slot = t.0.to_le_bytes();
        }
        let ids = self.ids;
        let entries = ids[..9].iter().copied().zip(goals.iter().map(|g| &g[..]));
        if let Err(e) = self.bus.sync_write(table::GOAL_POSITION.address, 4, entries) {
            return Err(Abort::Bus(format!("sync write: {e}")));
        }
        ep.last_action = action;
        report.ticks += 1;
        if report.ticks.is_multiple_of((self.config.rate_hz.ceil() as u64).max(1)) {
            self.health()?;
        }
        let valve_velocity = (valve - ep.last_valve) * self.config.rate_hz;
        ep.last_valve = valve;
        if self.log.is_some() {
            let models = self.models;
            let rec = TickRecord {
                time_ns: self.elapsed_ns(),
                episode: ep.number,
                step: ep.step - 1,
                joints: joints.map(|x| x as f32),
                velocities: core::array::from_fn(|k| VelocityUnits(r.velocity[k]).to_rad_per_sec().0),
                currents: core::array::from_fn(|k| r.current[k] as f32 * models[k].milliamps_per_unit()),
                valve: valve as f32,
                valve_velocity: valve_velocity as f32,
                state,
                action,
                targets: targets.map(|x| x as f32),
                goal: ep.goal as f32,
                read_us: (read_done - started).as_secs_f64() as f32 * 1e6,
                infer_us: infer_us as f32,
                tick_us: started.elapsed().as_secs_f64() as f32 * 1e6,
                late_us: late.as_secs_f64() as f32 * 1e6,
                overruns: report.overruns as u32,
            };
            if let Some(l) = self.log.as_mut() {
                l.tick(&rec);
            }
        }
        Ok(())
    }

    /// Judges the episode's final state.
    pub fn end_episode(&mut self, ep: &Episode, report: &mut RunReport) -> Result<(), Abort> {
        let r = self.read_retrying().map_err(|e| Abort::Bus(e.to_string()))?;
        let (_, valve) = self.angles(&r);
        let err = wrap_angle(ep.goal - valve).abs();
        let threshold = self.config.task.success_threshold();
        report.angle_errors.push(err);
        report.successes.push(err < threshold);
        let t = self.elapsed_ns();
        if let Some(l) = self.log.as_mut() {
            l.episode(
                t,
                EpisodeEvent::End {
                    episode: ep.number,
                    angle_error: err as f32,
                    success: err < threshold,
                },
            );
        }
        Ok(())
    }

    /// Runs the configured episodes, each tick on its absolute deadline.
    pub fn run(&mut self) -> Result<RunReport, Abort> {
        let mut report = RunReport {
            lateness_us: Vec::with_capacity(
                (self.config.episodes as usize * self.config.episode_len as usize).min(1 << 20),
            ),
            ..RunReport::default()
        };
        let period = Duration::from_secs_f64(1.0 / self.config.rate_hz);
        let stopped = |c: &Self| c.stop.load(std::sync::atomic::Ordering::Relaxed);
        for episode in 0..self.config.episodes {
            if stopped(self) {
                report.interrupted = true;
                break;
            }
            let mut ep = match self.begin_episode(episode) {
                Ok(ep) => ep,
                Err(Abort::Interrupted) => {
                    report.interrupted = true;
                    break;
                }
                Err(a) => return Err(a),
            };
            let t0 = Instant::now();
            for step in 0..self.config.episode_len {
                if stopped(self) {
                    report.interrupted = true;
                    break;
                }
                // Absolute deadlines: tick k starts at t0 + k·period, however long the last took.
                // Sleep most of the way, then spin, for sub-millisecond jitter.
                let due = t0 + period * step;
                let now = Instant::now();
                if due > now {
                    let wait = due - now;
                    if wait > Duration::from_micros(300) {
                        std::thread::sleep(wait - Duration::from_micros(200));
                    }
                    while Instant::now() < due {
                        std::hint::spin_loop();
                    }
                }
                let late = Instant::now().saturating_duration_since(due);
                self.tick(&mut ep, late, &mut report)?;
            }
            self.end_episode(&ep, &mut report)?;
            if report.interrupted {
                break;
            }
        }
        Ok(report)
    }

    /// Takes the log sender back (to drop it and let the logger finish).
    pub fn take_log(&mut self) -> Option<LogSender> {
        self.log.take()
    }
}

impl<T: Transport> Drop for Controller<'_, T> {
    /// Every way out (an error, an early return, a panic unwinding) passes here: torque off,
    /// verified, and start-up's changes put back, unless [`Controller::shutdown`] already ran.
    fn drop(&mut self) {
        if let Err(e) = self.shutdown() {
            eprintln!("visa-runtime: {e}");
        }
    }
}
