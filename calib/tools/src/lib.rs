//! `visa-calib`'s bus procedures and log analysis: the scripted excitation run (`excite`) and
//! system identification from MCAP logs (`sysid`). The fits themselves are pure functions in
//! [`calib::sysid`]; this crate moves the claw, writes the runtime's log format and reads it
//! back through the runtime's reader, so there is one definition of the log.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{bail, Context, Result};
use calib::sysid::{best_dead_time, fit_servo, fit_time_constant, fit_valve, ServoFit, ServoSample, ValveFit};
use calib::{Calibration, PlantParams, JOINT_NAMES};
use dynamixel::bus::{retry_transient, Bus};
use dynamixel::table;
use dynamixel::transport::Transport;
use dynamixel::units::{Ticks, VelocityUnits};
use visa_runtime::contract::STATE_DIM;
use visa_runtime::controller::log::{EpisodeEvent, Logger, TickRecord};

/// Metadata key listing the episodes that are valve coast-downs.
pub const COAST_KEY: &str = "valve_coast_episodes";
/// Metadata key naming the program that wrote the log.
pub const SOURCE_KEY: &str = "source";
/// The torque constant of the XH430 class, N·m/A (stall torque over stall current).
pub const XH430_TORQUE_CONSTANT: f64 = 1.5;

/// The excitation script's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExciteConfig {
    /// Step size of each joint's excitation, rad.
    pub step: f64,
    /// Hold time of each step, s.
    pub hold: f64,
    /// Sample rate of the joint segments, Hz.
    pub rate_hz: f64,
    /// Valve spins (alternating direction).
    pub spins: usize,
    /// Spin-up time of each spin with the valve motor on, s.
    pub spin_up: f64,
    /// Coast time with the valve motor off, s.
    pub coast: f64,
}

impl Default for ExciteConfig {
    fn default() -> Self {
        ExciteConfig {
            step: 0.25,
            hold: 0.5,
            rate_hz: 100.0,
            spins: 4,
            spin_up: 0.3,
            coast: 0.35,
        }
    }
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Set once a [`Session`] in this process could not confirm torque off (its drop cannot
/// return an error): `visa-calib` then exits with its own code whatever else failed.
pub static TORQUE_IN_DOUBT: AtomicBool = AtomicBool::new(false);

/// A procedure's hold on the claw. Every bus access goes through [`Session::bus`], which
/// refuses once `stop` is set (SIGINT/SIGTERM), so a signal ends the procedure at its next
/// access. On every way out — [`Session::release`], an error's early return, a panic — torque
/// goes off on every servo, is read back, and the registers the procedure changed through
/// [`Session::change`] are put back.
pub struct Session<'b, T: Transport> {
    bus: &'b mut Bus<T>,
    ids: Vec<u8>,
    changed: Vec<(u8, table::Register, i32)>,
    stop: &'b AtomicBool,
    released: bool,
}

impl<'b, T: Transport> Session<'b, T> {
    /// A session over servos `ids` of `bus`.
    pub fn new(bus: &'b mut Bus<T>, ids: &[u8], stop: &'b AtomicBool) -> Self {
        Session {
            bus,
            ids: ids.to_vec(),
            changed: Vec::new(),
            stop,
            released: false,
        }
    }

    /// The bus, unless a signal has asked the procedure to stop.
    pub fn bus(&mut self) -> Result<&mut Bus<T>> {
        if self.stop.load(Ordering::Relaxed) {
            bail!("interrupted");
        }
        Ok(self.bus)
    }

    /// Writes `value` to `reg` of servo `id`, remembering the value before (once) to restore.
    pub fn change(&mut self, id: u8, reg: &table::Register, value: i32) -> Result<()> {
        if !self
            .changed
            .iter()
            .any(|(i, r, _)| *i == id && r.address == reg.address)
        {
            let bus = self.bus()?;
            let (before, _) = retry_transient(3, || bus.read_register(id, reg))
                .with_context(|| format!("read {} of servo {id}", reg.name))?;
            self.changed.push((id, *reg, before));
        }
        write_reg(self.bus()?, id, reg, value)
    }

