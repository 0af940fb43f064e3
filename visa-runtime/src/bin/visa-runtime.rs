//! `visa-runtime`: run an exported policy on the D'Claw's Dynamixel bus at a fixed rate.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{Context, Result};
use calib::Calibration;
use clap::{Parser, ValueEnum};
use dynamixel::transport::SerialTransport;
use visa_runtime::controller::log::Logger;
use visa_runtime::controller::{Abort, Config, Controller, GoalMode, TaskKind, TorqueNotOff, EXIT_TORQUE_NOT_OFF};
use visa_runtime::model::Policy;

#[derive(Clone, Copy, Debug, ValueEnum)]
enum TaskArg {
    /// Turn the valve to a goal and hold it (success within 0.1 rad at the end).
    Turn,
    /// Follow a goal that advances at 0.5 rad/s (success within 0.2 rad).
    Screw,
}

#[derive(Parser, Debug)]
#[command(
    name = "visa-runtime",
    version,
    about = "Run an exported ViSA/CRL policy on the D'Claw at a fixed rate, safely, logging MCAP",
    long_about = "Run an exported ViSA/CRL policy on the D'Claw's Dynamixel bus at a fixed rate.\n\n\
                  Start-up pings every servo and checks models, operating mode and calibration; it sets \
                  Return Delay Time 0 and the bus watchdog, holds the present pose and enables torque. Each \
                  tick reads all servos with one fast sync read, builds the trainer's observation, runs the \
                  policy, applies ROBEL's action transform and the calibrated limits, and writes goals with \
                  one sync write, on absolute deadlines.\n\n\
                  Every exit path turns torque off on every servo, reads Torque Enable back, clears the bus \
                  watchdog and restores what start-up changed (Return Delay Time, the valve's operating \
                  mode). Exit codes: 0 done or stopped by SIGINT/SIGTERM (within one tick, in any phase; \
                  a second signal cannot skip the torque-off), 1 bad arguments or files, 2 start-up, 3 bus \
                  failure (after --max-failed-ticks, or a tripped watchdog), 4 a hardware error or alert, 5 \
                  over-temperature, under-voltage or health unreadable, 6 the policy produced a NaN or \
                  out-of-range action, 7 torque could NOT be confirmed off (cut the power), 8 internal error.",
    after_help = "Example (against the HIL harness):\n  hil serve --robot dclaw --link /tmp/dclaw --pace &\n  \
                  visa-runtime --port /tmp/dclaw --model policy.visa --episodes 5 --log logs/"
)]
struct Cli {
    /// Serial device of the bus.
    #[arg(long, default_value = "/dev/ttyUSB0")]
    port: PathBuf,
    /// Exported policy model (`visa-train export`).
    #[arg(long)]
    model: PathBuf,
    /// Calibration file (`visa-calib`; default: ROBEL's calibration).
    #[arg(long)]
    calib: Option<PathBuf>,
    /// Bus baud rate.
    #[arg(long, default_value_t = 1_000_000)]
    baud: u32,
    /// Control rate, Hz (default: the model's). Joint speed stays capped in rad/s (the model's
    /// speed or the calibration's `max_velocity`, whichever is lower) at any rate.
    #[arg(long)]
    rate: Option<f64>,
    /// Task (default: the model's own, from its `task` field).
    #[arg(long, value_enum)]
    task: Option<TaskArg>,
    /// Goal: an angle in rad, `random`, or `guide` (read from guide motor 60).
    #[arg(long, default_value = "random", allow_hyphen_values = true)]
    goal: String,
    /// Episodes to run.
    #[arg(long, default_value_t = 1)]
    episodes: u32,
    /// Exploration: sample the policy with its σ times this (0 = deterministic).
    #[arg(long, default_value_t = 0.0)]
    explore: f32,
    /// Directory for the run's MCAP log.
    #[arg(long)]
    log: Option<PathBuf>,
    /// Seed for goals and exploration.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Consecutive failed ticks before giving up.
    #[arg(long, default_value_t = 3)]
    max_failed_ticks: u32,
    /// Hottest a servo may get, °C.
    #[arg(long, default_value_t = 70)]
    max_temperature: i32,
    /// Lowest supply voltage, V.
    #[arg(long, default_value_t = 10.0)]
    min_voltage: f64,
    /// Slack added to each reply deadline beyond the wire time, ms: cover the adapter's and the
    /// host's delivery delay (a pseudo-terminal on a loaded machine can take several ms).
    #[arg(long, default_value_t = 5.0)]
    margin_ms: f64,
}

