//! The virtual bus: servos, the servo model that drives a plant, and the instruction
//! semantics of Protocol 2.0 — who answers, in what order, and when.

use std::time::Duration;

use calib::{Calibration, JointCalibration};
use dynamixel::table::{self, Model};
use dynamixel::timing::{return_delay, wire_time};
use dynamixel::units::{Ticks, RAD_S_PER_VELOCITY_UNIT};
use dynamixel::{
    encode, BackupOp, ClearOp, DecodeError, ErrorNumber, HardwareErrorStatus, Instruction, Packet, PacketKind,
    PacketWriter, BROADCAST_ID, PREFIX_LEN,
};

use crate::drive::Drive;
use crate::faults::Injector;
use crate::plant::{DClawPlant, InertiaPlant, JointParams, Plant};
use crate::servo::VirtualServo;

/// Torque constant of the XH430 class, N·m/A (stall torque over stall current).
pub const TORQUE_CONSTANT: f64 = 1.5;
/// Position gain at the model's default Position P Gain: ROBEL's actuator kp, N·m/rad.
pub const NOMINAL_KP: f64 = 2.0;
/// Damping per unit of Position D Gain, N·m·s/rad.
pub const KD_PER_UNIT: f64 = 1e-4;
/// How steeply the drive tapers as the speed nears Velocity Limit, N·m·s/rad.
pub const VELOCITY_LIMIT_GAIN: f64 = 0.5;
/// Ambient temperature, °C.
pub const AMBIENT_C: f64 = 30.0;
/// Thermal time constant, s.
pub const THERMAL_TAU_S: f64 = 120.0;
/// Heating rate, °C/s per A²: 1 A held raises the servo by 40 °C at equilibrium.
pub const HEATING_C_PER_S_A2: f64 = 40.0 / THERMAL_TAU_S;
/// Supply voltage the servos report, V.
pub const SUPPLY_V: f64 = 12.0;
/// How long the torque may sit at the current limit before the servo reports overload, s.
pub const OVERLOAD_S: f64 = 2.0;

/// One reply and when it is due, counted from the moment the request's first byte was sent
/// (the request's own wire time included).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Reply {
    /// Due time after the request started: wire times, return delays and injected delays.
    pub after: Duration,
    /// The injected-delay part of `after`, which an unpaced server still honours.
    pub fault_delay: Duration,
    /// The bytes.
    pub bytes: Vec<u8>,
}

/// The (servo, address, data) blocks of a Sync Write or Bulk Write's parameters, up to the first
/// block that is cut short (empty for any other instruction).
fn write_blocks(instruction: Instruction, params: &[u8]) -> impl Iterator<Item = (u8, u16, &[u8])> + '_ {
    let u16_at = |k: usize| u16::from_le_bytes([params[k], params[k + 1]]);
    let (sync, mut k) = match instruction {
        Instruction::SyncWrite if params.len() >= 4 => (Some((u16_at(0), u16_at(2) as usize)), 4),
        Instruction::BulkWrite => (None, 0),
        _ => (None, params.len()),
    };
    core::iter::from_fn(move || {
        let (id, address, len, head) = match sync {
            // Sync: one address and length for all, then ID and data per servo.
            Some((address, len)) => (*params.get(k)?, address, len, 1),
            // Bulk: ID, address and length per servo, then its data.
            None if k + 5 <= params.len() => (params[k], u16_at(k + 1), u16_at(k + 3) as usize, 5),
            None => return None,
        };
        let data = params.get(k + head..k + head + len)?;
        k += head + len;
        Some((id, address, data))
    })
}

/// Per-servo state the bus keeps beside the control table.
#[derive(Debug, Clone)]
struct Motor {
    servo: VirtualServo,
    calib: JointCalibration,
    /// Motor torque in the joint frame, N·m.
    torque: f64,
    temperature: f64,
    saturated_for: f64,
    /// When the servo last received an instruction meant for it (its watchdog's clock).
    last_heard: Duration,
    /// Goal Position values (ticks) with when each was first seen, oldest first, while the
    /// drive has a latency: the front is the goal the servo acts on.
    goals: std::collections::VecDeque<(Duration, i32)>,
}