    /// Ends the session: torque off on every servo (read back), then the changed registers
    /// restored. `Err` when a servo's torque cannot be confirmed off or a register not restored.
    pub fn release(mut self) -> Result<()> {
        self.shutdown()
    }

    fn shutdown(&mut self) -> Result<()> {
        if self.released {
            return Ok(());
        }
        self.released = true;
        let bus = &mut *self.bus;
        let mut doubt = Vec::new();
        for &id in &self.ids {
            let _ = retry_transient(3, || bus.write_register(id, &table::TORQUE_ENABLE, 0));
        }
        for &id in &self.ids {
            match retry_transient(3, || bus.read_register(id, &table::TORQUE_ENABLE)) {
                Ok((0, _)) => {}
                Ok((v, _)) => doubt.push(format!("servo {id} reads Torque Enable {v}")),
                Err(e) => doubt.push(format!("servo {id}: Torque Enable unreadable ({e})")),
            }
        }
        let mut unrestored = Vec::new();
        for (id, reg, before) in self.changed.iter().rev() {
            if retry_transient(3, || bus.write_register(*id, reg, *before)).is_err() {
                unrestored.push(format!("{} of servo {id} (was {before})", reg.name));
            }
        }
        if !doubt.is_empty() {
            TORQUE_IN_DOUBT.store(true, Ordering::Relaxed);
        }
        match (doubt.is_empty(), unrestored.is_empty()) {
            (true, true) => Ok(()),
            (false, _) => bail!(
                "TORQUE IS NOT CONFIRMED OFF: {}; cut the claw's power",
                doubt.join("; ")
            ),
            (true, false) => bail!("torque is off, but could not restore {}", unrestored.join(", ")),
        }
    }
}

impl<T: Transport> Drop for Session<'_, T> {
    fn drop(&mut self) {
        if let Err(e) = self.shutdown() {
            eprintln!("visa-calib: {e:#}");
        }
    }
}

/// Writes a register, retrying lost replies, with the servo and register in the error.
pub fn write_reg<T: Transport>(bus: &mut Bus<T>, id: u8, reg: &table::Register, value: i32) -> Result<()> {
    retry_transient(3, || bus.write_register(id, reg, value))
        .with_context(|| format!("write {} of servo {id}", reg.name))?;
    Ok(())
}

/// Present current, velocity and position of every servo (one sync read of addresses
/// 126–135), in bus order of `ids`.
fn read_all<T: Transport>(bus: &mut Bus<T>, ids: &[u8; 10]) -> Result<[(i32, i32, i32); 10]> {
    let mut out = [(0, 0, 0); 10];
    let mut seen = [false; 10];
    retry_transient(3, || {
        bus.sync_read(table::PRESENT_STATE.0, table::PRESENT_STATE.1, ids, |id, _, d| {
            if let (Some(k), Some(s)) = (ids.iter().position(|&i| i == id), table::PresentState::decode(d)) {
                out[k] = (s.current as i32, s.velocity, s.position);
                seen[k] = true;
            }
        })
    })
    .context("sync read of the claw")?;
    if let Some(k) = seen.iter().position(|s| !s) {
        bail!("servo {} did not reply to the sync read", ids[k]);
    }
    Ok(out)
}

struct Recorder<'c> {
    calib: &'c Calibration,
    sender: visa_runtime::controller::log::LogSender,
    targets: [f32; 9],
}

