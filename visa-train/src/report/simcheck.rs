//! `visa-train sim-check`: our simulator against MuJoCo's recorded response.

use dclaw_sim::traces::{replay, Report, TraceEpisode, ValveStats};
use dclaw_sim::Params;
use rayon::prelude::*;
use serde::Serialize;

/// Replays every episode (in parallel) with ROBEL's timing and nominal dynamics.
pub fn replay_all(reference: &[TraceEpisode]) -> Vec<TraceEpisode> {
    let params = Params::default();
    reference.par_iter().map(|e| replay(e, &params, 0.0025, 40)).collect()
}

#[derive(Debug, Serialize)]
struct StatsJson {
    mean_abs_displacement: f64,
    median_abs_displacement: f64,
    fraction_above_0_5_rad: f64,
    mean_total_travel: f64,
}

impl From<ValveStats> for StatsJson {
    fn from(s: ValveStats) -> Self {
        StatsJson {
            mean_abs_displacement: s.mean_displacement,
            median_abs_displacement: s.median_displacement,
            fraction_above_0_5_rad: s.fraction_above_half,
            mean_total_travel: s.mean_travel,
        }
    }
}

#[derive(Debug, Serialize)]
struct KindJson {
    kind: String,
    mujoco: StatsJson,
    ours: StatsJson,
    /// ours / mujoco − 1 per statistic, in the order above.
    relative_error: [f64; 4],
}

#[derive(Debug, Serialize)]
struct EpisodeJson {
    episode: u32,
    joint_rms_error: f64,
    valve_rms_error: f64,
    final_valve_error: f64,
}

#[derive(Debug, Serialize)]
struct ReportJson {
    episodes: usize,
    joint_rms_error: f64,
    perfect_tracker_rms_error: f64,
    valve_rms_error: f64,
    worst_final_valve_error: f64,
    /// Per episode: joint and valve RMS errors, and |ours − MuJoCo| of the final valve angle.
    per_episode: Vec<EpisodeJson>,
    /// The joint RMS error over every episode but the one with the largest joint error: how
    /// much of the figure one diverging episode makes.
    joint_rms_error_without_worst: f64,
    valve: Vec<KindJson>,
}

/// The episode whose final valve angle is furthest from the reference's: (episode, error).
fn worst(report: &Report) -> (u32, f64) {
    report
        .per_episode
        .iter()
        .map(|e| (e.episode, e.final_valve))
        .fold((0, 0.0), |w, e| if e.1 > w.1 { e } else { w })
}

/// The episode with the largest joint error, and the set's joint RMS without it (episodes
/// have equal lengths in the trace files, so the RMS of the rest is a mean of their squares).
fn worst_joint(report: &Report) -> (u32, f64, f64) {
    let w = report
        .per_episode
        .iter()
        .copied()
        .max_by(|a, b| a.joint_rms.total_cmp(&b.joint_rms));
    match w {
        Some(w) if report.per_episode.len() > 1 => {
            let rest: f64 = report
                .per_episode
                .iter()
                .filter(|e| e.episode != w.episode)
                .map(|e| e.joint_rms.powi(2))
                .sum();
            (
                w.episode,
                w.joint_rms,
                (rest / (report.per_episode.len() - 1) as f64).sqrt(),
            )
        }
        _ => (0, report.joint_rms, report.joint_rms),
    }
}

fn rel(ours: f64, reference: f64) -> f64 {
    if reference == 0.0 {
        if ours == 0.0 {
            0.0
        } else {
            f64::INFINITY
        }
    } else {
        ours / reference - 1.0
    }
}

fn relative(ours: &ValveStats, reference: &ValveStats) -> [f64; 4] {
    [
        rel(ours.mean_displacement, reference.mean_displacement),
        rel(ours.median_displacement, reference.median_displacement),
        rel(ours.fraction_above_half, reference.fraction_above_half),
        rel(ours.mean_travel, reference.mean_travel),
    ]
}

/// The report as one JSON object.
pub fn to_json(report: &Report) -> String {
    let j = ReportJson {
        episodes: report.episodes,
        joint_rms_error: report.joint_rms,
        perfect_tracker_rms_error: report.tracking_lag_rms,
        valve_rms_error: report.valve_rms,
        worst_final_valve_error: worst(report).1,
        per_episode: report
            .per_episode
            .iter()
            .map(|e| EpisodeJson {
                episode: e.episode,
                joint_rms_error: e.joint_rms,
                valve_rms_error: e.valve_rms,
                final_valve_error: e.final_valve,
            })
            .collect(),
        joint_rms_error_without_worst: worst_joint(report).2,
        valve: report
            .valve
            .iter()
            .map(|(k, reference, ours)| KindJson {
                kind: k.clone(),
                mujoco: (*reference).into(),
                ours: (*ours).into(),
                relative_error: relative(ours, reference),
            })
            .collect(),
    };
    serde_json::to_string(&j).expect("serialisable")
}

/// An error in radians: four decimals, or two significant digits below a milliradian (the
/// simulator matches MuJoCo to rounding on most sets, where four decimals would print zero).
fn small(x: f64) -> String {
    if x == 0.0 || x >= 1e-3 {
        format!("{x:.4}")
    } else {
        format!("{x:.1e}")
    }
}

/// The report as a table.
pub fn to_text(report: &Report) -> String {
    let (worst_episode, worst_error) = worst(report);
    let (worst_joint_episode, worst_joint_rms, without) = worst_joint(report);
    let mut finals: Vec<f64> = report.per_episode.iter().map(|e| e.final_valve).collect();
    finals.sort_by(f64::total_cmp);
    let median = finals.get(finals.len() / 2).copied().unwrap_or(0.0);
    let mut s = format!(
        "{} episodes replayed from the reference's initial valve angles and actions\n\
         joint position RMS error vs MuJoCo: {} rad per step (target <= 0.01; a model that tracks its \
         targets perfectly scores {:.4})\n\
         worst episode by joint error: {worst_joint_episode} ({} rad); the others together: {} rad\n\
         valve angle RMS error vs MuJoCo: {} rad per step (target <= 0.02)\n\
         final valve angle error per episode: median {} rad, worst {} rad (episode {worst_episode}); \
         every episode's in --json\n\n\
         valve statistic                    MuJoCo     ours   ours/MuJoCo-1 (target within +-3%)\n",
        report.episodes,
        small(report.joint_rms),
        report.tracking_lag_rms,
        small(worst_joint_rms),
        small(without),
        small(report.valve_rms),
        small(median),
        small(worst_error),
    );
    for (k, r, o) in &report.valve {
        let e = relative(o, r);
        let rows = [
            (
                "mean |displacement| per episode",
                r.mean_displacement,
                o.mean_displacement,
                e[0],
            ),
            (
                "median |displacement|",
                r.median_displacement,
                o.median_displacement,
                e[1],
            ),
            (
                "fraction above 0.5 rad",
                r.fraction_above_half,
                o.fraction_above_half,
                e[2],
            ),
            ("mean total travel", r.mean_travel, o.mean_travel, e[3]),
        ];
        for (name, a, b, err) in rows {
            s += &format!("{k:>8} {name:<32} {a:>7.3}  {b:>7.3}   {:>+6.1}%\n", err * 100.0);
        }
    }
    s
}