enum Failure {
    Setup(anyhow::Error),
    Abort(Abort),
    /// Torque not confirmed off: by a shutdown that says where, or (`None`) by a drop that ran
    /// while a panic unwound and reported on stderr.
    TorqueNotOff(Option<TorqueNotOff>),
    Panic,
}

fn run(cli: Cli) -> Result<(), Failure> {
    let setup = Failure::Setup;
    let calib = match &cli.calib {
        Some(path) => Calibration::load(path)
            .with_context(|| format!("--calib {}", path.display()))
            .map_err(setup)?,
        None => Calibration::dclaw_default(),
    };
    let bytes = std::fs::read(&cli.model)
        .with_context(|| format!("read model {}", cli.model.display()))
        .map_err(setup)?;
    // At most one weight per byte (int8), plus normalisation.
    let mut storage = vec![0f32; bytes.len() + 1024];
    let policy = Policy::load(&bytes, &mut storage)
        .with_context(|| format!("load model {}", cli.model.display()))
        .map_err(setup)?;
    let goal = match cli.goal.as_str() {
        "random" => GoalMode::Random,
        "guide" => GoalMode::Guide,
        g => GoalMode::Fixed(
            g.parse()
                .with_context(|| format!("--goal `{g}`: expected radians, random or guide"))
                .map_err(setup)?,
        ),
    };
    if !(cli.explore >= 0.0 && cli.explore.is_finite()) {
        return Err(setup(anyhow::anyhow!("--explore must be a non-negative number")));
    }
    let model_task = TaskKind::from_task_name(&policy.task);
    let task = match (cli.task, model_task) {
        (Some(TaskArg::Turn), _) => TaskKind::Turn,
        (Some(TaskArg::Screw), _) => TaskKind::Screw,
        (None, Some(t)) => t,
        (None, None) => {
            return Err(setup(anyhow::anyhow!(
                "the model's task `{}` is neither a Turn nor a Screw task: pass --task",
                policy.task
            )))
        }
    };
    if model_task.is_some_and(|t| t != task) {
        eprintln!(
            "visa-runtime: warning: running {task:?} with a model trained on `{}`",
            policy.task
        );
    }
    // The model's own episode length when it was trained on this task family, else the
    // task's; in seconds, so that another --rate keeps the episode's duration.
    let episode_len = if model_task == Some(task) {
        policy.episode_len
    } else {
        task.episode_len()
    };
    let rate = cli.rate.unwrap_or(policy.control_rate_hz as f64);
    let config = Config {
        rate_hz: rate,
        task,
        goal,
        episodes: cli.episodes,
        episode_len: ((episode_len as f64 * rate / policy.control_rate_hz as f64).round() as u32).max(1),
        explore: cli.explore,
        seed: cli.seed,
        max_failed_ticks: cli.max_failed_ticks.max(1),
        max_temperature_c: cli.max_temperature,
        min_voltage_v: cli.min_voltage,
        margin: std::time::Duration::from_secs_f64(cli.margin_ms.clamp(0.0, 1000.0) / 1e3),
    };
    let transport = SerialTransport::open(&cli.port, cli.baud)
        .with_context(|| format!("open {} at {} baud", cli.port.display(), cli.baud))
        .map_err(setup)?;
    if let Some(w) = transport.latency_timer().warning() {
        eprintln!("visa-runtime: warning: {w}");
    }
    let (logger, sender) = match &cli.log {
        Some(dir) => {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("create {}", dir.display()))
                .map_err(setup)?;
            let stamp = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            let path = dir.join(format!("run-{stamp}-{}.mcap", std::process::id()));
            let hash: String = policy.hash.iter().map(|b| format!("{b:02x}")).collect();
            let meta = BTreeMap::from([
                ("model_hash".to_string(), hash),
                ("model_file".to_string(), cli.model.display().to_string()),
                ("rate_hz".to_string(), rate.to_string()),
                ("task".to_string(), format!("{task:?}").to_lowercase()),
                ("calibration".to_string(), calib.to_toml()),
                (
                    "visa_runtime_version".to_string(),
                    env!("CARGO_PKG_VERSION").to_string(),
                ),
                (
                    "observation_layout".to_string(),
                    visa_runtime::model::OBSERVATION_LAYOUT.to_string(),
                ),
            ]);
            let (l, s) = Logger::start(&path, meta).map_err(|e| setup(anyhow::anyhow!(e)))?;
            (Some(l), Some(s))
        }
        None => (None, None),
    };
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    // The first signal asks for a stop within a tick; later ones cannot cut the shutdown
    // short (torque goes off before the process exits), and say so.
    ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::Relaxed) {
            eprintln!("visa-runtime: already stopping: turning torque off before exiting");
        }
    })
    .context("install the signal handler")
    .map_err(setup)?;
    // A panic unwinds through the controller, whose drop turns torque off; catching it here
    // lets the log still be finished and the exit code say what happened.
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let mut c = Controller::start(transport, calib, &policy, config, sender, &stop)?;
        let r = c.run();
        let torque = c.shutdown();
        drop(c.take_log());
        Ok((r, torque))
    }));
    let log_stats = logger.map(|l| (l.path().to_path_buf(), l.finish()));
    if let Some((path, stats)) = &log_stats {
        match stats {
            Ok(s) if s.dropped > 0 => eprintln!(
                "visa-runtime: log {} ({} messages; {} records dropped because the logger fell behind, marked in the log)",
                path.display(),
                s.messages,
                s.dropped
            ),
            Ok(s) => eprintln!("visa-runtime: log {} ({} messages)", path.display(), s.messages),
            Err(e) => eprintln!("visa-runtime: log {} failed: {e}", path.display()),
        }
    }
    let result = match outcome {
        // The unwinding controller's drop ran the shutdown; it said on stderr what it found.
        Err(_) if visa_runtime::controller::torque_in_doubt() => return Err(Failure::TorqueNotOff(None)),
        Err(_) => return Err(Failure::Panic),
        // Start-up failed: it turned torque off first, and its message says whether every servo
        // confirmed it.
        Ok(Err(a)) => Err(a),
        Ok(Ok((r, Err(torque)))) => {
            if let Err(a) = &r {
                eprintln!("visa-runtime: {a}");
            }
            return Err(Failure::TorqueNotOff(Some(torque)));
        }
        Ok(Ok((r, Ok(())))) => r,
    };
    let report = result.map_err(Failure::Abort)?;
    let n = report.successes.len().max(1);
    let ok = report.successes.iter().filter(|&&s| s).count();
    let mean_err = report.angle_errors.iter().sum::<f64>() / n as f64;
    println!(
        "{} episode(s): success {ok}/{} ({:.0}%), mean final angle error {mean_err:.3} rad; {} ticks, {} overruns, {} failed reads, worst start lateness {:.0} µs{}",
        report.successes.len(),
        report.successes.len(),
        100.0 * ok as f64 / n as f64,
        report.ticks,
        report.overruns,
        report.failed_ticks,
        report.worst_late_us,
        if report.interrupted { "; interrupted" } else { "" }
    );
    Ok(())
}