impl Recorder<'_> {
    /// Segments of the script are the log's episodes.
    fn start(&mut self, episode: u32) {
        let e = EpisodeEvent::Start {
            episode,
            goal: 0.0,
            valve: 0.0,
        };
        self.sender.episode(now_ns(), e);
    }

    fn end(&mut self, episode: u32) {
        let e = EpisodeEvent::End {
            episode,
            angle_error: 0.0,
            success: true,
        };
        self.sender.episode(now_ns(), e);
    }

    fn record(&mut self, episode: u32, step: u32, r: &[(i32, i32, i32); 10]) -> TickRecord {
        let c = self.calib;
        let models: Vec<_> = c.all().map(|j| j.model).collect();
        let rec = TickRecord {
            time_ns: now_ns(),
            episode,
            step,
            joints: core::array::from_fn(|k| c.joints[k].to_radians(Ticks(r[k].2)) as f32),
            velocities: core::array::from_fn(|k| VelocityUnits(r[k].1).to_rad_per_sec().0),
            currents: core::array::from_fn(|k| r[k].0 as f32 * models[k].milliamps_per_unit()),
            valve: c.valve.to_radians(Ticks(r[9].2)) as f32,
            valve_velocity: (VelocityUnits(r[9].1).to_rad_per_sec().0 as f64 * c.valve.scale) as f32,
            state: [0.0; STATE_DIM],
            action: [0.0; 9],
            targets: self.targets,
            goal: 0.0,
            read_us: 0.0,
            infer_us: 0.0,
            tick_us: 0.0,
            late_us: 0.0,
            overruns: 0,
        };
        self.sender.tick(&rec);
        rec
    }
}

/// What an excitation run did.
#[derive(Debug, Clone, PartialEq)]
pub struct ExciteReport {
    /// The log written.
    pub log: PathBuf,
    /// Joint samples and valve coast samples logged.
    pub joint_samples: usize,
    /// Valve coast samples.
    pub coast_samples: usize,
}

