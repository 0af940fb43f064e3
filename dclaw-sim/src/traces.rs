//! Validation against MuJoCo: replay the seeded open-loop action sequences of
//! `mujoco-dclaw-traces.csv` and compare joint trajectories and valve statistics.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use visa_runtime::contract::{ActionTransform, JOINTS};

use crate::model::DClawModel;
use crate::sim::{Params, Sim};
use crate::task::RESET_POSE;

/// One recorded episode.
#[derive(Debug, Clone, PartialEq)]
pub struct TraceEpisode {
    /// Episode number in the file.
    pub episode: u32,
    /// Action-sequence kind (`uniform`, `smooth`).
    pub kind: String,
    /// Initial valve angle.
    pub theta0: f64,
    /// Actions, one per control step.
    pub actions: Vec<[f32; JOINTS]>,
    /// Joint angles after each step.
    pub joints: Vec<[f64; JOINTS]>,
    /// Valve angle after each step.
    pub valve: Vec<f64>,
    /// Valve velocity after each step.
    pub valve_vel: Vec<f64>,
}

/// A malformed trace file.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TraceError {
    /// The header lacks a column.
    #[error("trace header has no `{0}` column")]
    MissingColumn(String),
    /// A field does not parse.
    #[error("line {line}: `{field}` is not a number")]
    BadNumber {
        /// 1-based line.
        line: usize,
        /// The field's text.
        field: String,
    },
    /// A row has too few fields.
    #[error("line {line}: {found} fields, the header has {expected}")]
    ShortRow {
        /// 1-based line.
        line: usize,
        /// Fields found.
        found: usize,
        /// Fields expected.
        expected: usize,
    },
    /// Steps of an episode are missing or out of order.
    #[error("episode {0}: steps are not 0, 1, 2, ... in order")]
    StepOrder(u32),
    /// No rows.
    #[error("the trace file holds no episodes")]
    Empty,
}

/// Parses the trace CSV.
pub fn parse(text: &str) -> Result<Vec<TraceEpisode>, TraceError> {
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let (_, header) = lines.next().ok_or(TraceError::Empty)?;
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    let col = |name: &str| {
        cols.iter()
            .position(|c| *c == name)
            .ok_or_else(|| TraceError::MissingColumn(name.to_string()))
    };
    let (ep, step, kind, theta0) = (col("episode")?, col("step")?, col("kind")?, col("theta0")?);
    let a: Vec<usize> = (0..JOINTS).map(|i| col(&format!("a{i}"))).collect::<Result<_, _>>()?;
    let q: Vec<usize> = (0..JOINTS).map(|i| col(&format!("q{i}"))).collect::<Result<_, _>>()?;
    let (valve, valve_vel) = (col("valve")?, col("valve_vel")?);
    let mut episodes: BTreeMap<(u32, String), TraceEpisode> = BTreeMap::new();
    for (i, line) in lines {
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        if f.len() < cols.len() {
            return Err(TraceError::ShortRow {
                line: i + 1,
                found: f.len(),
                expected: cols.len(),
            });
        }
        let num = |k: usize| {
            f[k].parse::<f64>().map_err(|_| TraceError::BadNumber {
                line: i + 1,
                field: f[k].to_string(),
            })
        };
        let e = num(ep)? as u32;
        let s = num(step)? as usize;
        let entry = episodes
            .entry((e, f[kind].to_string()))
            .or_insert_with(|| TraceEpisode {
                episode: e,
                kind: f[kind].to_string(),
                theta0: 0.0,
                actions: Vec::new(),
                joints: Vec::new(),
                valve: Vec::new(),
                valve_vel: Vec::new(),
            });
        if s != entry.actions.len() {
            return Err(TraceError::StepOrder(e));
        }
        entry.theta0 = num(theta0)?;
        let mut act = [0f32; JOINTS];
        let mut qs = [0f64; JOINTS];
        for j in 0..JOINTS {
            act[j] = num(a[j])? as f32;
            qs[j] = num(q[j])?;
        }
        entry.actions.push(act);
        entry.joints.push(qs);
        entry.valve.push(num(valve)?);
        entry.valve_vel.push(num(valve_vel)?);
    }
    if episodes.is_empty() {
        return Err(TraceError::Empty);
    }
    Ok(episodes.into_values().collect())
}

/// Replays `ep`'s actions from the reset pose and its initial valve angle.
pub fn replay(ep: &TraceEpisode, params: &Params, dt: f64, substeps: usize) -> TraceEpisode {
    let transform = ActionTransform::dclaw();
    let mut sim = Sim::new(DClawModel::robel(), params.clone(), dt);
    sim.reset(RESET_POSE, ep.theta0);
    let mut out = TraceEpisode {
        actions: ep.actions.clone(),
        joints: Vec::new(),
        valve: Vec::new(),
        valve_vel: Vec::new(),
        ..ep.clone()
    };
    for a in &ep.actions {
        let target = transform.apply(a, &sim.joints()).unwrap_or_else(|_| sim.joints());
        sim.set_ctrl(target);
        for _ in 0..substeps {
            sim.step();
        }
        out.joints.push(sim.joints());
        out.valve.push(sim.valve());
        out.valve_vel.push(sim.valve_velocity());
    }
    out
}

/// Valve statistics over a set of episodes of one kind.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValveStats {
    /// Mean |θ_final − θ_0|, rad.
    pub mean_displacement: f64,
    /// Median of the same, rad.
    pub median_displacement: f64,
    /// Fraction of episodes with displacement above 0.5 rad.
    pub fraction_above_half: f64,
    /// Mean of Σ|Δθ| per episode, rad.
    pub mean_travel: f64,
}