/// Virtual servos on one bus, driving a plant.
pub struct VirtualBus {
    motors: Vec<Motor>,
    plant: Box<dyn Plant>,
    time: Duration,
    physics_dt: Duration,
    baud: u32,
    faults: Injector,
    scratch: Vec<u8>,
    torques: Vec<f64>,
    /// Injected delay accumulated over the replies to the current request.
    fault_delay: Duration,
    /// Position gain at the default Position P Gain, N·m/rad.
    servo_kp: f64,
    /// Set when the plant's state stopped being finite; the registers then keep their last values.
    diverged: Option<PlantDiverged>,
    /// The drive's imperfections (none by default).
    drive: Drive,
}

/// The plant's state is no longer a number (NaN or infinite): the simulation has blown up, and
/// nothing the servos could report would be true.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("the plant diverged at t = {time:?}: joint {joint} (servo {id}) is at {position} rad, {velocity} rad/s")]
pub struct PlantDiverged {
    /// Plant time.
    pub time: Duration,
    /// The joint index.
    pub joint: usize,
    /// Its servo.
    pub id: u8,
    /// Its position.
    pub position: f64,
    /// Its velocity.
    pub velocity: f64,
}

impl std::fmt::Debug for VirtualBus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VirtualBus")
            .field("ids", &self.ids())
            .field("time", &self.time)
            .field("baud", &self.baud)
            .finish_non_exhaustive()
    }
}

impl VirtualBus {
    /// Servos `servos`, joint `i` of `plant` behind servo `i`, ticks mapped by `calib[i]`.
    pub fn new(
        servos: Vec<VirtualServo>,
        calib: Vec<JointCalibration>,
        plant: Box<dyn Plant>,
        baud: u32,
        faults: Injector,
    ) -> VirtualBus {
        assert_eq!(servos.len(), calib.len(), "one calibration per servo");
        assert_eq!(servos.len(), plant.joints(), "one plant joint per servo");
        let motors: Vec<Motor> = servos
            .into_iter()
            .zip(calib)
            .map(|(servo, calib)| Motor {
                servo,
                calib,
                torque: 0.0,
                temperature: AMBIENT_C,
                saturated_for: 0.0,
                last_heard: Duration::ZERO,
                goals: std::collections::VecDeque::new(),
            })
            .collect();
        let n = motors.len();
        let mut bus = VirtualBus {
            motors,
            plant,
            time: Duration::ZERO,
            physics_dt: Duration::from_micros(500),
            baud,
            faults,
            scratch: Vec::new(),
            torques: vec![0.0; n],
            fault_delay: Duration::ZERO,
            servo_kp: NOMINAL_KP,
            diverged: None,
            drive: Drive::default(),
        };
        bus.update_registers();
        bus
    }

    /// The D'Claw: XH430-V350 servos 10-12, 20-22, 30-32 and the valve motor 50, mapped with
    /// `calib`, driving the D'Claw simulator (fingers, valve, contacts) with the fingers at
    /// ROBEL's reset pose (0, −π/3, π/3) and the valve at 0.
    ///
    /// A `plant` block in `calib` sets the claw's true dynamics: the servos' position gain
    /// (`kp`, at the default Position P Gain), their dead time (`delay`: each goal acts that
    /// long after it is written, unless [`VirtualBus::with_drive`] gives a latency) and the
    /// valve hinge's damping and friction. Its `time_constant` is not modelled: the virtual
    /// servos are PD laws, not first-order lags.
    pub fn dclaw(calib: &Calibration, baud: u32, faults: Injector) -> VirtualBus {
        let servos = calib.all().map(|j| VirtualServo::new(j.id, Model::Xh430V350)).collect();
        let centre = calib
            .plant
            .as_ref()
            .map(dclaw_sim::PlantCentre::from_plant)
            .unwrap_or_default();
        let plant = DClawPlant::with_valve(
            dclaw_sim::task::RESET_POSE,
            0.0,
            centre.valve_damping,
            centre.valve_friction,
        );
        let mut bus = Self::new(servos, calib.all().copied().collect(), Box::new(plant), baud, faults);
        bus.servo_kp = centre.kp;
        // `Calibration::load` checked it (finite, 0–0.5 s); a hand-built one out of range has none.
        bus.drive.latency = Duration::try_from_secs_f64(centre.delay).unwrap_or_default();
        bus
    }