/// Exit code after a panic (torque was turned off as the controller unwound).
const EXIT_PANIC: u8 = 8;

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure::Setup(e)) => {
            eprintln!("visa-runtime: {e:#}");
            ExitCode::from(1)
        }
        Err(Failure::Abort(Abort::Interrupted)) => {
            eprintln!("visa-runtime: interrupted before the first episode; torque off");
            ExitCode::SUCCESS
        }
        // A start-up failure says itself whether torque went off everywhere.
        Err(Failure::Abort(a @ Abort::Startup(_))) => {
            eprintln!("visa-runtime: {a}");
            ExitCode::from(a.exit_code() as u8)
        }
        Err(Failure::Abort(a)) => {
            eprintln!("visa-runtime: {a}; torque off");
            ExitCode::from(a.exit_code() as u8)
        }
        Err(Failure::TorqueNotOff(e)) => {
            let what = e.map_or_else(
                || "after a panic, torque is not confirmed off (see above)".into(),
                |e| e.to_string(),
            );
            eprintln!("visa-runtime: DANGER: {what}; the claw may still hold torque: cut its power");
            ExitCode::from(EXIT_TORQUE_NOT_OFF as u8)
        }
        Err(Failure::Panic) => {
            eprintln!("visa-runtime: internal error (a panic, above); torque off; please report it");
            ExitCode::from(EXIT_PANIC)
        }
    }
}