/// Valve statistics of `episodes`.
pub fn valve_stats<'a>(episodes: impl IntoIterator<Item = &'a TraceEpisode>) -> ValveStats {
    let mut disp = Vec::new();
    let mut travel = Vec::new();
    for e in episodes {
        let last = e.valve.last().copied().unwrap_or(e.theta0);
        disp.push((last - e.theta0).abs());
        let mut prev = e.theta0;
        let mut t = 0.0;
        for &v in &e.valve {
            t += (v - prev).abs();
            prev = v;
        }
        travel.push(t);
    }
    let n = disp.len().max(1) as f64;
    let mut sorted = disp.clone();
    sorted.sort_by(|a, b| a.total_cmp(b));
    let median = match sorted.len() {
        0 => 0.0,
        l if l % 2 == 1 => sorted[l / 2],
        l => 0.5 * (sorted[l / 2 - 1] + sorted[l / 2]),
    };
    ValveStats {
        mean_displacement: disp.iter().sum::<f64>() / n,
        median_displacement: median,
        fraction_above_half: disp.iter().filter(|&&d| d > 0.5).count() as f64 / n,
        mean_travel: travel.iter().sum::<f64>() / n,
    }
}

/// One episode's errors against the reference. Contact makes a few episodes diverge (a finger
/// that passes a spoke or another finger on the other side in one simulator), and those few
/// dominate the set's RMS: these say which.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeErrors {
    /// Episode number in the file.
    pub episode: u32,
    /// Per-step joint RMS error, rad.
    pub joint_rms: f64,
    /// Per-step valve angle RMS error, rad.
    pub valve_rms: f64,
    /// |our final valve angle − the reference's|, rad.
    pub final_valve: f64,
}

/// The comparison `sim-check` prints.
#[derive(Debug, Clone, PartialEq)]
pub struct Report {
    /// Per-step joint RMS error against the reference, rad.
    pub joint_rms: f64,
    /// Joint RMS error of a model that tracks its targets perfectly, for scale.
    pub tracking_lag_rms: f64,
    /// Per-step valve angle RMS error against the reference, rad.
    pub valve_rms: f64,
    /// Per episode, in file order.
    pub per_episode: Vec<EpisodeErrors>,
    /// Per kind: (kind, reference stats, our stats).
    pub valve: Vec<(String, ValveStats, ValveStats)>,
    /// Episodes compared.
    pub episodes: usize,
}

/// Replays every reference episode and compares.
pub fn compare(reference: &[TraceEpisode], ours: &[TraceEpisode]) -> Report {
    let transform = ActionTransform::dclaw();
    let (mut se, mut lag, mut n) = (0.0, 0.0, 0usize);
    let (mut valve_se, mut valve_n) = (0.0, 0usize);
    let mut per_episode = Vec::with_capacity(reference.len());
    for (r, o) in reference.iter().zip(ours) {
        let (mut ep_valve_se, mut ep_valve_n) = (0.0, 0usize);
        for (vr, vo) in r.valve.iter().zip(&o.valve) {
            ep_valve_se += (vr - vo).powi(2);
            ep_valve_n += 1;
        }
        let final_valve = match (r.valve.last(), o.valve.last()) {
            (Some(vr), Some(vo)) => (vr - vo).abs(),
            _ => 0.0,
        };
        let (mut ep_se, mut ep_n) = (0.0, 0usize);
        let mut prev = RESET_POSE;
        for ((qr, qo), a) in r.joints.iter().zip(&o.joints).zip(&r.actions) {
            let target = transform.apply(a, &prev).unwrap_or(prev);
            for j in 0..JOINTS {
                ep_se += (qr[j] - qo[j]).powi(2);
                lag += (qr[j] - target[j]).powi(2);
                ep_n += 1;
            }
            prev = *qr;
        }
        (se, n, valve_se, valve_n) = (se + ep_se, n + ep_n, valve_se + ep_valve_se, valve_n + ep_valve_n);
        per_episode.push(EpisodeErrors {
            episode: r.episode,
            joint_rms: (ep_se / ep_n.max(1) as f64).sqrt(),
            valve_rms: (ep_valve_se / ep_valve_n.max(1) as f64).sqrt(),
            final_valve,
        });
    }
    let mut kinds: Vec<String> = reference.iter().map(|e| e.kind.clone()).collect();
    kinds.dedup();
    kinds.sort();
    kinds.dedup();
    let valve = kinds
        .into_iter()
        .map(|k| {
            let rs = valve_stats(reference.iter().filter(|e| e.kind == k));
            let os = valve_stats(ours.iter().filter(|e| e.kind == k));
            (k, rs, os)
        })
        .collect();
    Report {
        joint_rms: (se / n.max(1) as f64).sqrt(),
        tracking_lag_rms: (lag / n.max(1) as f64).sqrt(),
        valve_rms: (valve_se / valve_n.max(1) as f64).sqrt(),
        per_episode,
        valve,
        episodes: reference.len(),
    }
}

/// Writes episodes back in the input's columns.
pub fn to_csv(episodes: &[TraceEpisode]) -> String {
    let mut s = String::from("episode,step,kind,theta0");
    for p in ["a", "q"] {
        for j in 0..JOINTS {
            let _ = write!(s, ",{p}{j}");
        }
    }
    s.push_str(",valve,valve_vel\n");
    for e in episodes {
        for t in 0..e.actions.len() {
            let _ = write!(s, "{},{},{},{:.6}", e.episode, t, e.kind, e.theta0);
            for a in e.actions[t] {
                let _ = write!(s, ",{a:.6}");
            }
            for q in e.joints[t] {
                let _ = write!(s, ",{q:.6}");
            }
            let _ = writeln!(s, ",{:.6},{:.6}", e.valve[t], e.valve_vel[t]);
        }
    }
    s
}
