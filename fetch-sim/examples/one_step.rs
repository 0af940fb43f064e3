//! Where the grip model parts from MuJoCo, one step at a time: every step of a trace set
//! replayed from MuJoCo's own state (its grip position, and as velocity its last step's
//! displacement over the step's 40 ms), the grip alone under the weld and the table, binned
//! by where the grip is (over the table or past one of its edges; low, its fingertips within
//! 1.2 cm of the top's height, or high). Open-loop figures (`visa-train sim-check`) mix a
//! model's error with how it compounds; these do not. The block is left out, so steps where
//! a finger is on it are skipped.
//!
//!     cargo run --release -p fetch-sim --example one_step -- fetch-sim/traces/mujoco-fetch-press.csv
//!
//! Per bin: steps, the RMS one-step error per axis, and MuJoCo's displacement as a share of
//! ours (least squares per axis; about 0.93–0.96 in free motion, where the velocity taken
//! from the last step is a little low).

use fetch_sim::gripper::{Grip, Weld, TABLE_TOP, TABLE_X, TABLE_Y};
use std::collections::BTreeMap;

/// Steps, squared error sums, and the sums for the least-squares share, per axis.
#[derive(Default)]
struct Bin {
    steps: usize,
    err: [f64; 3],
    cross: [f64; 3],
    ours: [f64; 3],
}

fn region(p: [f64; 3]) -> String {
    let side = if (TABLE_X.0..TABLE_X.1).contains(&p[0]) && (TABLE_Y.0..TABLE_Y.1).contains(&p[1]) {
        "over the table"
    } else if p[0] >= TABLE_X.1 {
        "past the far edge"
    } else if p[0] < TABLE_X.0 {
        "before the near edge"
    } else {
        "beside a side edge"
    };
    let low = p[2] < TABLE_TOP + 0.03;
    format!("{side}, {}", if low { "low" } else { "high" })
}

fn main() {
    let Some(path) = std::env::args().nth(1) else {
        eprintln!("usage: one_step TRACES.csv (scripts/fetch_traces.py's format)");
        std::process::exit(2);
    };
    let eps = match fetch_sim::traces::read(&path) {
        Ok(eps) => eps,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    };
    let mut bins: BTreeMap<(String, String), Bin> = BTreeMap::new();
    for e in &eps {
        for t in 1..e.steps.len() - 1 {
            let (before, now, next) = (&e.steps[t - 1], &e.steps[t], &e.steps[t + 1]);
            let Some(a) = now.action else { continue };
            if now.touch.iter().chain(&next.touch).any(|&c| c) {
                continue;
            }
            let vel = core::array::from_fn(|k| (now.grip[k] - before.grip[k]) / 0.04);
            let mut g = Grip { pos: now.grip, vel };
            g.step(&Weld::fetch(), [a[0], a[1], a[2]]);
            let b = bins.entry((e.source.clone(), region(now.grip))).or_default();
            b.steps += 1;
            for k in 0..3 {
                let (theirs, ours) = (next.grip[k] - now.grip[k], g.pos[k] - now.grip[k]);
                b.err[k] += (ours - theirs).powi(2);
                b.cross[k] += theirs * ours;
                b.ours[k] += ours * ours;
            }
        }
    }
    println!("{path}: the grip one step from MuJoCo's state");
    println!(
        "{:<8} {:<28} {:>6} {:>24} {:>24}",
        "source", "where", "steps", "error x / y / z (mm)", "MuJoCo / ours x / y / z"
    );
    for ((source, place), b) in bins {
        let n = b.steps as f64;
        let rms = b.err.map(|s| 1e3 * (s / n).sqrt());
        let share: [f64; 3] = core::array::from_fn(|k| b.cross[k] / b.ours[k].max(1e-12));
        println!(
            "{source:<8} {place:<28} {:>6} {:>8.1} {:>6.1} {:>6.1}   {:>8.2} {:>6.2} {:>6.2}",
            b.steps, rms[0], rms[1], rms[2], share[0], share[1], share[2]
        );
    }
}