/// The excitation run: from the reset pose, steps each finger joint by ±`step` and back,
/// sampling at `rate_hz`; then, with the fingers at the reset pose (clear of the valve), spins
/// the valve with its motor and lets it coast with the motor off, sampling its speed as fast
/// as the bus allows. Everything goes to an MCAP log in the runtime's format.
///
/// Torque is off on every servo when it returns, whether it succeeded or not, and it stops
/// at its next bus access once `stop` is set.
pub fn excite<T: Transport>(
    bus: &mut Bus<T>,
    c: &Calibration,
    out: &Path,
    cfg: ExciteConfig,
    stop: &AtomicBool,
) -> Result<ExciteReport> {
    let ids = c.ids();
    let mut s = Session::new(bus, &ids, stop);
    for &id in &ids {
        let bus = s.bus()?;
        retry_transient(3, || bus.ping(id)).with_context(|| format!("servo {id} does not answer a ping"))?;
    }
    let coast_eps: Vec<u32> = (0..cfg.spins as u32).map(|n| 100 + n).collect();
    let meta = BTreeMap::from([
        (SOURCE_KEY.to_string(), "visa-calib excite".to_string()),
        ("calibration".to_string(), c.to_toml()),
        ("rate_hz".to_string(), cfg.rate_hz.to_string()),
        (
            COAST_KEY.to_string(),
            coast_eps.iter().map(u32::to_string).collect::<Vec<_>>().join(","),
        ),
        ("excite_step_rad".to_string(), cfg.step.to_string()),
    ]);
    let (logger, sender) = Logger::start(out, meta).map_err(anyhow::Error::msg)?;
    let reset = calib::reset_pose();
    let mut rec = Recorder {
        calib: c,
        sender,
        targets: reset.map(|x| x as f32),
    };
    // Hold the claw at the reset pose, valve motor off.
    write_reg(s.bus()?, c.valve.id, &table::TORQUE_ENABLE, 0)?;
    for (k, j) in c.joints.iter().enumerate() {
        write_reg(s.bus()?, j.id, &table::GOAL_POSITION, j.to_ticks(reset[k])?.0)?;
        write_reg(s.bus()?, j.id, &table::TORQUE_ENABLE, 1)?;
    }
    std::thread::sleep(Duration::from_millis(800));
    let period = Duration::from_secs_f64(1.0 / cfg.rate_hz);
    let mut joint_samples = 0;
    for (k, j) in c.joints.iter().enumerate() {
        let ep = k as u32;
        rec.start(ep);
        let mut step = 0;
        for delta in [cfg.step, -cfg.step, 0.0] {
            let goal = (reset[k] + delta).clamp(j.min, j.max);
            // The runtime's convention: a sample's targets are the goals written right after
            // its read, i.e. in force until the next sample.
            rec.targets[k] = goal as f32;
            let r = read_all(s.bus()?, &ids)?;
            rec.record(ep, step, &r);
            step += 1;
            write_reg(s.bus()?, j.id, &table::GOAL_POSITION, j.to_ticks(goal)?.0)?;
            let start = Instant::now();
            let mut next = start;
            while start.elapsed().as_secs_f64() < cfg.hold {
                let r = read_all(s.bus()?, &ids)?;
                rec.record(ep, step, &r);
                step += 1;
                joint_samples += 1;
                next += period;
                if let Some(wait) = next.checked_duration_since(Instant::now()) {
                    std::thread::sleep(wait);
                }
            }
        }
        rec.end(ep);
    }
    // Valve coast-downs.
    let v = &c.valve;
    let mut coast_samples = 0;
    for (n, &ep) in coast_eps.iter().enumerate() {
        rec.start(ep);
        let bus = s.bus()?;
        let (p, _) = retry_transient(3, || bus.read_register(v.id, &table::PRESENT_POSITION))
            .with_context(|| format!("read the valve servo {}", v.id))?;
        let dir = if n % 2 == 0 { 1.0 } else { -1.0 };
        let goal = v.to_ticks(v.to_radians(Ticks(p)) + dir * 3.0)?.0.clamp(0, 4095);
        write_reg(s.bus()?, v.id, &table::GOAL_POSITION, goal)?;
        write_reg(s.bus()?, v.id, &table::TORQUE_ENABLE, 1)?;
        std::thread::sleep(Duration::from_secs_f64(cfg.spin_up));
        write_reg(s.bus()?, v.id, &table::TORQUE_ENABLE, 0)?;
        let start = Instant::now();
        let mut step = 0;
        let mut last = read_all(s.bus()?, &ids)?;
        while start.elapsed().as_secs_f64() < cfg.coast {
            // Only the valve's speed changes fast: read it alone, as fast as the bus goes.
            let bus = s.bus()?;
            let (vel, _) = retry_transient(3, || bus.read_register(v.id, &table::PRESENT_VELOCITY))
                .with_context(|| format!("read the valve servo {}", v.id))?;
            last[9].1 = vel;
            rec.record(ep, step, &last);
            step += 1;
            coast_samples += 1;
        }
        rec.end(ep);
    }
    s.release()?;
    let dropped = rec.sender.dropped();
    drop(rec);
    logger.finish().map_err(anyhow::Error::msg)?;
    if dropped > 0 {
        bail!("the logger dropped {dropped} samples; the log is incomplete");
    }
    Ok(ExciteReport {
        log: out.to_path_buf(),
        joint_samples,
        coast_samples,
    })
}

/// Per-joint identification.
#[derive(Debug, Clone, PartialEq)]
pub struct JointId {
    /// Joint name.
    pub name: &'static str,
    /// The gain fit, if the joint moved enough.
    pub servo: Option<ServoFit>,
    /// First-order time constant, s, and its RMS one-step error, rad.
    pub time_constant: Option<(f64, f64)>,
    /// Dead time, s: how long after a goal is written the servo acts on it (with the gain fit).
    pub delay: Option<f64>,
}

/// The longest servo dead time `sysid` looks for, s: three 10 Hz control periods, the longest
/// the simulator takes.
pub const MAX_DEAD_TIME_S: f64 = dclaw_sim::MAX_DELAY_S;

/// The finest step of the dead-time search, s.
const MIN_DEAD_TIME_STEP_S: f64 = 0.001;

/// One joint's gap-free run of ticks in one episode.
#[derive(Debug, Clone)]
struct Run {
    /// Position, rad.
    q: Vec<f64>,
    /// The goal written right after each sample's read, rad.
    goal: Vec<f64>,
    /// Velocity, rad/s.
    velocity: Vec<f64>,
    /// Motor torque, N·m.
    torque: Vec<f64>,
    /// Sample interval, s.
    dt: f64,
    /// The servo's Velocity Limit, rad/s.
    v_limit: f64,
}