    /// Generic servos `ids` of `model`, each moving a small inertia, 0 rad at tick 2048.
    pub fn servos(ids: &[u8], model: Model, baud: u32, faults: Injector) -> VirtualBus {
        let calib: Vec<JointCalibration> = ids
            .iter()
            .map(|&id| JointCalibration {
                id,
                model,
                offset: -std::f64::consts::PI,
                scale: 1.0,
                min: -std::f64::consts::PI,
                max: std::f64::consts::PI,
                max_velocity: f64::INFINITY,
            })
            .collect();
        let params = ids
            .iter()
            .map(|_| JointParams {
                inertia: 0.0015,
                damping: 0.1,
                friction: 0.003,
                limits: None,
            })
            .collect();
        let plant = InertiaPlant::new(params, vec![0.0; ids.len()]);
        let servos = ids.iter().map(|&id| VirtualServo::new(id, model)).collect();
        Self::new(servos, calib, Box::new(plant), baud, faults)
    }

    /// Gives every servo `drive`'s imperfections (current-loop lag, dead band, gearbox
    /// friction, latency), so that the claw is no longer the model `sysid` fits. A drive
    /// without a latency keeps the plant's dead time.
    pub fn with_drive(mut self, drive: Drive) -> VirtualBus {
        let latency = if drive.latency.is_zero() {
            self.drive.latency
        } else {
            drive.latency
        };
        self.drive = Drive { latency, ..drive };
        self
    }

    /// Time since start.
    pub fn time(&self) -> Duration {
        self.time
    }

    /// Baud rate replies are timed at.
    pub fn baud(&self) -> u32 {
        self.baud
    }

    /// IDs in bus order.
    pub fn ids(&self) -> Vec<u8> {
        self.motors.iter().map(|m| m.servo.id()).collect()
    }

    /// Servo `id`.
    pub fn servo(&self, id: u8) -> Option<&VirtualServo> {
        self.motors.iter().find(|m| m.servo.id() == id).map(|m| &m.servo)
    }

    /// Servo `id`, mutably (test fixtures).
    pub fn servo_mut(&mut self, id: u8) -> Option<&mut VirtualServo> {
        self.motors
            .iter_mut()
            .find(|m| m.servo.id() == id)
            .map(|m| &mut m.servo)
    }

    /// The plant.
    pub fn plant(&self) -> &dyn Plant {
        self.plant.as_ref()
    }

    /// Joint angle behind servo `id`, rad.
    pub fn joint_angle(&self, id: u8) -> Option<f64> {
        let i = self.motors.iter().position(|m| m.servo.id() == id)?;
        Some(self.plant.position(i))
    }

    /// Servo `id`'s temperature, °C.
    pub fn temperature(&self, id: u8) -> Option<f64> {
        self.motors.iter().find(|m| m.servo.id() == id).map(|m| m.temperature)
    }

    /// Whether the adapter has disappeared (fault `hangup`).
    pub fn hung_up(&self) -> bool {
        self.faults.hung_up(self.time)
    }

    /// Advances time by `dt`: servo model, plant, heat, faults, then the present-value registers.
    /// `Err` once the plant's state is not finite (and from then on): a harness that reported
    /// such a state as positions would lie to the client.
    pub fn advance(&mut self, dt: Duration) -> Result<(), PlantDiverged> {
        if let Some(d) = &self.diverged {
            return Err(d.clone());
        }
        let end = self.time + dt;
        while self.time < end {
            let h = self.physics_dt.min(end - self.time);
            self.step(h.as_secs_f64());
            self.time += h;
        }
        self.update_registers();
        self.diverged.clone().map_or(Ok(()), Err)
    }

