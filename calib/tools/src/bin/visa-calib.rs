//! `visa-calib`: calibration files for the D'Claw.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result};
use calib::{Calibration, JOINT_NAMES};
use calib_tools::{write_reg, Session};
use clap::{Parser, Subcommand};
use dynamixel::bus::{retry_transient, Bus, BusConfig};
use dynamixel::table;
use dynamixel::transport::SerialTransport;
use dynamixel::units::Ticks;

#[derive(Parser, Debug)]
#[command(
    name = "visa-calib",
    version,
    about = "Calibration files for the D'Claw: servo IDs, models, offsets, signs, limits, valve zero, plant parameters",
    long_about = "Calibration files for the D'Claw: servo IDs and models, offsets and signs (q = ticks·2π/4096·sign + \
                  offset), position and velocity limits, the valve zero, and identified plant parameters. The same \
                  file is read by visa-runtime --calib and hil serve --calib.\n\n`zero`, `valve-zero`, `check` and \
                  `excite` work over the claw's bus; `sysid` fits the plant (servo gain, time constant and dead \
                  time, valve damping and friction) from visa-runtime or excite logs, for visa-train train --plant.\n\n\
                  `check` and `excite` turn torque off on every servo on every way out (done, error, SIGINT or \
                  SIGTERM, which stop them at their next bus access) and read it back; `check` restores the \
                  gains it lowered. Exit codes: 0 done, 1 failed, 7 a servo's torque could not be confirmed \
                  off (cut the claw's power)."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// The claw's bus.
#[derive(clap::Args, Debug)]
struct BusArgs {
    /// Serial device of the bus.
    #[arg(long)]
    port: PathBuf,
    /// Bus baud rate.
    #[arg(long, default_value_t = 1_000_000)]
    baud: u32,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Validate a calibration file and print it as a table.
    Show {
        /// The file.
        file: PathBuf,
    },
    /// Measure joint offsets: with the claw held in the reset pose (0, −π/3, π/3 per finger),
    /// read every joint servo and write a calibration whose offsets map those ticks to the pose.
    Zero {
        #[command(flatten)]
        bus: BusArgs,
        /// Where to write the calibration.
        #[arg(long)]
        out: PathBuf,
        /// Start from this file's IDs, models, signs and limits (default: ROBEL's).
        #[arg(long)]
        from: Option<PathBuf>,
        /// Do not wait for Enter: the claw is already in the reset pose (scripts, tests).
        #[arg(long)]
        yes: bool,
    },
    /// Measure the valve zero: with the valve's mark aligned with +x, read the valve servo and
    /// store the offset that makes that angle 0, in place.
    ValveZero {
        #[command(flatten)]
        bus: BusArgs,
        /// The calibration file to update.
        #[arg(long)]
        calib: PathBuf,
        /// Do not wait for Enter: the mark is already aligned.
        #[arg(long)]
        yes: bool,
    },
    /// A slow, low-torque sweep of each joint inside its calibrated limits, reporting joints that
    /// do not follow or that hit something (a wrong offset or sign shows up as a stop reached
    /// inside the limits). Exit status 1 if any joint has a problem.
    Check {
        #[command(flatten)]
        bus: BusArgs,
        /// The calibration to check.
        #[arg(long)]
        calib: PathBuf,
        /// Sweep speed, rad/s.
        #[arg(long, default_value_t = 0.6)]
        speed: f64,
        /// Only these joints, comma-separated (`finger2_base,finger1_middle`); default all.
        #[arg(long)]
        joints: Option<String>,
        /// Do not wait for Enter before moving.
        #[arg(long)]
        yes: bool,
    },
    /// A scripted excitation run for system identification, logged to MCAP: steps of each
    /// finger joint around the reset pose, then valve spins with the valve motor and
    /// coast-downs with it off (fingers at the reset pose, clear of the valve).
    Excite {
        #[command(flatten)]
        bus: BusArgs,
        /// The claw's calibration (default: ROBEL's).
        #[arg(long)]
        calib: Option<PathBuf>,
        /// The MCAP log to write.
        #[arg(long, default_value = "excite.mcap")]
        out: PathBuf,
        /// Step of each joint, rad.
        #[arg(long, default_value_t = 0.25)]
        step: f64,
        /// Do not wait for Enter before moving.
        #[arg(long)]
        yes: bool,
    },
    /// Fit the plant from logs (visa-runtime runs or `excite`): each joint's servo gain kp
    /// (from Present Current against the position error) and dead time (how long it waits
    /// before acting on a new goal, up to 0.3 s: the delay whose gain fit explains the current
    /// best), its first-order time constant, and the valve hinge's damping and friction (from
    /// coast-downs); report the fit errors and write the calibration with its [plant] block.
    Sysid {
        /// MCAP logs.
        #[arg(required = true)]
        logs: Vec<PathBuf>,
        /// Where to write the calibration with the identified plant.
        #[arg(long)]
        out: PathBuf,
        /// The calibration the logs were taken with (default: the one in their metadata).
        #[arg(long)]
        calib: Option<PathBuf>,
        /// Servo torque constant, N·m/A (XH430: 1.5).
        #[arg(long, default_value_t = calib_tools::XH430_TORQUE_CONSTANT)]
        torque_constant: f64,
    },
    /// Write ROBEL's default calibration (the map of docs/dclaw.md) to a file.
    Default {
        /// Where to write it.
        #[arg(long)]
        out: PathBuf,
    },
}

