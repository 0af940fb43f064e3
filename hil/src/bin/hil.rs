//! `hil`: virtual Dynamixel servos on a pseudo-terminal.

use std::io::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use calib::Calibration;
use clap::{Args, Parser, Subcommand, ValueEnum};
use dynamixel::bus::{Bus, BusConfig};
use dynamixel::table::{self, Model};
use dynamixel::transport::SerialTransport;
use hil::faults::{FaultSpec, Injector, SPEC_HELP};
use hil::serve::{serve, PtyLink};
use hil::VirtualBus;

#[derive(Parser, Debug)]
#[command(
    name = "hil",
    version,
    about = "Virtual Dynamixel servos on a pseudo-terminal, driven by a simulated plant, with fault injection",
    long_about = "Virtual Dynamixel X-series servos that answer Protocol 2.0 on a pseudo-terminal exactly where a \
                  USB adapter would: open the link with the runtime, `dxl` or ROBOTIS's SDK, unmodified. The plant \
                  steps in real time; faults are injected from a seeded spec.",
    after_help = SPEC_HELP
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum Robot {
    /// The D'Claw: XH430-V350 servos 10-12, 20-22, 30-32 and valve motor 50, ROBEL calibration.
    Dclaw,
    /// Generic servos with the IDs of --ids.
    Servos,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Serve a virtual bus on a pseudo-terminal until SIGINT or SIGTERM.
    ///
    /// Prints the pty device path on the first line of stdout, then serves; on exit removes the link.
    #[command(after_help = format!("{SPEC_HELP}\n\n{}", hil::drive::DRIVE_HELP))]
    Serve(ServeArgs),
    /// Run a short closed loop against a virtual D'Claw through the real bus client and print
    /// what the controller sees (no hardware needed).
    Demo {
        /// Seconds of control.
        #[arg(long, default_value_t = 4.0)]
        seconds: f64,
        /// Control rate, Hz.
        #[arg(long, default_value_t = 10.0)]
        rate: f64,
    },
}

#[derive(Args, Debug)]
struct ServeArgs {
    /// Which robot to emulate.
    #[arg(long, value_enum)]
    robot: Robot,
    /// Servo IDs for `--robot servos`, e.g. `1-3,7`.
    #[arg(long)]
    ids: Option<String>,
    /// Model for `--robot servos`: its model number (1040 = XH430-V350, 1020 = XM430-W350, ...).
    #[arg(long, default_value_t = 1040)]
    model: u16,
    /// Where to symlink the pty device (what clients pass as --port).
    #[arg(long)]
    link: PathBuf,
    /// Baud rate replies are timed at.
    #[arg(long, default_value_t = 1_000_000)]
    baud: u32,
    /// Hold each reply back until a real bus would have delivered it.
    #[arg(long)]
    pace: bool,
    /// Faults to inject (see below), or @FILE.
    #[arg(long)]
    faults: Option<String>,
    /// Seed for the fault injector.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// For `--robot dclaw`: the claw's true calibration (a mis-assembled claw: offsets, signs),
    /// as a `visa-calib` file, and in its `[plant]` block the true servo gain, dead time
    /// (`delay`, unless --drive sets a latency) and valve hinge. Default: ROBEL's.
    #[arg(long)]
    calib: Option<PathBuf>,
    /// The servos' drive: `ideal` (the default: exactly the law `visa-calib sysid` fits),
    /// `realistic`, or `current_tau=2ms,deadband=0.01,friction=0.02` (see below).
    #[arg(long, default_value = "ideal")]
    drive: String,
}