    fn step(&mut self, h: f64) {
        for (j, m) in self.motors.iter_mut().enumerate() {
            let id = m.servo.id();
            // The watchdog counts only while torque is on.
            if !m.servo.torque_enabled() {
                m.last_heard = self.time;
            }
            m.servo.watch(self.time.saturating_sub(m.last_heard));
            let due = self.faults.hardware(id, self.time);
            if due & !m.servo.hardware_errors().0 != 0 {
                m.servo.force_hardware_error(due);
            }
            let q = self.plant.position(j);
            let v = self.plant.velocity(j);
            let ma = m.servo.model().milliamps_per_unit() as f64;
            let tau_max = m.servo.get(&table::CURRENT_LIMIT) as f64 * ma / 1000.0 * TORQUE_CONSTANT;
            let command = if m.servo.torque_enabled() {
                let written = m.servo.get(&table::GOAL_POSITION);
                let goal = m.calib.to_radians(Ticks(delayed_goal(
                    &mut m.goals,
                    written,
                    self.time,
                    self.drive.latency,
                )));
                let p_gain = m.servo.get(&table::POSITION_P_GAIN) as f64;
                let kp = self.servo_kp * p_gain / m.servo.model().default_value(&table::POSITION_P_GAIN) as f64;
                let kd = KD_PER_UNIT * m.servo.get(&table::POSITION_D_GAIN) as f64;
                let mut tau = (kp * (goal - q) - kd * v).clamp(-tau_max, tau_max);
                // Near the velocity limit the drive in the direction of motion tapers off, so
                // that the servo holds the limit instead of exceeding it.
                let v_limit = m.servo.get(&table::VELOCITY_LIMIT) as f64 * RAD_S_PER_VELOCITY_UNIT as f64;
                if tau * v > 0.0 {
                    let cap = (VELOCITY_LIMIT_GAIN * (v_limit - v.abs())).max(0.0);
                    tau = tau.signum() * tau.abs().min(cap);
                }
                self.drive.after_deadband(tau)
            } else {
                0.0
            };
            // The current loop lags its command; Present Current reports the drive's torque,
            // while the joint also feels the gearbox's friction, which no register shows.
            m.torque = self.drive.follow(m.torque, command, h);
            // Heat: I²-heating, relaxing toward ambient.
            let amps = m.torque.abs() / TORQUE_CONSTANT;
            let heat = HEATING_C_PER_S_A2 * self.faults.heat_factor(id) * amps * amps;
            m.temperature += (heat - (m.temperature - AMBIENT_C) / THERMAL_TAU_S) * h;
            if m.temperature > m.servo.get(&table::TEMPERATURE_LIMIT) as f64 {
                m.servo.raise_hardware_error(HardwareErrorStatus::OVERHEATING);
            }
            m.saturated_for = if tau_max > 0.0 && m.torque.abs() >= 0.999 * tau_max {
                m.saturated_for + h
            } else {
                0.0
            };
            if m.saturated_for > OVERLOAD_S {
                m.servo.raise_hardware_error(HardwareErrorStatus::OVERLOAD);
            }
            self.torques[j] = m.torque + self.drive.friction(v);
        }
        self.plant.step(&self.torques, h);
    }

