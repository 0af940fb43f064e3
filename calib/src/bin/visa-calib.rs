//! `visa-calib`: calibration files for the D'Claw.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use calib::{Calibration, JOINT_NAMES};
use clap::{Parser, Subcommand};

#[derive(Parser, Debug)]
#[command(
    name = "visa-calib",
    version,
    about = "Calibration files for the D'Claw: servo IDs, models, offsets, signs, limits, valve zero, plant parameters",
    long_about = "Calibration files for the D'Claw: servo IDs and models, offsets and signs (q = ticks·2π/4096·sign + \
                  offset), position and velocity limits, the valve zero, and identified plant parameters. The same \
                  file is read by visa-runtime --calib and hil serve --calib.\n\nThe bus procedures (zero, valve-zero, \
                  check, excite, sysid) are not in this build yet."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Validate a calibration file and print it as a table.
    Show {
        /// The file.
        file: PathBuf,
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
            j.to_ticks(0.0).0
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
        v.to_ticks(0.0).0
    );
    match &c.plant {
        Some(p) => println!("plant parameters: {p:?}"),
        None => println!("plant parameters: none (nominal simulator)"),
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Show { file } => {
            let c = Calibration::load(&file).with_context(|| format!("{}", file.display()))?;
            show(&c);
        }
        Command::Default { out } => {
            Calibration::dclaw_default().save(&out)?;
            println!("wrote {}", out.display());
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("visa-calib: {e:#}");
            ExitCode::FAILURE
        }
    }
}