fn build_bus(
    robot: Robot,
    ids: Option<&str>,
    model: u16,
    baud: u32,
    faults: Injector,
    calib: Option<&std::path::Path>,
) -> Result<VirtualBus> {
    match robot {
        Robot::Dclaw => {
            if ids.is_some() {
                bail!("--ids is for --robot servos; the D'Claw's IDs come from its calibration");
            }
            let calib = match calib {
                Some(p) => Calibration::load(p).with_context(|| format!("--calib {}", p.display()))?,
                None => Calibration::dclaw_default(),
            };
            Ok(VirtualBus::dclaw(&calib, baud, faults))
        }
        Robot::Servos => {
            if calib.is_some() {
                bail!("--calib is for --robot dclaw");
            }
            let ids = dynamixel::bus::parse_id_list(ids.context("--robot servos needs --ids")?).context("--ids")?;
            let model = Model::from_number(model).with_context(|| {
                let known: Vec<String> = Model::ALL
                    .iter()
                    .map(|m| format!("{} ({})", m.number(), m.name()))
                    .collect();
                format!("unknown model number {model}; known: {}", known.join(", "))
            })?;
            Ok(VirtualBus::servos(&ids, model, baud, faults))
        }
    }
}

fn run_serve(args: ServeArgs) -> Result<()> {
    let ServeArgs {
        robot,
        ids,
        model,
        link,
        baud,
        pace,
        faults,
        seed,
        calib,
        drive,
    } = args;
    let drive = hil::Drive::parse(&drive)
        .map_err(anyhow::Error::msg)
        .context("--drive")?;
    let spec = match faults {
        Some(s) => FaultSpec::load(&s)?,
        None => FaultSpec::default(),
    };
    let mut bus = build_bus(
        robot,
        ids.as_deref(),
        model,
        baud,
        Injector::new(spec, seed),
        calib.as_deref(),
    )?
    .with_drive(drive);
    let pty = PtyLink::open(&link, baud)?;
    println!("{}", pty.device().display());
    std::io::stdout().flush()?;
    eprintln!(
        "hil: serving {:?} on {} (link {}), {} baud{}",
        bus.ids(),
        pty.device().display(),
        link.display(),
        baud,
        if pace { ", paced" } else { "" }
    );
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed))
        .context("cannot install the SIGINT/SIGTERM handler")?;
    serve(&mut bus, pty, pace, &stop).context("hil: the virtual claw stopped")?;
    eprintln!("hil: stopped after {:.1} s; link removed", bus.time().as_secs_f64());
    Ok(())
}