    fn update_registers(&mut self) {
        // Torque off: the next goal acts at once (the queue only delays changes seen while on).
        for m in &mut self.motors {
            if !m.servo.torque_enabled() {
                m.goals.clear();
            }
        }
        let ms = self.time.as_millis() as i32;
        for (j, m) in self.motors.iter_mut().enumerate() {
            let s = &mut m.servo;
            let (position, velocity) = (self.plant.position(j), self.plant.velocity(j));
            let ticks = match m.calib.to_ticks(position) {
                Ok(t) if velocity.is_finite() => t,
                _ => {
                    self.diverged.get_or_insert(PlantDiverged {
                        time: self.time,
                        joint: j,
                        id: s.id(),
                        position,
                        velocity,
                    });
                    continue;
                }
            };
            let servo_v = velocity * m.calib.scale;
            let vel_units = (servo_v / RAD_S_PER_VELOCITY_UNIT as f64).round() as i32;
            let ma = s.model().milliamps_per_unit() as f64;
            let servo_tau = m.torque * m.calib.scale;
            let current = (servo_tau / TORQUE_CONSTANT * 1000.0 / ma)
                .round()
                .clamp(i16::MIN as f64, i16::MAX as f64) as i32;
            let tau_max = s.get(&table::CURRENT_LIMIT) as f64 * ma / 1000.0 * TORQUE_CONSTANT;
            let pwm = if tau_max > 0.0 {
                (servo_tau / tau_max * 885.0).round() as i32
            } else {
                0
            };
            s.set(&table::PRESENT_POSITION, ticks.0);
            s.set(&table::PRESENT_VELOCITY, vel_units);
            s.set(&table::PRESENT_CURRENT, current);
            s.set(&table::PRESENT_PWM, pwm.clamp(-885, 885));
            s.set(&table::PRESENT_INPUT_VOLTAGE, (SUPPLY_V * 10.0).round() as i32);
            s.set(
                &table::PRESENT_TEMPERATURE,
                m.temperature.round().clamp(0.0, 255.0) as i32,
            );
            let moving = vel_units.abs() > s.get(&table::MOVING_THRESHOLD);
            s.set(&table::MOVING, moving as i32);
            s.set(&table::REALTIME_TICK, ms.rem_euclid(32768));
            let goal = s.get(&table::GOAL_POSITION);
            s.set(&table::POSITION_TRAJECTORY, goal);
        }
    }

    fn index(&self, id: u8) -> Option<usize> {
        self.motors.iter().position(|m| m.servo.id() == id)
    }

    /// Indices of the servos that receive a packet to `id` now (all answering ones for the
    /// broadcast ID).
    fn receivers(&self, id: u8) -> Vec<usize> {
        self.motors
            .iter()
            .enumerate()
            .filter(|(_, m)| (id == BROADCAST_ID || m.servo.id() == id) && self.faults.answers(m.servo.id(), self.time))
            .map(|(i, _)| i)
            .collect()
    }

    fn listening(&self, id: u8) -> Option<usize> {
        self.index(id)
            .filter(|&i| self.faults.answers(self.motors[i].servo.id(), self.time))
    }

    /// Answers what a decoder found in the request stream: a packet (timed from its own
    /// length), or a packet whose CRC failed (the servo it names reports a CRC error, timed
    /// from the damaged packet's length); other garbage gets no answer. The one entry point
    /// of `serve` and [`crate::InProcess`].
    pub fn answer(&mut self, found: Result<Packet<'_>, DecodeError>) -> Vec<Reply> {
        match found {
            Ok(p) => {
                let len = PREFIX_LEN + 1 + p.params().len() + 2;
                self.handle(&p, len)
            }
            Err(DecodeError::Crc { id, len, .. }) => self.handle_corrupt(id, len as usize),
            Err(_) => Vec::new(),
        }
    }

    /// Answers a request whose CRC failed: the servo it names reports a CRC error.
    pub fn handle_corrupt(&mut self, id: u8, request_len: usize) -> Vec<Reply> {
        let mut out = Vec::new();
        self.fault_delay = Duration::ZERO;
        if let Some(i) = self.listening(id) {
            if self.motors[i].servo.get(&table::STATUS_RETURN_LEVEL) == 2 {
                let mut t = wire_time(request_len, self.baud);
                self.push_status(&mut out, &mut t, i, Some(ErrorNumber::Crc), &[]);
            }
        }
        out
    }

    fn push_bytes(&mut self, out: &mut Vec<Reply>, t: &mut Duration, i: usize, mut bytes: Vec<u8>, fault_ids: &[u8]) {
        let rd = return_delay(self.motors[i].servo.get(&table::RETURN_DELAY_TIME) as u8);
        let own = [self.motors[i].servo.id()];
        let ids = if fault_ids.is_empty() { &own[..] } else { fault_ids };
        let plan = self.faults.reply_from(ids, bytes.len());
        // The servo takes its return delay and the wire time whether or not the bytes survive.
        *t += rd + wire_time(bytes.len(), self.baud) + plan.delay;
        self.fault_delay += plan.delay;
        if plan.drop {
            return;
        }
        if plan.corrupt_crc {
            let n = bytes.len();
            bytes[n - 1] ^= 0x5A;
        }
        if let Some(k) = plan.truncate_at {
            bytes.truncate(k);
        }
        if plan.noise > 0 {
            let mut noisy = self.faults.noise_bytes(plan.noise);
            *t += wire_time(plan.noise, self.baud);
            noisy.extend(bytes);
            bytes = noisy;
        }
        out.push(Reply {
            after: *t,
            fault_delay: self.fault_delay,
            bytes,
        });
    }