fn show(c: &Calibration) {
    println!(
        "{:<16} {:>4} {:<11} {:>10} {:>5} {:>8} {:>8} {:>9}  zero tick",
        "joint", "id", "model", "offset", "sign", "min", "max", "max vel"
    );
    for (j, name) in c.joints.iter().zip(JOINT_NAMES) {
        println!(
            "{:<16} {:>4} {:<11} {:>10.4} {:>5} {:>8.3} {:>8.3} {:>9.3}  {}",
            name,
            j.id,
            j.model.name(),
            j.offset,
            j.scale,
            j.min,
            j.max,
            j.max_velocity,
            j.to_ticks(0.0).map_or_else(|e| e.to_string(), |t| t.0.to_string())
        );
    }
    let v = &c.valve;
    println!(
        "{:<16} {:>4} {:<11} {:>10.4} {:>5}   valve zero at tick {}",
        "valve",
        v.id,
        v.model.name(),
        v.offset,
        v.scale,
        v.to_ticks(0.0).map_or_else(|e| e.to_string(), |t| t.0.to_string())
    );
    match &c.plant {
        Some(p) => println!("plant parameters: {p:?}"),
        None => println!("plant parameters: none (nominal simulator)"),
    }
}

/// Waits for Enter after telling the user what to do, unless `yes`.
fn confirm(what: &str, yes: bool) -> Result<()> {
    if yes {
        return Ok(());
    }
    eprint!("{what}, then press Enter (Ctrl-C to abort) ");
    let mut line = String::new();
    std::io::stdin().read_line(&mut line).context("read stdin")?;
    Ok(())
}

fn open_bus(args: &BusArgs) -> Result<Bus<SerialTransport>> {
    let (port, baud) = (&args.port, args.baud);
    let t = SerialTransport::open(port, baud).with_context(|| format!("open {} at {baud} baud", port.display()))?;
    if let Some(w) = t.latency_timer().warning() {
        eprintln!("visa-calib: warning: {w}");
    }
    // Calibration is slow work: a generous margin, so a busy host never fails a measurement.
    Ok(Bus::with_config(
        t,
        BusConfig {
            margin: std::time::Duration::from_millis(20),
            ..BusConfig::default()
        },
    ))
}

fn present_ticks(bus: &mut Bus<SerialTransport>, id: u8) -> Result<Ticks> {
    let (p, status) = retry_transient(3, || bus.read_register(id, &table::PRESENT_POSITION))
        .with_context(|| format!("read servo {id}"))?;
    if status.alert() {
        eprintln!("visa-calib: warning: servo {id} reports a hardware error");
    }
    Ok(Ticks(p))
}