/// The closed loop of `hil demo`: the same bus calls the runtime makes, on a virtual claw.
fn run_demo(seconds: f64, rate: f64) -> Result<()> {
    if !(rate > 0.0 && rate <= 200.0 && seconds > 0.0 && seconds <= 600.0) {
        bail!("--rate must be in (0, 200] Hz and --seconds in (0, 600]");
    }
    let calib = Calibration::dclaw_default();
    let link = std::env::temp_dir().join(format!("hil-demo-{}", std::process::id()));
    let pty = PtyLink::open(&link, 1_000_000)?;
    let stop = Arc::new(AtomicBool::new(false));
    let server = {
        let stop = stop.clone();
        let calib = calib.clone();
        std::thread::spawn(move || {
            let mut bus = VirtualBus::dclaw(&calib, 1_000_000, Injector::none());
            if let Err(e) = serve(&mut bus, pty, true, &stop) {
                eprintln!("hil: {e}");
            }
        })
    };
    let result = (|| -> Result<()> {
        let transport = SerialTransport::open(&link, 1_000_000).with_context(|| format!("open {}", link.display()))?;
        let mut bus = Bus::with_config(
            transport,
            BusConfig {
                margin: Duration::from_millis(20),
                ..BusConfig::default()
            },
        );
        let ids = calib.ids();
        println!("virtual D'Claw on {} (paced at 1 Mbaud)", link.display());
        for &id in &ids {
            let p = bus.ping(id).with_context(|| format!("ping servo {id}"))?;
            let name = Model::from_number(p.model).map_or("unknown", Model::name);
            print!("{id}:{name} ");
        }
        println!();
        // As the runtime will: zero Return Delay Time (EEPROM, torque off), then torque on.
        for &id in &ids {
            bus.write_register(id, &table::RETURN_DELAY_TIME, 0)?;
        }
        bus.set_config(BusConfig {
            return_delay: Duration::ZERO,
            ..bus.config()
        });
        // Hold where they are: Goal Position := Present Position before torque on, or each servo
        // would jump to whatever goal it last had.
        for j in &calib.joints {
            let (present, _) = bus.read_register(j.id, &table::PRESENT_POSITION)?;
            bus.write_register(j.id, &table::GOAL_POSITION, present)?;
            bus.write_register(j.id, &table::TORQUE_ENABLE, 1)?;
        }
        let period = Duration::from_secs_f64(1.0 / rate);
        let ticks = (seconds * rate).round() as usize;
        let start = Instant::now();
        let mut worst_cycle = Duration::ZERO;
        let mut errors = [0.0f64; 9];
        let mut last_goal: Option<[f64; 9]> = None;
        println!(
            "{:>5} {:>9} {:>9} {:>9} {:>9}  (finger 1 base/middle/distal angles, rad; bus cycle)",
            "t(s)", "q0", "q1", "q2", "cycle"
        );
        for k in 0..ticks {
            let t = k as f64 / rate;
            // A slow open-close sweep around the reset pose.
            let phase = (std::f64::consts::TAU * t / 2.0).sin();
            let goal = [
                0.3 * phase,
                -std::f64::consts::FRAC_PI_3 + 0.4 * phase,
                std::f64::consts::FRAC_PI_3 - 0.4 * phase,
            ];
            let cycle = Instant::now();
            let mut q = [0.0f64; 10];
            bus.fast_sync_read(table::PRESENT_POSITION.address, 4, &ids, |id, _, d| {
                if let (Some(i), Some(c)) = (ids.iter().position(|&x| x == id), calib.by_id(id)) {
                    q[i] = c.to_radians(dynamixel::units::Ticks(i32::from_le_bytes([d[0], d[1], d[2], d[3]])));
                }
            })?;
            // Inside the calibrated limits, as the runtime's action transform will keep them.
            let goal: [f64; 9] = std::array::from_fn(|i| goal[i % 3].clamp(calib.joints[i].min, calib.joints[i].max));
            let goals: Vec<[u8; 4]> = calib
                .joints
                .iter()
                .zip(goal)
                .map(|(j, g)| j.to_ticks(g).map(|t| t.0.to_le_bytes()))
                .collect::<Result<_, _>>()?;
            bus.sync_write(
                table::GOAL_POSITION.address,
                4,
                calib.joints.iter().map(|j| j.id).zip(goals.iter().map(|g| &g[..])),
            )?;
            worst_cycle = worst_cycle.max(cycle.elapsed());
            // What the servos reached after one tick, against what they were sent a tick ago.
            if let Some(prev) = last_goal {
                for (i, e) in errors.iter_mut().enumerate() {
                    *e = e.max((q[i] - prev[i]).abs());
                }
            }
            last_goal = Some(goal);
            if k % (rate as usize).max(1) == 0 {
                println!(
                    "{:>5.1} {:>9.3} {:>9.3} {:>9.3} {:>7.2}ms",
                    t,
                    q[0],
                    q[1],
                    q[2],
                    cycle.elapsed().as_secs_f64() * 1e3
                );
            }
            let next = start + period * (k as u32 + 1);
            if let Some(d) = next.checked_duration_since(Instant::now()) {
                std::thread::sleep(d);
            }
        }
        let mut hw = Vec::new();
        for &id in &ids {
            let (v, _) = bus.read_register(id, &table::HARDWARE_ERROR_STATUS)?;
            if v != 0 {
                hw.push(format!("{id}: {}", dynamixel::HardwareErrorStatus(v as u8)));
            }
        }
        println!(
            "{ticks} ticks at {rate} Hz; worst bus cycle {:.2} ms; largest error one tick after a goal {:.3} rad; hardware errors: {}",
            worst_cycle.as_secs_f64() * 1e3,
            errors.iter().fold(0.0f64, |a, &b| a.max(b)),
            if hw.is_empty() { "none".to_string() } else { hw.join(", ") }
        );
        Ok(())
    })();
    stop.store(true, Ordering::Relaxed);
    let _ = server.join();
    result
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let r = match cli.command {
        Command::Serve(args) => run_serve(args),
        Command::Demo { seconds, rate } => run_demo(seconds, rate),
    };
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("hil: {e:#}");
            ExitCode::FAILURE
        }
    }
}