    fn push_status(
        &mut self,
        out: &mut Vec<Reply>,
        t: &mut Duration,
        i: usize,
        error: Option<ErrorNumber>,
        params: &[u8],
    ) {
        let s = &self.motors[i].servo;
        let mut buf = vec![0u8; 2 * params.len() + 16];
        let bytes = encode::status(&mut buf, s.id(), s.status(error), params)
            .expect("buffer sized for stuffing")
            .to_vec();
        self.push_bytes(out, t, i, bytes, &[]);
    }

    /// Answers one request: applies it to the servos it addresses and returns the replies,
    /// each with its due time.
    pub fn handle(&mut self, p: &Packet<'_>, request_len: usize) -> Vec<Reply> {
        let PacketKind::Instruction(code) = p.kind() else {
            return Vec::new();
        };
        let mut out = Vec::new();
        self.fault_delay = Duration::ZERO;
        let mut t = wire_time(request_len, self.baud);
        let id = p.id();
        let params = p.params();
        let u16_at = |k: usize| u16::from_le_bytes([params[k], params[k + 1]]);
        let srl = |bus: &Self, i: usize| bus.motors[i].servo.get(&table::STATUS_RETURN_LEVEL);
        let unicast = id != BROADCAST_ID;

        self.hear(id, params, code);
        let Some(instruction) = Instruction::from_code(code) else {
            if let Some(i) = self.listening(id).filter(|&i| srl(self, i) == 2) {
                self.push_status(&mut out, &mut t, i, Some(ErrorNumber::Instruction), &[]);
            }
            return out;
        };

        // Instructions with one status per addressed servo.
        let answer = |bus: &mut Self, out: &mut Vec<Reply>, t: &mut Duration, i: usize, r: Result<(), ErrorNumber>| {
            if unicast && srl(bus, i) == 2 {
                bus.push_status(out, t, i, r.err(), &[]);
            }
        };
        match instruction {
            Instruction::Ping => {
                for i in self.receivers(id) {
                    let s = &self.motors[i].servo;
                    let mut buf = [0u8; 32];
                    let bytes = encode::ping_status(
                        &mut buf,
                        s.id(),
                        s.status(None),
                        s.model().number(),
                        s.get(&table::FIRMWARE_VERSION) as u8,
                    )
                    .expect("fits")
                    .to_vec();
                    self.push_bytes(&mut out, &mut t, i, bytes, &[]);
                }
            }
            Instruction::Read => {
                let Some(i) = self.listening(id).filter(|_| unicast) else {
                    return out;
                };
                if srl(self, i) == 0 {
                    return out;
                }
                if params.len() != 4 {
                    self.push_status(&mut out, &mut t, i, Some(ErrorNumber::DataLength), &[]);
                    return out;
                }
                let mut data = std::mem::take(&mut self.scratch);
                match self.motors[i].servo.read(u16_at(0), u16_at(2), &mut data) {
                    Ok(()) => self.push_status(&mut out, &mut t, i, None, &data),
                    Err(e) => self.push_status(&mut out, &mut t, i, Some(e), &[]),
                }
                self.scratch = data;
            }
            Instruction::Write | Instruction::RegWrite => {
                for i in self.receivers(id) {
                    let r = if params.len() < 3 {
                        Err(ErrorNumber::DataLength)
                    } else if instruction == Instruction::Write {
                        self.motors[i].servo.write(u16_at(0), &params[2..])
                    } else {
                        self.motors[i].servo.reg_write(u16_at(0), &params[2..])
                    };
                    answer(self, &mut out, &mut t, i, r);
                }
            }
            Instruction::Action => {
                for i in self.receivers(id) {
                    let r = self.motors[i].servo.action();
                    answer(self, &mut out, &mut t, i, r);
                }
            }
            Instruction::FactoryReset => {
                let mode = params.first().copied().unwrap_or(0xFF);
                // Servos ignore a broadcast reset-all, which would give every servo ID 1.
                if !unicast && mode == 0xFF {
                    return out;
                }
                for i in self.receivers(id) {
                    let r = if params.len() == 1 {
                        self.motors[i].servo.factory_reset(mode)
                    } else {
                        Err(ErrorNumber::DataLength)
                    };
                    answer(self, &mut out, &mut t, i, r);
                }
            }
            Instruction::Reboot => {
                for i in self.receivers(id) {
                    answer(self, &mut out, &mut t, i, Ok(()));
                    self.motors[i].servo.reboot();
                    self.motors[i].saturated_for = 0.0;
                }
            }
            Instruction::Clear => {
                for i in self.receivers(id) {
                    let r = match ClearOp::from_params(params) {
                        Some(ClearOp::MultiTurn) => self.motors[i].servo.clear_multi_turn(),
                        // X430 firmware has no error clear; a reboot clears errors.
                        Some(ClearOp::Errors) => Err(ErrorNumber::Instruction),
                        None => Err(ErrorNumber::DataRange),
                    };
                    answer(self, &mut out, &mut t, i, r);
                }
            }
            Instruction::ControlTableBackup => {
                for i in self.receivers(id) {
                    let r = match BackupOp::from_params(params) {
                        Some(op) => self.motors[i].servo.backup(op == BackupOp::Restore),
                        None => Err(ErrorNumber::DataRange),
                    };
                    answer(self, &mut out, &mut t, i, r);
                }
            }
            Instruction::SyncWrite | Instruction::BulkWrite => {
                if unicast {
                    return out;
                }
                for (sid, address, data) in write_blocks(instruction, params) {
                    if let Some(i) = self.listening(sid) {
                        // No reply: a refused write only shows in later reads.
                        let _ = self.motors[i].servo.write(address, data);
                    }
                }
            }
            Instruction::SyncRead | Instruction::FastSyncRead => {
                if unicast || params.len() < 5 {
                    return out;
                }
                let (address, len) = (u16_at(0), u16_at(2));
                let entries: Vec<(u8, u16, u16)> = params[4..].iter().map(|&sid| (sid, address, len)).collect();
                self.group_read(&mut out, &mut t, &entries, instruction == Instruction::FastSyncRead);
            }
            Instruction::BulkRead | Instruction::FastBulkRead => {
                if unicast || params.is_empty() || !params.len().is_multiple_of(5) {
                    return out;
                }
                let entries: Vec<(u8, u16, u16)> = params
                    .chunks(5)
                    .map(|c| (c[0], u16::from_le_bytes([c[1], c[2]]), u16::from_le_bytes([c[3], c[4]])))
                    .collect();
                self.group_read(&mut out, &mut t, &entries, instruction == Instruction::FastBulkRead);
            }
        }
        out
    }