fn zero(bus_args: &BusArgs, out: &std::path::Path, from: Option<&std::path::Path>, yes: bool) -> Result<()> {
    let mut c = match from {
        Some(p) => Calibration::load(p).with_context(|| format!("{}", p.display()))?,
        None => Calibration::dclaw_default(),
    };
    let mut bus = open_bus(bus_args)?;
    confirm(
        "Hold the claw in the reset pose (base 0, middle −60°, distal +60° on every finger)",
        yes,
    )?;
    let reset = calib::reset_pose();
    let nominal = Calibration::dclaw_default();
    for (k, j) in c.joints.iter_mut().enumerate() {
        let ticks = present_ticks(&mut bus, j.id)?;
        // q = ticks·RAD·sign + offset must be the reset angle.
        let old = j.offset;
        j.offset = reset[k] - (j.to_radians(ticks) - j.offset);
        let shift = j.offset - nominal.joints[k].offset;
        if shift.abs() > 0.3 {
            eprintln!(
                "visa-calib: warning: servo {} ({}) is {:.2} rad from ROBEL's mounting; check the horn",
                j.id, JOINT_NAMES[k], shift
            );
        }
        println!(
            "{:<16} servo {:>3}: tick {:>5} -> offset {:+.4} rad (was {:+.4})",
            JOINT_NAMES[k], j.id, ticks.0, j.offset, old
        );
    }
    let text = c.to_toml();
    // Validate what we are about to write, so a bad measurement never reaches a file.
    Calibration::from_toml(&text)
        .context("the measured calibration does not validate (is the claw in the reset pose?)")?;
    std::fs::write(out, text).with_context(|| format!("write {}", out.display()))?;
    println!("wrote {}", out.display());
    Ok(())
}

fn valve_zero(bus_args: &BusArgs, file: &std::path::Path, yes: bool) -> Result<()> {
    let mut c = Calibration::load(file).with_context(|| format!("{}", file.display()))?;
    let mut bus = open_bus(bus_args)?;
    confirm("Turn the valve so that its mark points along +x", yes)?;
    let ticks = present_ticks(&mut bus, c.valve.id)?;
    let old = c.valve.offset;
    c.valve.offset -= c.valve.to_radians(ticks);
    c.save(file)?;
    println!(
        "valve servo {}: tick {} -> zero {:+.4} rad (was {:+.4}); updated {}",
        c.valve.id,
        ticks.0,
        c.valve.offset,
        old,
        file.display()
    );
    Ok(())
}

/// What one joint's sweep found.
#[derive(Debug, Clone, PartialEq)]
enum Finding {
    Ok,
    /// Stalled short of the command: something in the way, or a wrong offset or sign.
    Hit {
        at: f64,
        commanded: f64,
    },
    /// Did not settle on the command at the end of a leg.
    NoFollow {
        reached: f64,
        commanded: f64,
    },
}

