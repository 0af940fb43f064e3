//! `dxl`: Dynamixel Protocol 2.0 diagnostics over a serial port.
//!
//! Every command is one transaction (or one per tick for `monitor`) through the same bus
//! client the runtime uses, so what `dxl` sees is what the controller will see.

use std::io::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use dynamixel::bus::{Bus, BusConfig, BROADCAST_PING_WINDOW};
use dynamixel::encode::BulkReadEntry;
use dynamixel::table::{self, Model, Register, Unit};
use dynamixel::transport::SerialTransport;
use dynamixel::{HardwareErrorStatus, MAX_ID};
use serde::Serialize;

#[derive(Parser, Debug)]
#[command(
    name = "dxl",
    version,
    about = "Dynamixel Protocol 2.0 diagnostics: scan, ping, read, write, reboot, monitor",
    long_about = "Dynamixel Protocol 2.0 diagnostics: scan, ping, read, write, reboot and monitor servos on a \
                  serial bus (a U2D2 or any USB adapter, or a pseudo-terminal served by `hil serve`).\n\n\
                  Reply deadlines follow from the bytes on the wire at --baud plus --return-delay-us per servo \
                  plus --margin-ms, so a silent servo costs milliseconds, not ROBOTIS's fixed 34 ms. A servo \
                  that does not answer, or answers with an error, gives a one-line message and exit status 1.",
    after_help = "Examples:\n  dxl --port /dev/ttyUSB0 scan --ids 1-60\n  dxl --port /dev/ttyUSB0 read 10 present_position\n  \
                  dxl --port /dev/ttyUSB0 read 10 126:10 --json\n  dxl --port /dev/ttyUSB0 write 10 torque_enable 1\n  \
                  dxl --port /dev/ttyUSB0 monitor --ids 10-12,20-22,30-32,50 --rate 20"
)]
struct Cli {
    /// Serial device (e.g. /dev/ttyUSB0, or the link `hil serve` prints).
    #[arg(long, global = true, default_value = "/dev/ttyUSB0")]
    port: PathBuf,
    /// Bus baud rate.
    #[arg(long, global = true, default_value_t = 1_000_000)]
    baud: u32,
    /// The servos' Return Delay Time in µs (factory default 500; the D'Claw runtime sets 0).
    #[arg(long, global = true, default_value_t = 500)]
    return_delay_us: u64,
    /// Slack added to every reply deadline, in ms, for the host's scheduler and USB adapter.
    #[arg(long, global = true, default_value_t = 5.0)]
    margin_ms: f64,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Find servos on the bus (one broadcast ping) and print their IDs and models.
    Scan {
        /// IDs to report, as a range `A-B` or a list `10-12,20,50`.
        #[arg(long, default_value = "0-252")]
        ids: String,
        /// Ping each ID in turn instead of one broadcast ping (slower; for buses where
        /// broadcast replies collide).
        #[arg(long)]
        sequential: bool,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Ping one servo: model number, firmware version and hardware alert.
    Ping {
        /// Servo ID (0-252).
        id: u8,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Read a register: a control-table name such as `present_position`, or `ADDRESS:LEN`.
    ///
    /// Prints the raw value and, where the table knows the unit, the converted one.
    Read {
        /// Servo ID (0-252).
        id: u8,
        /// `present_position`, `hardware_error_status`, ... or `126:10` for raw bytes.
        register: String,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Write a raw integer to a register (name or `ADDRESS:LEN`, little-endian).
    Write {
        /// Servo ID (0-252), or 254 to broadcast (no reply).
        id: u8,
        /// `goal_position`, `torque_enable`, ... or `116:4`.
        register: String,
        /// Raw value in the register's unit (ticks, 0.229 rpm, ...).
        #[arg(allow_hyphen_values = true)]
        value: i64,
    },
    /// Reboot a servo (clears a hardware-error shutdown).
    Reboot {
        /// Servo ID (0-252).
        id: u8,
    },
    /// Read one register from several servos with one Sync Read (or Fast Sync Read).
    SyncRead {
        /// Register name or `ADDRESS:LEN`.
        register: String,
        /// Servos, e.g. `10-12,20`.
        #[arg(long)]
        ids: String,
        /// Use Fast Sync Read (one shared reply packet).
        #[arg(long)]
        fast: bool,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Write one register on several servos with one Sync Write: `dxl sync-write goal_position 10=2048 11=1900`.
    SyncWrite {
        /// Register name or `ADDRESS:LEN`.
        register: String,
        /// `ID=VALUE` pairs.
        #[arg(required = true, allow_hyphen_values = true)]
        values: Vec<String>,
    },
    /// Read a different register from each servo with one Bulk Read: `dxl bulk-read 10:present_position 50:126:10`.
    BulkRead {
        /// `ID:REGISTER` items (REGISTER a name or `ADDRESS:LEN`).
        #[arg(required = true)]
        items: Vec<String>,
        /// Use Fast Bulk Read (one shared reply packet).
        #[arg(long)]
        fast: bool,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Write a different register on each servo with one Bulk Write: `dxl bulk-write 10:led=1 11:goal_position=2048`.
    BulkWrite {
        /// `ID:REGISTER=VALUE` items.
        #[arg(required = true, allow_hyphen_values = true)]
        items: Vec<String>,
    },
    /// Live table of position, velocity, current, temperature, voltage and errors.
    Monitor {
        /// Servos to watch, e.g. `10-12,20-22,30-32,50`.
        #[arg(long)]
        ids: String,
        /// Refresh rate in Hz.
        #[arg(long, default_value_t = 10.0)]
        rate: f64,
        /// Stop after this many refreshes (default: until Ctrl-C).
        #[arg(long)]
        count: Option<u64>,
    },
}

fn parse_ids(spec: &str) -> Result<Vec<u8>> {
    Ok(dynamixel::bus::parse_id_list(spec)?)
}

/// A register given by name or as `ADDRESS:LEN`.
#[derive(Debug, Clone, Copy)]
enum Target {
    Named(&'static Register),
    Raw { address: u16, len: u16 },
}

impl Target {
    fn parse(s: &str) -> Result<Target> {
        if let Some((a, l)) = s.split_once(':') {
            let address = a.parse().with_context(|| format!("address `{a}` is not a number"))?;
            let len: u16 = l.parse().with_context(|| format!("length `{l}` is not a number"))?;
            if len == 0 || address as usize + len as usize > table::CONTROL_TABLE_SIZE {
                bail!(
                    "{address}:{len} is outside the {}-byte control table",
                    table::CONTROL_TABLE_SIZE
                );
            }
            // A raw span that is exactly a known register is that register.
            return Ok(match table::by_address(address) {
                Some(r) if r.size as u16 == len => Target::Named(r),
                _ => Target::Raw { address, len },
            });
        }
        table::by_name(s).map(Target::Named).with_context(|| {
            let close: Vec<&str> = table::X_SERIES
                .iter()
                .map(|r| r.name)
                .filter(|n| n.contains(&s.to_ascii_lowercase().replace('-', "_")))
                .collect();
            if close.is_empty() {
                format!("unknown register `{s}`; use a control-table name (e.g. present_position) or ADDRESS:LEN")
            } else {
                format!("unknown register `{s}`; did you mean {}?", close.join(", "))
            }
        })
    }

    fn span(&self) -> (u16, u16) {
        match self {
            Target::Named(r) => (r.address, r.size as u16),
            Target::Raw { address, len } => (*address, *len),
        }
    }
}

/// The little-endian bytes of `value` for `target`, refusing values that do not fit and
/// read-only registers.
fn encode_value(target: Target, register: &str, value: i64) -> Result<Vec<u8>> {
    let (_, len) = target.span();
    if len > 4 {
        bail!("writes take 1, 2 or 4 bytes; {register} is {len}");
    }
    let fits = match target {
        Target::Named(reg) => reg.representable(value),
        Target::Raw { len, .. } => {
            let bits = 8 * len as u32;
            value >= -(1i64 << (bits - 1)) && value < (1i64 << bits)
        }
    };
    if !fits {
        bail!(
            "{value} does not fit {register} ({len} byte{})",
            if len == 1 { "" } else { "s" }
        );
    }
    if let Target::Named(reg) = target {
        if reg.access == table::Access::Read {
            bail!("{} is read-only", reg.name);
        }
    }
    Ok(value.to_le_bytes()[..len as usize].to_vec())
}

/// The integer a register's bytes hold (signed per the table; raw spans of up to 4 bytes
/// unsigned), or `None` for longer raw spans.
fn decode_value(target: Target, bytes: &[u8]) -> Option<i64> {
    match target {
        Target::Named(reg) => reg.decode(bytes).map(i64::from),
        Target::Raw { .. } => (bytes.len() <= 4).then(|| {
            let mut b = [0u8; 8];
            b[..bytes.len()].copy_from_slice(bytes);
            i64::from_le_bytes(b)
        }),
    }
}

fn format_value(raw: Option<i64>, bytes: &[u8]) -> String {
    match raw {
        Some(r) => r.to_string(),
        None => bytes.iter().map(|b| format!("{b:02X}")).collect::<Vec<_>>().join(" "),
    }
}

fn parse_value(s: &str) -> Result<i64> {
    s.trim()
        .parse()
        .with_context(|| format!("`{s}` is not an integer value"))
}

fn parse_servo_id(s: &str) -> Result<u8> {
    let v: u16 = s.trim().parse().with_context(|| format!("`{s}` is not a servo ID"))?;
    if v > MAX_ID as u16 {
        bail!("servo ID {v} is above {MAX_ID}");
    }
    Ok(v as u8)
}

#[derive(Serialize)]
struct GroupJson {
    id: u8,
    register: String,
    bytes: Vec<u8>,
    raw: Option<i64>,
    alert: bool,
}

fn sync_read(bus: &mut Bus<SerialTransport>, register: &str, ids: &str, fast: bool, json: bool) -> Result<()> {
    let target = Target::parse(register)?;
    let ids = parse_ids(ids)?;
    let (address, len) = target.span();
    let mut rows = Vec::new();
    let collect = |id: u8, status: dynamixel::StatusError, d: &[u8]| {
        rows.push(GroupJson {
            id,
            register: register.to_string(),
            bytes: d.to_vec(),
            raw: decode_value(target, d),
            alert: status.alert(),
        })
    };
    let r = if fast {
        bus.fast_sync_read(address, len, &ids, collect)
    } else {
        bus.sync_read(address, len, &ids, collect)
    };
    print_group(&rows, json)?;
    r.with_context(|| format!("{}sync read of {register}", if fast { "fast " } else { "" }))
}

fn print_group(rows: &[GroupJson], json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(rows)?);
    } else {
        for r in rows {
            let alert = if r.alert { "  (hardware alert)" } else { "" };
            println!(
                "servo {} {} = {}{alert}",
                r.id,
                r.register,
                format_value(r.raw, &r.bytes)
            );
        }
    }
    Ok(())
}

fn sync_write(bus: &mut Bus<SerialTransport>, register: &str, values: &[String]) -> Result<()> {
    let target = Target::parse(register)?;
    let (address, len) = target.span();
    let mut entries = Vec::new();
    for v in values {
        let (id, value) = v.split_once('=').with_context(|| format!("`{v}`: expected ID=VALUE"))?;
        entries.push((
            parse_servo_id(id)?,
            encode_value(target, register, parse_value(value)?)?,
        ));
    }
    bus.sync_write(address, len, entries.iter().map(|(id, d)| (*id, &d[..])))
        .with_context(|| format!("sync write of {register}"))?;
    println!("sync write {register} to {} servo(s)", entries.len());
    Ok(())
}

fn split_item(item: &str) -> Result<(u8, &str)> {
    let (id, rest) = item
        .split_once(':')
        .with_context(|| format!("`{item}`: expected ID:REGISTER"))?;
    Ok((parse_servo_id(id)?, rest))
}

fn bulk_read(bus: &mut Bus<SerialTransport>, items: &[String], fast: bool, json: bool) -> Result<()> {
    let mut targets = Vec::new();
    for item in items {
        let (id, reg) = split_item(item)?;
        targets.push((id, reg.to_string(), Target::parse(reg)?));
    }
    let entries: Vec<BulkReadEntry> = targets
        .iter()
        .map(|(id, _, t)| BulkReadEntry {
            id: *id,
            address: t.span().0,
            length: t.span().1,
        })
        .collect();
    let mut rows = Vec::new();
    let collect = |id: u8, status: dynamixel::StatusError, d: &[u8]| {
        if let Some((_, name, t)) = targets.iter().find(|(i, _, _)| *i == id) {
            rows.push(GroupJson {
                id,
                register: name.clone(),
                bytes: d.to_vec(),
                raw: decode_value(*t, d),
                alert: status.alert(),
            });
        }
    };
    let r = if fast {
        bus.fast_bulk_read(&entries, collect)
    } else {
        bus.bulk_read(&entries, collect)
    };
    print_group(&rows, json)?;
    r.with_context(|| format!("{}bulk read", if fast { "fast " } else { "" }))
}

fn bulk_write(bus: &mut Bus<SerialTransport>, items: &[String]) -> Result<()> {
    let mut entries = Vec::new();
    for item in items {
        let (id, rest) = split_item(item)?;
        let (reg, value) = rest
            .split_once('=')
            .with_context(|| format!("`{item}`: expected ID:REGISTER=VALUE"))?;
        let target = Target::parse(reg)?;
        entries.push((id, target.span().0, encode_value(target, reg, parse_value(value)?)?));
    }
    bus.bulk_write(entries.iter().map(|(id, a, d)| (*id, *a, &d[..])))
        .context("bulk write")?;
    println!("bulk write to {} servo(s)", entries.len());
    Ok(())
}

fn open(cli: &Cli) -> Result<Bus<SerialTransport>> {
    let transport = SerialTransport::open(&cli.port, cli.baud)
        .with_context(|| format!("cannot open {} at {} baud", cli.port.display(), cli.baud))?;
    if let Some(w) = transport.latency_timer().warning() {
        eprintln!("warning: {w}");
    }
    if !(0.0..=10_000.0).contains(&cli.margin_ms) {
        bail!("--margin-ms must be between 0 and 10000");
    }
    let config = BusConfig {
        return_delay: Duration::from_micros(cli.return_delay_us),
        margin: Duration::from_secs_f64(cli.margin_ms / 1e3),
        ..BusConfig::default()
    };
    Ok(Bus::with_config(transport, config))
}

#[derive(Serialize)]
struct ServoJson {
    id: u8,
    model: u16,
    model_name: Option<&'static str>,
    firmware: u8,
    alert: bool,
}

fn model_name(number: u16) -> Option<&'static str> {
    Model::from_number(number).map(Model::name)
}

fn scan(bus: &mut Bus<SerialTransport>, port: &std::path::Path, ids: &str, sequential: bool, json: bool) -> Result<()> {
    let wanted = parse_ids(ids)?;
    let mut found = Vec::new();
    if sequential {
        for &id in &wanted {
            if let Ok(r) = bus.ping(id) {
                found.push(r);
            }
        }
    } else {
        bus.broadcast_ping(BROADCAST_PING_WINDOW, |r| {
            if wanted.binary_search(&r.id).is_ok() {
                found.push(r);
            }
        })
        .context("broadcast ping failed")?;
    }
    found.sort_by_key(|r| r.id);
    if json {
        let v: Vec<ServoJson> = found
            .iter()
            .map(|r| ServoJson {
                id: r.id,
                model: r.model,
                model_name: model_name(r.model),
                firmware: r.firmware,
                alert: r.status.alert(),
            })
            .collect();
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!("{:>4}  {:>6}  {:<12} {:>8}  alert", "id", "model", "name", "firmware");
        for r in &found {
            println!(
                "{:>4}  {:>6}  {:<12} {:>8}  {}",
                r.id,
                r.model,
                model_name(r.model).unwrap_or("unknown"),
                r.firmware,
                if r.status.alert() { "yes" } else { "no" }
            );
        }
    }
    if found.is_empty() {
        bail!(
            "no servo answered on {} at {} baud (IDs {ids})",
            port.display(),
            bus.timing().baud
        );
    }
    Ok(())
}

fn si_value(reg: &Register, raw: i32, model: Option<Model>) -> Option<(f64, &'static str)> {
    let ma = model.map_or(f32::NAN, Model::milliamps_per_unit);
    let (scale, unit) = reg.unit.si(ma)?;
    if reg.unit == Unit::Current && model.is_none() {
        return None;
    }
    Some((raw as f64 * scale as f64, unit))
}

#[derive(Serialize)]
struct ReadJson {
    id: u8,
    register: Option<&'static str>,
    address: u16,
    length: u16,
    bytes: Vec<u8>,
    raw: Option<i64>,
    value: Option<f64>,
    unit: Option<&'static str>,
    alert: bool,
}

fn read(bus: &mut Bus<SerialTransport>, id: u8, register: &str, json: bool) -> Result<()> {
    let target = Target::parse(register)?;
    let (address, len) = target.span();
    let mut bytes = vec![0u8; len as usize];
    let status = bus
        .read(id, address, &mut bytes)
        .with_context(|| format!("read {register} from servo {id}"))?;
    let (name, raw, converted) = match target {
        Target::Named(reg) => {
            let raw = reg.decode(&bytes).context("register decode")?;
            // Current's unit depends on the model: ask the servo.
            let model = if reg.unit == Unit::Current {
                bus.ping(id).ok().and_then(|p| Model::from_number(p.model))
            } else {
                None
            };
            (Some(reg.name), Some(raw as i64), si_value(reg, raw, model))
        }
        Target::Raw { .. } => (None, decode_value(target, &bytes), None),
    };
    if json {
        let v = ReadJson {
            id,
            register: name,
            address,
            length: len,
            bytes: bytes.clone(),
            raw,
            value: converted.map(|c| c.0),
            unit: converted.map(|c| c.1),
            alert: status.alert(),
        };
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        let label = name.map_or_else(|| format!("{address}:{len}"), str::to_string);
        let mut line = format!("servo {id} {label} = {}", format_value(raw, &bytes));
        if let Some((v, unit)) = converted {
            line += &format!(" ({v:.4} {unit})");
        }
        if name == Some("hardware_error_status") {
            if let Some(r) = raw {
                line += &format!(" [{}]", HardwareErrorStatus(r as u8));
            }
        }
        println!("{line}");
    }
    if status.alert() {
        eprintln!("warning: servo {id} reports a hardware error (alert bit); read hardware_error_status");
    }
    Ok(())
}

fn write(bus: &mut Bus<SerialTransport>, id: u8, register: &str, value: i64) -> Result<()> {
    let target = Target::parse(register)?;
    let bytes = encode_value(target, register, value)?;
    let status = bus
        .write(id, target.span().0, &bytes)
        .with_context(|| format!("write {register} = {value} to servo {id}"))?;
    println!("servo {id} {register} <- {value}");
    if status.alert() {
        eprintln!("warning: servo {id} reports a hardware error (alert bit); read hardware_error_status");
    }
    Ok(())
}

/// One servo's row in `monitor`.
struct Row {
    current: i16,
    velocity: i32,
    position: i32,
    voltage: u16,
    temperature: u8,
    hardware: u8,
    alert: bool,
}

fn monitor(bus: &mut Bus<SerialTransport>, ids: &str, rate: f64, count: Option<u64>) -> Result<()> {
    let ids = parse_ids(ids)?;
    if !(rate > 0.0 && rate <= 1000.0) {
        bail!("--rate must be in (0, 1000] Hz");
    }
    let models: Vec<Option<Model>> = ids
        .iter()
        .map(|&id| bus.ping(id).ok().and_then(|p| Model::from_number(p.model)))
        .collect();
    let period = Duration::from_secs_f64(1.0 / rate);
    let tty = std::io::IsTerminal::is_terminal(&std::io::stdout());
    let mut next = Instant::now();
    let mut tick = 0u64;
    // Present Current .. Present Temperature: 126..147.
    let (start, len) = (
        table::PRESENT_CURRENT.address,
        table::PRESENT_TEMPERATURE.span().end - table::PRESENT_CURRENT.address,
    );
    loop {
        let mut rows: Vec<Option<Row>> = ids.iter().map(|_| None).collect();
        let mut problem = None;
        let t = Instant::now();
        let r = bus.sync_read(start, len, &ids, |id, status, d| {
            let at = |reg: &Register| {
                reg.decode(&d[(reg.address - start) as usize..][..reg.size as usize])
                    .unwrap_or(0)
            };
            if let Ok(i) = ids.binary_search(&id) {
                rows[i] = Some(Row {
                    current: at(&table::PRESENT_CURRENT) as i16,
                    velocity: at(&table::PRESENT_VELOCITY),
                    position: at(&table::PRESENT_POSITION),
                    voltage: at(&table::PRESENT_INPUT_VOLTAGE) as u16,
                    temperature: at(&table::PRESENT_TEMPERATURE) as u8,
                    hardware: 0,
                    alert: status.alert(),
                });
            }
        });
        let cycle = t.elapsed();
        if let Err(e) = r {
            problem = Some(e.to_string());
        }
        // Hardware Error Status only for servos that raised the alert.
        for (i, &id) in ids.iter().enumerate() {
            if let Some(row) = rows[i].as_mut().filter(|r| r.alert) {
                row.hardware = bus
                    .read_register(id, &table::HARDWARE_ERROR_STATUS)
                    .map_or(0xFF, |v| v.0 as u8);
            }
        }
        let mut out = String::new();
        if tty {
            out += "\x1b[H\x1b[2J";
        }
        out += &format!(
            "dxl monitor  tick {tick}  sync read {:.2} ms  ({rate} Hz; Ctrl-C to stop)\n",
            cycle.as_secs_f64() * 1e3
        );
        out += &format!(
            "{:>4} {:>10} {:>10} {:>10} {:>8} {:>7}  errors\n",
            "id", "pos (rad)", "vel (r/s)", "cur (mA)", "volt (V)", "temp"
        );
        for (i, &id) in ids.iter().enumerate() {
            match &rows[i] {
                Some(r) => {
                    let cur = models[i].map_or(f64::NAN, |m| r.current as f64 * m.milliamps_per_unit() as f64);
                    let errors = if r.alert {
                        HardwareErrorStatus(r.hardware).to_string()
                    } else {
                        "-".into()
                    };
                    out += &format!(
                        "{:>4} {:>10.4} {:>10.3} {:>10.1} {:>8.1} {:>5} °C  {}\n",
                        id,
                        dynamixel::units::Ticks(r.position).to_radians().0,
                        dynamixel::units::VelocityUnits(r.velocity).to_rad_per_sec().0,
                        cur,
                        r.voltage as f64 * 0.1,
                        r.temperature,
                        errors
                    );
                }
                None => {
                    out += &format!(
                        "{id:>4} {:>10} {:>10} {:>10} {:>8} {:>7}  no reply\n",
                        "-", "-", "-", "-", "-"
                    )
                }
            }
        }
        if let Some(p) = problem {
            out += &format!("bus: {p}\n");
        }
        print!("{out}");
        std::io::stdout().flush()?;
        tick += 1;
        if count.is_some_and(|c| tick >= c) {
            return Ok(());
        }
        next += period;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else {
            next = now;
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    let mut bus = open(&cli)?;
    match cli.command {
        Command::Scan {
            ref ids,
            sequential,
            json,
        } => scan(&mut bus, &cli.port, ids, sequential, json),
        Command::Ping { id, json } => {
            let r = bus.ping(id).with_context(|| format!("ping servo {id}"))?;
            if json {
                let v = ServoJson {
                    id,
                    model: r.model,
                    model_name: model_name(r.model),
                    firmware: r.firmware,
                    alert: r.status.alert(),
                };
                println!("{}", serde_json::to_string_pretty(&v)?);
            } else {
                println!(
                    "servo {id}: model {} ({}), firmware {}{}",
                    r.model,
                    model_name(r.model).unwrap_or("unknown model"),
                    r.firmware,
                    if r.status.alert() { ", HARDWARE ALERT" } else { "" }
                );
            }
            Ok(())
        }
        Command::Read { id, ref register, json } => read(&mut bus, id, register, json),
        Command::Write {
            id,
            ref register,
            value,
        } => write(&mut bus, id, register, value),
        Command::Reboot { id } => {
            bus.reboot(id).with_context(|| format!("reboot servo {id}"))?;
            println!("servo {id} rebooting");
            Ok(())
        }
        Command::SyncRead {
            ref register,
            ref ids,
            fast,
            json,
        } => sync_read(&mut bus, register, ids, fast, json),
        Command::SyncWrite {
            ref register,
            ref values,
        } => sync_write(&mut bus, register, values),
        Command::BulkRead { ref items, fast, json } => bulk_read(&mut bus, items, fast, json),
        Command::BulkWrite { ref items } => bulk_write(&mut bus, items),
        Command::Monitor { ref ids, rate, count } => monitor(&mut bus, ids, rate, count),
    }
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("dxl: {e:#}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn targets() {
        assert!(matches!(Target::parse("present_position").unwrap(), Target::Named(r) if r.address == 132));
        assert!(matches!(Target::parse("132:4").unwrap(), Target::Named(r) if r.name == "present_position"));
        assert!(matches!(
            Target::parse("126:10").unwrap(),
            Target::Raw { address: 126, len: 10 }
        ));
        assert!(Target::parse("700:4").is_err());
        let e = Target::parse("position").unwrap_err().to_string();
        assert!(e.contains("did you mean") && e.contains("present_position"), "{e}");
    }

    #[test]
    fn cli_parses_the_documented_forms() {
        Cli::command_check();
        for args in [
            &["dxl", "--port", "/dev/x", "scan", "--ids", "1-20", "--json"][..],
            &["dxl", "--port", "/dev/x", "--baud", "57600", "ping", "3", "--json"],
            &["dxl", "--port", "/dev/x", "read", "3", "present_position", "--json"],
            &["dxl", "--port", "/dev/x", "write", "3", "goal_position", "-5"],
            &["dxl", "--port", "/dev/x", "reboot", "3"],
            &["dxl", "--port", "/dev/x", "monitor", "--ids", "10-12", "--rate", "20"],
        ] {
            Cli::try_parse_from(args).unwrap_or_else(|e| panic!("{args:?}: {e}"));
        }
    }

    impl Cli {
        fn command_check() {
            <Cli as clap::CommandFactory>::command().debug_assert();
        }
    }
}