impl Run {
    /// The delay `delay` s in this run's samples.
    fn samples_of(&self, delay: f64) -> usize {
        (delay / self.dt).round() as usize
    }

    /// The gain fit's samples: tick t against the goal in force over (t − 1, t], which a servo
    /// `delay` s late was written at tick t − 1 − delay/dt. Near Velocity Limit the servo
    /// tapers its drive, so those samples would misstate the gain and are left out.
    fn servo_samples(&self, delay: f64) -> impl Iterator<Item = ServoSample> + '_ {
        let d = self.samples_of(delay);
        (1 + d..self.q.len())
            .filter(|&t| self.velocity[t].abs() <= 0.8 * self.v_limit)
            .map(move |t| ServoSample {
                error: self.goal[t - 1 - d] - self.q[t],
                velocity: self.velocity[t],
                torque: self.torque[t],
            })
    }
}

/// What `sysid` found.
#[derive(Debug, Clone, PartialEq)]
pub struct Identification {
    /// Per joint.
    pub joints: Vec<JointId>,
    /// The valve hinge, if the logs hold coast-downs.
    pub valve: Option<ValveFit>,
    /// The calibration the logs were taken with (the first log's).
    pub calibration: Calibration,
    /// Warnings (skipped files, joints without excitation).
    pub warnings: Vec<String>,
}

impl Identification {
    /// The plant block: the median of the joints' gains and time constants, and the valve;
    /// a parameter whose fit is not physical (a negative gain, damping or friction: poor
    /// excitation, a wrong torque constant, a hinge that stops too soon to fit) is left out,
    /// and each one left out comes back with its reason, naming it. Never something to train on.
    pub fn plant(&self) -> (PlantParams, Vec<calib::CalibError>) {
        let mut p = self.plant_unchecked();
        let mut refused = Vec::new();
        // Drop the field `check` names, until what is left passes.
        while let Err(e) = p.check() {
            let calib::CalibError::Field { field, .. } = &e else {
                break;
            };
            match field.as_str() {
                "plant.kp" => p.kp = None,
                "plant.time_constant" => p.time_constant = None,
                "plant.delay" => p.delay = None,
                "plant.valve_damping" => p.valve_damping = None,
                "plant.valve_friction" => p.valve_friction = None,
                _ => break,
            }
            refused.push(e);
        }
        (p, refused)
    }

    fn plant_unchecked(&self) -> PlantParams {
        let median = |mut v: Vec<f64>| -> Option<f64> {
            if v.is_empty() {
                return None;
            }
            v.sort_by(f64::total_cmp);
            Some(v[v.len() / 2])
        };
        PlantParams {
            kp: median(self.joints.iter().filter_map(|j| j.servo.map(|s| s.kp)).collect()),
            time_constant: median(
                self.joints
                    .iter()
                    .filter_map(|j| j.time_constant.map(|t| t.0))
                    .collect(),
            ),
            delay: median(self.joints.iter().filter_map(|j| j.delay).collect()),
            valve_damping: self.valve.map(|v| v.damping),
            // A hinge with no friction fits to a small number of either sign. Within three
            // standard errors of zero (the regressor is sign ω, so the error is about
            // rms / √n) it is zero; further below, it is refused by `check`.
            valve_friction: self.valve.map(|v| {
                let noise = 3.0 * v.rms_residual / (v.samples.max(1) as f64).sqrt();
                if v.friction < 0.0 && v.friction >= -noise {
                    0.0
                } else {
                    v.friction
                }
            }),
        }
    }
}