    /// Feeds the watchdog of each connected servo an instruction is meant for: the one it is
    /// addressed to, each servo a sync or bulk instruction lists, or every servo for another
    /// broadcast.
    /// (Stricter than counting every packet on the wire, so what passes here passes there.)
    fn hear(&mut self, id: u8, params: &[u8], code: u8) {
        let now = self.time;
        let listed: Vec<u8> = match Instruction::from_code(code) {
            _ if id != BROADCAST_ID => vec![id],
            Some(Instruction::SyncRead | Instruction::FastSyncRead) => params.get(4..).unwrap_or_default().to_vec(),
            Some(i @ (Instruction::SyncWrite | Instruction::BulkWrite)) => {
                write_blocks(i, params).map(|(id, _, _)| id).collect()
            }
            Some(Instruction::BulkRead | Instruction::FastBulkRead) => params.iter().step_by(5).copied().collect(),
            _ => self.ids(),
        };
        // A servo cut off the bus (fault `unplug`, `disconnect`) hears nothing: that is what
        // its watchdog is for.
        let faults = &self.faults;
        for m in self
            .motors
            .iter_mut()
            .filter(|m| listed.contains(&m.servo.id()) && faults.answers(m.servo.id(), now))
        {
            m.last_heard = now;
        }
    }