fn check(bus_args: &BusArgs, file: &std::path::Path, speed: f64, joints: Option<&str>, yes: bool) -> Result<bool> {
    if !(speed > 0.0 && speed <= 2.0) {
        anyhow::bail!("--speed must be in (0, 2] rad/s");
    }
    let selected: Vec<usize> = match joints {
        None => (0..9).collect(),
        Some(list) => list
            .split(',')
            .map(|n| {
                JOINT_NAMES.iter().position(|j| *j == n.trim()).with_context(|| {
                    format!(
                        "--joints: unknown joint `{}` (joints: {})",
                        n.trim(),
                        JOINT_NAMES.join(", ")
                    )
                })
            })
            .collect::<Result<_>>()?,
    };
    let c = Calibration::load(file).with_context(|| format!("{}", file.display()))?;
    let mut bus = open_bus(bus_args)?;
    confirm(
        "The claw will move each joint slowly through its limits; keep clear",
        yes,
    )?;
    // Torque goes off and the gains come back on every way out, not only on success.
    let mut s = Session::new(&mut bus, &c.ids(), &STOP);
    // Hold every joint where it is.
    let mut start = [0.0; 9];
    for (k, j) in c.joints.iter().enumerate() {
        let t = present_ticks(s.bus()?, j.id)?;
        start[k] = j.to_radians(t);
        write_reg(s.bus()?, j.id, &table::GOAL_POSITION, t.0)?;
        write_reg(s.bus()?, j.id, &table::TORQUE_ENABLE, 1)?;
    }
    let step = std::time::Duration::from_millis(20);
    let mut all_ok = true;
    for (k, j) in c.joints.iter().enumerate().filter(|(k, _)| selected.contains(k)) {
        let bus = s.bus()?;
        let gain = retry_transient(3, || bus.read_register(j.id, &table::POSITION_P_GAIN))
            .with_context(|| format!("read position_p_gain of servo {}", j.id))?
            .0;
        // Low torque: half the position gain for the sweep (restored below, or by the session).
        s.change(j.id, &table::POSITION_P_GAIN, gain / 2)?;
        let margin = 0.02;
        let legs = [j.min + margin, j.max - margin, start[k]];
        let mut finding = Finding::Ok;
        let mut commanded = start[k];
        'legs: for &target in &legs {
            while (target - commanded).abs() > 1e-9 {
                let d = (target - commanded).clamp(-speed * 0.02, speed * 0.02);
                commanded += d;
                write_reg(s.bus()?, j.id, &table::GOAL_POSITION, j.to_ticks(commanded)?.0)?;
                std::thread::sleep(step);
                let q = j.to_radians(present_ticks(s.bus()?, j.id)?);
                if (commanded - q).abs() > 0.25 {
                    finding = Finding::Hit { at: q, commanded };
                    break 'legs;
                }
            }
            std::thread::sleep(std::time::Duration::from_millis(300));
            let q = j.to_radians(present_ticks(s.bus()?, j.id)?);
            if (q - target).abs() > 0.1 {
                finding = Finding::NoFollow {
                    reached: q,
                    commanded: target,
                };
                break;
            }
        }
        // Back to the start, full gain.
        write_reg(s.bus()?, j.id, &table::GOAL_POSITION, j.to_ticks(start[k])?.0)?;
        std::thread::sleep(std::time::Duration::from_millis(400));
        write_reg(s.bus()?, j.id, &table::POSITION_P_GAIN, gain)?;
        match finding {
            Finding::Ok => println!(
                "{:<16} servo {:>3}: ok over [{:.3}, {:.3}] rad",
                JOINT_NAMES[k], j.id, j.min, j.max
            ),
            Finding::Hit { at, commanded } => {
                all_ok = false;
                println!(
                    "{:<16} servo {:>3}: HITS SOMETHING at {at:.3} rad (commanded {commanded:.3}): an obstacle, or a wrong offset or sign",
                    JOINT_NAMES[k], j.id
                );
            }
            Finding::NoFollow { reached, commanded } => {
                all_ok = false;
                println!(
                    "{:<16} servo {:>3}: DOES NOT FOLLOW: reached {reached:.3} rad of {commanded:.3}",
                    JOINT_NAMES[k], j.id
                );
            }
        }
    }
    s.release()?;
    Ok(all_ok)
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Zero { bus, out, from, yes } => zero(&bus, &out, from.as_deref(), yes)?,
        Command::ValveZero { bus, calib, yes } => valve_zero(&bus, &calib, yes)?,
        Command::Check {
            bus,
            calib,
            speed,
            joints,
            yes,
        } => {
            if !check(&bus, &calib, speed, joints.as_deref(), yes)? {
                anyhow::bail!("some joints failed the check (see above)");
            }
        }
        Command::Show { file } => {
            let c = Calibration::load(&file).with_context(|| format!("{}", file.display()))?;
            show(&c);
        }
        Command::Excite {
            bus: bus_args,
            calib,
            out,
            step,
            yes,
        } => {
            if !(step > 0.0 && step <= 0.5) {
                anyhow::bail!("--step must be in (0, 0.5] rad");
            }
            let c = match &calib {
                Some(p) => Calibration::load(p).with_context(|| format!("{}", p.display()))?,
                None => Calibration::dclaw_default(),
            };
            let mut bus = open_bus(&bus_args)?;
            confirm(
                "The claw will step each joint by a few degrees and spin the valve; keep clear",
                yes,
            )?;
            let cfg = calib_tools::ExciteConfig {
                step,
                ..calib_tools::ExciteConfig::default()
            };
            let r = calib_tools::excite(&mut bus, &c, &out, cfg, &STOP)?;
            println!(
                "wrote {}: {} joint samples, {} valve coast-down samples",
                r.log.display(),
                r.joint_samples,
                r.coast_samples
            );
        }
        Command::Sysid {
            logs,
            out,
            calib,
            torque_constant,
        } => {
            if torque_constant.is_nan() || torque_constant <= 0.0 {
                anyhow::bail!("--torque-constant must be positive");
            }
            let over = match &calib {
                Some(p) => Some(Calibration::load(p).with_context(|| format!("{}", p.display()))?),
                None => None,
            };
            let id = calib_tools::identify(&logs, over.as_ref(), torque_constant)?;
            for w in &id.warnings {
                eprintln!("visa-calib: warning: {w}");
            }
            println!(
                "{:<16} {:>8} {:>9} {:>10} {:>14} {:>8} {:>12} {:>10}",
                "joint", "kp", "kd", "dead band", "fit error", "samples", "time const", "dead time"
            );
            for j in &id.joints {
                match j.servo {
                    Some(s) => println!(
                        "{:<16} {:>8.3} {:>9.4} {:>6.4} N·m {:>8.4} N·m ({:>4.1} %) {:>8} {:>12} {:>10}",
                        j.name,
                        s.kp,
                        s.kd,
                        s.deadband,
                        s.rms_residual,
                        100.0 * s.rms_residual / s.rms_torque.max(1e-12),
                        s.samples,
                        j.time_constant.map_or("–".into(), |t| format!("{:.3} s", t.0)),
                        j.delay.map_or("–".into(), |d| format!("{:.0} ms", 1000.0 * d))
                    ),
                    None => println!("{:<16} {:>8}", j.name, "no fit"),
                }
            }
            match id.valve {
                Some(v) => println!(
                    "valve hinge: damping {:.4} N·m·s/rad, friction {:.4} N·m; fit error {:.2e} N·m over {} samples",
                    v.damping, v.friction, v.rms_residual, v.samples
                ),
                None => println!("valve hinge: not identified"),
            }
            let (plant, refused) = id.plant();
            for e in &refused {
                println!("not written, the fit is not physical: {e}");
            }
            if plant.kp.is_none() && plant.valve_damping.is_none() {
                anyhow::bail!("nothing could be identified from these logs");
            }
            let mut c = id.calibration.clone();
            c.plant = Some(plant.clone());
            c.save(&out)?;
            println!(
                "plant: {plant:?}\nwrote {} (use it with visa-train train --plant)",
                out.display()
            );
        }
        Command::Default { out } => {
            Calibration::dclaw_default().save(&out)?;
            println!("wrote {}", out.display());
        }
    }
    Ok(())
}

/// Exit code when a servo's torque could not be confirmed off (as `visa-runtime`'s).
const EXIT_TORQUE_NOT_OFF: u8 = 7;

/// Set by SIGINT/SIGTERM: the procedure stops at its next bus access, with torque off.
static STOP: AtomicBool = AtomicBool::new(false);

fn main() -> ExitCode {
    let cli = Cli::parse();
    if let Err(e) = ctrlc::set_handler(|| {
        if STOP.swap(true, Ordering::Relaxed) {
            eprintln!("visa-calib: already stopping: turning torque off before exiting");
        }
    }) {
        eprintln!("visa-calib: cannot install the signal handler: {e}");
        return ExitCode::FAILURE;
    }
    let r = run(cli);
    if let Err(e) = &r {
        eprintln!("visa-calib: {e:#}");
    }
    if calib_tools::TORQUE_IN_DOUBT.load(Ordering::Relaxed) {
        eprintln!("visa-calib: DANGER: a servo's torque could not be confirmed off; cut the claw's power");
        return ExitCode::from(EXIT_TORQUE_NOT_OFF);
    }
    if r.is_err() {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}