/// Identifies the servos and the valve from runtime or excitation logs.
pub fn identify(
    logs: &[PathBuf],
    calib_override: Option<&Calibration>,
    torque_constant: f64,
) -> Result<Identification> {
    let mut warnings = Vec::new();
    let mut calibration: Option<Calibration> = calib_override.cloned();
    // Per joint: its gap-free runs of ticks, every episode's.
    let mut runs: Vec<Vec<Run>> = vec![Vec::new(); 9];
    let mut coasts: Vec<Vec<(f64, f64)>> = Vec::new();
    for path in logs {
        let name = path.display();
        let bytes = match std::fs::read(path) {
            Ok(b) => b,
            Err(e) => {
                warnings.push(format!("{name}: skipped, cannot read it: {e}"));
                continue;
            }
        };
        let log = match visa_runtime::controller::log::read(&bytes) {
            Ok(l) => l,
            Err(e) => {
                warnings.push(format!("{name}: skipped, {e}"));
                continue;
            }
        };
        warnings.extend(log.warnings.iter().map(|w| format!("{name}: {w}")));
        let c = match (&calib_override, log.metadata.get("calibration")) {
            (Some(c), _) => (*c).clone(),
            (None, Some(text)) => match Calibration::from_toml(text) {
                Ok(c) => c,
                Err(e) => {
                    warnings.push(format!("{name}: skipped, its calibration does not parse: {e}"));
                    continue;
                }
            },
            (None, None) => {
                warnings.push(format!(
                    "{name}: skipped, no calibration in its metadata (pass --calib)"
                ));
                continue;
            }
        };
        let coast_eps: Vec<u32> = log
            .metadata
            .get(COAST_KEY)
            .map(|s| s.split(',').filter_map(|x| x.trim().parse().ok()).collect())
            .unwrap_or_default();
        for e in &log.episodes {
            let n = e
                .joints
                .len()
                .min(e.targets.len())
                .min(e.velocities.len())
                .min(e.currents_ma.len());
            if coast_eps.contains(&e.number) {
                coasts.push(
                    e.times_ns
                        .iter()
                        .zip(&e.valve_velocity)
                        .map(|(t, w)| (*t as f64 * 1e-9, *w as f64))
                        .collect(),
                );
                continue;
            }
            if n < 3 {
                continue;
            }
            let dts: Vec<f64> = e
                .times_ns
                .windows(2)
                .map(|w| (w[1] as f64 - w[0] as f64) * 1e-9)
                .collect();
            let mut sorted = dts.clone();
            sorted.sort_by(f64::total_cmp);
            let dt = sorted.get(sorted.len() / 2).copied().unwrap_or(0.1);
            if !e.gaps.is_empty() {
                warnings.push(format!(
                    "{name}: episode {}: gaps at step(s) {:?}; no sample spans one",
                    e.number, e.gaps
                ));
            }
            // Each gap-free run of ticks on its own: a sample pairs tick t with tick t − 1.
            let segments: Vec<_> = e.segments().into_iter().map(|r| r.start..r.end.min(n)).collect();
            for (k, jc) in c.joints.iter().enumerate() {
                let v_limit = VelocityUnits(jc.model.default_value(&table::VELOCITY_LIMIT))
                    .to_rad_per_sec()
                    .0 as f64;
                for r in &segments {
                    runs[k].push(Run {
                        q: e.joints[r.clone()].iter().map(|q| q[k] as f64).collect(),
                        goal: e.targets[r.clone()].iter().map(|g| g[k] as f64).collect(),
                        velocity: e.velocities[r.clone()].iter().map(|v| v[k] as f64 * jc.scale).collect(),
                        torque: e.currents_ma[r.clone()]
                            .iter()
                            .map(|i| i[k] as f64 / 1000.0 * torque_constant * jc.scale)
                            .collect(),
                        dt,
                        v_limit,
                    });
                }
            }
        }
        calibration.get_or_insert(c);
    }
    let Some(calibration) = calibration else {
        bail!(
            "no usable log among {} file(s):\n  {}",
            logs.len(),
            warnings.join("\n  ")
        );
    };
    let mut joints = Vec::new();
    for (k, jc) in calibration.joints.iter().enumerate() {
        let ma = jc.model.milliamps_per_unit() as f64;
        let limit = jc.model.default_value(&table::CURRENT_LIMIT) as f64 * ma / 1000.0 * torque_constant;
        // The gain at every candidate dead time, in steps of the finest sample interval (at
        // least 1 ms, so a log whose clock barely moves cannot ask for millions of fits); the
        // one that explains the torque best is the servo's.
        let step = runs[k]
            .iter()
            .map(|r| r.dt)
            .fold(f64::INFINITY, f64::min)
            .max(MIN_DEAD_TIME_STEP_S);
        let delays: Vec<f64> = if step.is_finite() && step > 0.0 {
            (0..=(MAX_DEAD_TIME_S / step).round() as usize)
                .map(|d| d as f64 * step)
                .collect()
        } else {
            vec![0.0]
        };
        let fits: Vec<Option<ServoFit>> = delays
            .iter()
            .map(|&delay| {
                let samples: Vec<ServoSample> = runs[k].iter().flat_map(|r| r.servo_samples(delay)).collect();
                fit_servo(&samples, limit)
            })
            .collect();
        let chosen = best_dead_time(&fits);
        let (fit, delay) = match chosen {
            Some(d) => (fits[d], Some(delays[d])),
            None => {
                warnings.push(format!("{}: not enough excitation to fit its gain", JOINT_NAMES[k]));
                (None, None)
            }
        };
        // The time constant over all of the joint's runs, each with the goal taken after the
        // dead time; the median.
        let mut taus: Vec<(f64, f64)> = runs[k]
            .iter()
            .filter(|r| r.q.len() >= 3)
            .filter_map(|r| {
                let d = r.samples_of(delay.unwrap_or(0.0));
                let goal: Vec<f64> = (0..r.goal.len()).map(|t| r.goal[t.saturating_sub(d)]).collect();
                fit_time_constant(&r.q, &goal, r.dt)
            })
            .collect();
        taus.sort_by(|a, b| a.0.total_cmp(&b.0));
        joints.push(JointId {
            name: JOINT_NAMES[k],
            servo: fit,
            time_constant: taus.get(taus.len() / 2).copied(),
            delay,
        });
    }
    let inertia = dclaw_sim::DClawModel::robel().valve.inertia;
    let valve = fit_valve(&coasts, inertia, 0.3);
    if valve.is_none() {
        warnings
            .push("valve: not identified (no coast-down in the logs; `visa-calib excite` records them)".to_string());
    }
    Ok(Identification {
        joints,
        valve,
        calibration,
        warnings,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fit_that_is_not_physical_is_refused_by_name() {
        let id = |damping: f64, friction: f64| Identification {
            joints: Vec::new(),
            valve: Some(ValveFit {
                damping,
                friction,
                rms_residual: 0.0,
                samples: 100,
            }),
            calibration: Calibration::dclaw_default(),
            warnings: Vec::new(),
        };
        let (p, refused) = id(-0.02, 0.01).plant();
        assert_eq!(
            (p.valve_damping, p.valve_friction),
            (None, Some(0.01)),
            "the rest is kept"
        );
        assert!(refused[0].to_string().contains("`plant.valve_damping`"), "{refused:?}");
        let (p, refused) = id(0.02, -0.001).plant();
        assert_eq!((p.valve_damping, p.valve_friction), (Some(0.02), None));
        assert!(refused[0].to_string().contains("`plant.valve_friction`"), "{refused:?}");
        let (_, refused) = id(-0.02, -0.001).plant();
        assert_eq!(refused.len(), 2, "each refusal named: {refused:?}");
        // Within the fit's noise of zero, friction is zero.
        let noisy = Identification {
            valve: Some(ValveFit {
                damping: 0.02,
                friction: -0.0004,
                rms_residual: 0.002,
                samples: 100,
            }),
            ..id(0.0, 0.0)
        };
        assert_eq!(noisy.plant().0.valve_friction, Some(0.0));
        let (p, refused) = id(0.02, 0.01).plant();
        assert!(refused.is_empty());
        assert_eq!((p.valve_damping, p.valve_friction), (Some(0.02), Some(0.01)));
    }
}