    /// Sync, bulk and their fast variants: each listed servo reads its block; plain variants
    /// answer one packet each, in list order; fast variants share one packet, which breaks off
    /// at the first servo that does not answer.
    fn group_read(&mut self, out: &mut Vec<Reply>, t: &mut Duration, entries: &[(u8, u16, u16)], fast: bool) {
        let mut data = Vec::new();
        if !fast {
            for &(sid, address, len) in entries {
                let Some(i) = self.listening(sid) else {
                    continue;
                };
                if self.motors[i].servo.get(&table::STATUS_RETURN_LEVEL) == 0 {
                    continue;
                }
                match self.motors[i].servo.read(address, len, &mut data) {
                    Ok(()) => self.push_status(out, t, i, None, &data),
                    Err(e) => self.push_status(out, t, i, Some(e), &[]),
                }
            }
            return;
        }
        let total: usize = entries.iter().map(|e| e.2 as usize).sum();
        // Error and ID per segment, a CRC between segments, the error byte and CRC at the end:
        // blocks that add up past one packet's 16-bit length field fit no reply, and the
        // first servo says so instead.
        if 4 * entries.len() + total + 3 > u16::MAX as usize {
            if let Some(i) = entries.first().and_then(|e| self.listening(e.0)) {
                self.push_status(out, t, i, Some(ErrorNumber::DataLength), &[]);
            }
            return;
        }
        let mut buf = vec![0u8; 16 + 4 * entries.len() + total];
        let mut w = PacketWriter::fast_status(&mut buf, entries.len(), total);
        let mut complete = true;
        let mut first = None;
        let ids: Vec<u8> = entries.iter().map(|e| e.0).collect();
        for (k, &(sid, address, len)) in entries.iter().enumerate() {
            let Some(i) = self
                .listening(sid)
                .filter(|&i| self.motors[i].servo.get(&table::STATUS_RETURN_LEVEL) > 0)
            else {
                complete = false;
                break;
            };
            first.get_or_insert(i);
            let s = &self.motors[i].servo;
            let (error, bytes) = match s.read(address, len, &mut data) {
                Ok(()) => (s.status(None), &data[..]),
                // Keep the layout: a refused segment still carries its declared length.
                Err(e) => {
                    data.clear();
                    data.resize(len as usize, 0);
                    (s.status(Some(e)), &data[..])
                }
            };
            w.fast_segment(error, sid, bytes, k + 1 == entries.len());
        }
        let Some(first) = first else { return };
        let bytes = if complete {
            match w.finish() {
                Ok(b) => b.to_vec(),
                // Checked above; kept so that a layout error can never panic the server.
                Err(_) => {
                    self.push_status(out, t, first, Some(ErrorNumber::DataLength), &[]);
                    return;
                }
            }
        } else {
            // The chain broke: what was sent so far, without a valid end.
            w.partial().to_vec()
        };
        self.push_bytes(out, t, first, bytes, &ids);
        // Every servo in the chain adds its return delay.
        for &(sid, _, _) in entries.iter().skip(1) {
            if let Some(i) = self.index(sid) {
                *t += return_delay(self.motors[i].servo.get(&table::RETURN_DELAY_TIME) as u8);
            }
        }
        if let Some(last) = out.last_mut() {
            last.after = *t;
        }
    }
}
/// The goal (ticks) a servo whose drive has `latency` acts on at `now`, the register holding
/// `written`: each new value joins `queue` when first seen and takes over `latency` later.
/// With an empty queue (start-up, or torque just switched on) the present goal acts at once.
fn delayed_goal(
    queue: &mut std::collections::VecDeque<(Duration, i32)>,
    written: i32,
    now: Duration,
    latency: Duration,
) -> i32 {
    if latency.is_zero() {
        return written;
    }
    match queue.back() {
        None => queue.push_back((now.saturating_sub(latency), written)),
        Some(&(_, last)) if last != written => queue.push_back((now, written)),
        Some(_) => {}
    }
    while queue.len() > 1 && queue[1].0 + latency <= now {
        queue.pop_front();
    }
    queue[0].1
}
