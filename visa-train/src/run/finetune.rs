//! `visa-train finetune`: continue a simulated run's critic and actor offline on the robot's
//! own rollouts, read from `visa-runtime`'s MCAP logs.
//!
//! Logs are read with the runtime's own reader (which accepts a file cut short by a crash),
//! checked against the run ([`LogRules`]: observation layout, task, control rate, the models
//! of the run's lineage, one calibration shared by every file) and rebuilt into episodes; a
//! file or episode that does not fit is skipped with a warning naming it and the reason, so
//! nothing is mixed in silently. Updates mix logged
//! rows with simulated replay (`--sim-mix`), optionally with a behaviour-cloning term (`--bc`).
//! Held-out log episodes give a before/after offline measure: the critic's accuracy at picking
//! each row's own future among the batch, and the actor's log-likelihood of the logged actions.
//!
//! With `--plant-from-logs`, a simulated stage comes first: the simulator's plant is fitted
//! to the logged episodes ([`dclaw_sim::fit`]: the servo gain and valve hinge whose open-loop
//! replays land nearest the robot's), and the run trains `--sim-steps` in it, warm-started as
//! `train --init-from` does. Offline updates alone cannot move a policy far from the logged
//! behaviour without the critic leading it astray (`results/sim-to-real/levers`); a
//! simulator that moves like the robot can, and it is the logs that say how the robot moves.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use visa_runtime::contract::{actor_input, ACTOR_INPUT, GOAL_DIM, JOINTS};
use visa_runtime::model::{DType, OBSERVATION_LAYOUT};

use crate::env::Dims;
use crate::learners::{Agent, Algo, Batch};
use crate::losses;
use crate::nn::Tape;
use crate::replay::{Episode, ReplayBuffer, Row};
use crate::run::Checkpoint;

/// Episodes rebuilt from logs, with what was skipped and why.
#[derive(Debug, Clone, Default)]
pub struct LoggedData {
    /// Usable episodes (states s_0..s_T, T ≥ 1 transitions).
    pub episodes: Vec<Episode>,
    /// The desired goal each episode pursued, per state.
    pub goals: Vec<Vec<[f32; GOAL_DIM]>>,
    /// The log's time of each episode's states, s from its first: how long each action was
    /// really held, which the plant fit replays (a loop that ran late held its command longer).
    pub times_s: Vec<Vec<f64>>,
    /// Warnings: file and episode, and what was wrong.
    pub warnings: Vec<String>,
    /// Files that contributed at least one episode.
    pub files_used: usize,
    /// The calibration the used files were recorded with (they all agree, or match `--calib`).
    pub calibration: Option<calib::Calibration>,
}

fn finite<const N: usize>(rows: &[[f32; N]]) -> bool {
    rows.iter().all(|r| r.iter().all(|v| v.is_finite()))
}

/// What a log must match to be trained on.
#[derive(Debug, Clone)]
pub struct LogRules {
    /// The run's task family: a Screw log holds no Turn transitions.
    pub task: visa_runtime::contract::TaskKind,
    /// The run's control rate, Hz: a transition is one control period.
    pub rate_hz: f64,
    /// Hex content hashes of the models whose logs belong to this run (its own exports and
    /// its ancestors'); `None` takes logs of any model.
    pub models: Option<Vec<String>>,
    /// The calibration every log must have been recorded with; `None`: the first usable
    /// file's, so that all files at least agree with each other.
    pub calibration: Option<calib::Calibration>,
}

impl LogRules {
    /// Rules that check layout, joint order and one shared calibration only (any task,
    /// rate and model): for reading logs outside a fine-tuning run.
    pub fn lenient(task: visa_runtime::contract::TaskKind) -> LogRules {
        LogRules {
            task,
            rate_hz: 1.0 / visa_runtime::contract::CONTROL_PERIOD_S,
            models: None,
            calibration: None,
        }
    }
}

/// The hex content hashes of the models whose logs belong to the run in `dir`: every export
/// of its checkpoint `ck` (f32, f16, int8; export is a pure function of the weights, so a
/// model exported anywhere is recognised) and its ancestors' (the `lineage` its
/// `finetune.json` or, for a warm-started run, its `init-from.json` records).
pub fn lineage(ck: &Checkpoint, dir: &Path) -> Result<Vec<String>> {
    let task = ck.config.task()?;
    let mut hashes = Vec::new();
    for dtype in [DType::F32, DType::F16, DType::I8] {
        let bytes = super::export::model_bytes(&ck.agent, task, dtype)?;
        let mut storage = vec![0f32; bytes.len() + 1024];
        let policy = visa_runtime::model::Policy::load(&bytes, &mut storage).context("load the run's own export")?;
        hashes.push(hex(&policy.hash));
    }
    // The ancestors' hashes, as the files that record a run's origin list them.
    #[derive(Deserialize)]
    struct Recorded {
        lineage: Vec<String>,
    }
    for name in ["finetune.json", super::INIT_FROM_FILE] {
        let path = dir.join(name);
        if path.exists() {
            let text = std::fs::read_to_string(&path).with_context(|| format!("read {}", path.display()))?;
            let r: Recorded =
                serde_json::from_str(&text).with_context(|| format!("{} does not parse", path.display()))?;
            hashes.extend(r.lineage);
        }
    }
    hashes.sort();
    hashes.dedup();
    Ok(hashes)
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Why a log's metadata does not fit `rules` (`reference` is the calibration the files
/// share so far, and the file it came from).
fn misfit(
    metadata: &std::collections::BTreeMap<String, String>,
    rules: &LogRules,
    reference: &Option<(calib::Calibration, String)>,
) -> Option<String> {
    let get = |k: &str| metadata.get(k).map(String::as_str);
    match get("observation_layout") {
        Some(l) if l == OBSERVATION_LAYOUT => {}
        Some(l) => {
            return Some(format!(
                "its observation layout is `{l}`; this trainer's is `{OBSERVATION_LAYOUT}`"
            ))
        }
        None => return Some("no observation_layout in its metadata (not a visa-runtime log?)".into()),
    }
    let task = format!("{:?}", rules.task).to_lowercase();
    match get("task") {
        Some(t) if t == task => {}
        Some(t) => return Some(format!("it is a {t} log; the run learns a {task} task")),
        None => return Some("no task in its metadata".into()),
    }
    match get("rate_hz").map(str::parse::<f64>) {
        Some(Ok(r)) if (r - rules.rate_hz).abs() < 1e-6 => {}
        Some(Ok(r)) => {
            return Some(format!(
                "it was logged at {r} Hz; the run's transitions are {} Hz control periods",
                rules.rate_hz
            ))
        }
        Some(Err(_)) | None => return Some("no readable rate_hz in its metadata".into()),
    }
    if let Some(models) = &rules.models {
        match get("model_hash") {
            Some(h) if models.iter().any(|m| m == h) => {}
            Some(h) => {
                return Some(format!(
                    "it was recorded by model {}…, which is not this run's nor an ancestor's (--any-model takes it)",
                    &h[..h.len().min(12)]
                ))
            }
            None => return Some("no model_hash in its metadata (--any-model takes it)".into()),
        }
    }
    let Some(text) = get("calibration") else {
        return Some("no calibration in its metadata".into());
    };
    let c = match calib::Calibration::from_toml(text) {
        Ok(c) => c,
        Err(e) => return Some(format!("its calibration does not parse: {e}")),
    };
    let default_ids = calib::Calibration::dclaw_default().ids();
    if c.ids() != default_ids {
        return Some(format!(
            "its calibration orders the servos {:?}; training used {:?}",
            c.ids(),
            default_ids
        ));
    }
    let differs = |r: &calib::Calibration| -> Vec<u8> {
        c.all()
            .zip(r.all())
            .filter(|(a, b)| a != b)
            .map(|(a, _)| a.id)
            .collect()
    };
    if let Some(r) = &rules.calibration {
        let ids = differs(r);
        if !ids.is_empty() {
            return Some(format!("its calibration differs from --calib's at servo(s) {ids:?}"));
        }
    } else if let Some((r, first)) = reference {
        let ids = differs(r);
        if !ids.is_empty() {
            return Some(format!(
                "its calibration differs at servo(s) {ids:?} from {first}'s, which the files before it share"
            ));
        }
    }
    None
}

/// Reads `paths`, keeping what fits `rules`.
pub fn read_logs(paths: &[PathBuf], rules: &LogRules) -> LoggedData {
    let mut out = LoggedData::default();
    let mut reference: Option<(calib::Calibration, String)> = None;
    for path in paths {
        let name = path.display();
        let bytes = match std::fs::read(path) {
            Ok(b) => b,
            Err(e) => {
                out.warnings.push(format!("{name}: skipped, cannot read it: {e}"));
                continue;
            }
        };
        let log = match visa_runtime::controller::log::read(&bytes) {
            Ok(l) => l,
            Err(e) => {
                out.warnings.push(format!("{name}: skipped, {e}"));
                continue;
            }
        };
        for w in &log.warnings {
            out.warnings.push(format!("{name}: {w}"));
        }
        if let Some(why) = misfit(&log.metadata, rules, &reference) {
            out.warnings.push(format!("{name}: skipped, {why}"));
            continue;
        }
        let before = out.episodes.len();
        for e in &log.episodes {
            let n = e.states.len();
            let what = format!("{name}: episode {}", e.number);
            if n != e.actions.len() || n != e.achieved_goals.len() || n != e.desired_goals.len() {
                out.warnings
                    .push(format!("{what}: skipped, its channels disagree in length"));
                continue;
            }
            if n < 2 {
                out.warnings
                    .push(format!("{what}: skipped, {n} tick(s) hold no transition"));
                continue;
            }
            if !(finite(&e.states) && finite(&e.actions) && finite(&e.achieved_goals) && finite(&e.desired_goals)) {
                out.warnings
                    .push(format!("{what}: skipped, it holds non-finite values"));
                continue;
            }
            if e.actions.iter().any(|a| a.iter().any(|v| v.abs() > 1.0 + 1e-6)) {
                out.warnings.push(format!("{what}: skipped, actions outside [−1, 1]"));
                continue;
            }
            if !e.complete {
                out.warnings.push(format!(
                    "{what}: incomplete (the run stopped inside it); its {n} ticks are used"
                ));
            }
            // A failed tick or a dropped record is a hole: each gap-free run of ticks is an
            // episode of its own, so no transition is stitched across the hole.
            let segments = e.segments();
            if segments.len() > 1 || !e.gaps.is_empty() {
                out.warnings.push(format!(
                    "{what}: gaps at step(s) {:?}; used as {} gap-free piece(s)",
                    e.gaps,
                    segments.iter().filter(|r| r.len() >= 2).count()
                ));
            }
            for r in segments.into_iter().filter(|r| r.len() >= 2) {
                // Tick t logged (s_t, a_t): the last tick's action has no logged successor state.
                out.episodes.push(
                    Episode::from_rows(
                        Dims::CLAW,
                        &e.states[r.clone()],
                        &e.achieved_goals[r.clone()],
                        &e.actions[r.start..r.end - 1],
                    )
                    .expect("a gap-free piece of a checked log episode"),
                );
                out.goals.push(e.desired_goals[r.clone()].to_vec());
                let t0 = e.times_ns[r.start] as i128;
                out.times_s
                    .push(e.times_ns[r].iter().map(|&t| (t as i128 - t0) as f64 * 1e-9).collect());
            }
        }
        if out.episodes.len() > before {
            out.files_used += 1;
            if reference.is_none() {
                let text = &log.metadata["calibration"];
                reference = calib::Calibration::from_toml(text).ok().map(|c| (c, name.to_string()));
            }
        }
    }
    out.calibration = reference.map(|(c, _)| c);
    out
}

/// Settings of one fine-tuning run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FinetuneConfig {
    /// The learner to continue as (visa or crl-cpc; default the checkpoint's).
    pub algo: Option<Algo>,
    /// Behaviour-cloning weight on logged actions.
    pub bc: f32,
    /// Gradient updates.
    pub updates: u64,
    /// Fraction of each batch drawn from the checkpoint's simulated replay.
    pub sim_mix: f64,
    /// Fraction of log episodes held out for the before/after metric.
    pub holdout: f64,
    /// Seed.
    pub seed: u64,
    /// Train on logs of any model, not only the run's lineage.
    #[serde(default)]
    pub any_model: bool,
    /// The calibration every log must carry (`--calib`); `None`: the files must agree.
    #[serde(default)]
    pub calibration: Option<PathBuf>,
    /// Of the `updates`, how many first change only the critics (`--critic-warmup`).
    #[serde(default)]
    pub critic_warmup: u64,
    /// The actor's learning rate while fine-tuning (`None`: the run's).
    #[serde(default)]
    pub lr_actor: Option<f32>,
    /// The critics' learning rate while fine-tuning (`None`: the run's).
    #[serde(default)]
    pub lr_critic: Option<f32>,
    /// Before the updates on the logs, fit the simulator's plant to the logged episodes
    /// ([`dclaw_sim::fit`]) and train this many env steps in it, warm-started from the run
    /// (`--plant-from-logs`, `--sim-steps`); 0: no simulated stage.
    #[serde(default)]
    pub sim_steps: u64,
    /// With the simulated stage, also fit each joint's calibration error to the logs in the
    /// fitted plant ([`dclaw_sim::fit::fit_offsets`]) and write the logs' calibration
    /// corrected by it (`--offsets-from-logs`).
    #[serde(default)]
    pub fit_offsets: bool,
    /// The simulated stage starts every episode's fingers at the reset pose, as the robot's
    /// runtime starts the logged episodes (`--reset-pose`); a run trained so keeps it either way.
    #[serde(default)]
    pub reset_pose: bool,
}

/// The offline measures on held-out log episodes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct OfflineMetrics {
    /// Critic accuracy: how often a row's own future scores highest in its batch.
    pub critic_accuracy: f64,
    /// Batch size the accuracy was measured at (chance is 1/rows).
    pub accuracy_rows: usize,
    /// Mean log π(a_logged | s, g_logged) per action component.
    pub log_likelihood: f64,
}

/// What `finetune` did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FinetuneReport {
    /// Settings.
    pub config: FinetuneConfig,
    /// Log files given.
    pub files: Vec<String>,
    /// Files that contributed episodes.
    pub files_used: usize,
    /// Episodes trained on and held out.
    pub episodes_train: usize,
    /// Held-out episodes.
    pub episodes_holdout: usize,
    /// Rows per batch from the logs and from simulation.
    pub rows_log: usize,
    /// Rows per batch from the simulated replay.
    pub rows_sim: usize,
    /// Before fine-tuning.
    pub before: OfflineMetrics,
    /// After.
    pub after: OfflineMetrics,
    /// Warnings met while reading.
    pub warnings: Vec<String>,
    /// Hex hashes of the models whose logs this run accepted: the source run's exports and
    /// their ancestors (the next round's fine-tuning adds this run's own export).
    #[serde(default)]
    pub lineage: Vec<String>,
    /// The plant fitted to the logs, with `--plant-from-logs`.
    #[serde(default)]
    pub plant_fit: Option<PlantFitReport>,
    /// The joints' calibration errors fitted to the logs, with `--offsets-from-logs`.
    #[serde(default)]
    pub offset_fit: Option<OffsetFitReport>,
}

/// The name of the corrected calibration `--offsets-from-logs` writes into the run.
pub const CORRECTED_CALIBRATION_FILE: &str = "calibration.toml";

/// What `--offsets-from-logs` fitted, and how well the offsets replay the logs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OffsetFitReport {
    /// Each joint's reading minus its true angle, rad, as the fit found it (qpos order).
    pub offsets: [f64; visa_runtime::contract::JOINTS],
    /// Whether the held-out logs replay at least as well with the offsets as without
    /// (`dclaw_sim::fit::generalises`); only then is the corrected calibration written.
    pub accepted: bool,
    /// Replay error of the training episodes without and with the offsets, rad (joint, valve),
    /// in the plant the stage trained in.
    pub train_before: [f64; 2],
    /// The same with the offsets.
    pub train_after: [f64; 2],
    /// The held-out episodes' replay error without the offsets; `None` when none was held out.
    pub holdout_before: Option<[f64; 2]>,
    /// The same with the offsets.
    pub holdout_after: Option<[f64; 2]>,
    /// Replays of the training set the search ran.
    pub replays: usize,
}

/// What `--plant-from-logs` fitted, and how well each plant replays the logs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlantFitReport {
    /// The plant the simulated stage trained in: the fit, unless the held-out logs refused it
    /// (then the run's own, and `rejected` holds the fit).
    pub plant: crate::run::Plant,
    /// The plant the fit started from (the run's own).
    pub start: crate::run::Plant,
    /// Replay error of the training episodes under the starting plant, rad (joint, valve).
    pub train_before: [f64; 2],
    /// The same under `plant`.
    pub train_after: [f64; 2],
    /// Replay error of the held-out episodes (never fitted on) under the starting plant;
    /// `None` when no episode was held out.
    pub holdout_before: Option<[f64; 2]>,
    /// The same under `plant`.
    pub holdout_after: Option<[f64; 2]>,
    /// The fit, when the held-out logs replayed worse under it than under the starting plant
    /// (`dclaw_sim::fit::generalises`), with its replay errors; the stage then trained in the
    /// starting plant.
    #[serde(default)]
    pub rejected: Option<RejectedFit>,
    /// Replays of the training set the search ran.
    pub replays: usize,
    /// Simulated env steps trained in the fitted plant.
    pub sim_steps: u64,
    /// Training commands the log shows held under half or over one and a half control
    /// periods (the loop ran late); the replays held each as long as the log says.
    #[serde(default)]
    pub late_ticks: usize,
}

impl OffsetFitReport {
    /// The fitted reading errors in mrad, signed, in qpos order: "-49 -71 ...".
    pub fn mrad(&self) -> String {
        let v: Vec<String> = self.offsets.iter().map(|o| format!("{:+.0}", 1000.0 * o)).collect();
        v.join(" ")
    }
}

/// A fit the held-out logs refused.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RejectedFit {
    /// The plant the search found.
    pub plant: crate::run::Plant,
    /// Its replay error on the training episodes, rad (joint, valve).
    pub train: [f64; 2],
    /// Its replay error on the held-out episodes.
    pub holdout: [f64; 2],
}

/// An episode's rows as the claw's fixed-width arrays (a log episode is the claw's).
fn claw_rows<'a, const N: usize>(rows: impl Iterator<Item = &'a [f32]>) -> Vec<[f32; N]> {
    rows.map(|r| r.try_into().expect("a claw row")).collect()
}

/// The fit's view of rebuilt log episodes (actions taken in all but the last state), each
/// action held as long as the log's clock says; an episode whose times run backwards (a
/// clock stepped under the logger) is held one period a tick, with a warning.
fn fit_episodes(data: &LoggedData, idx: &[usize], warnings: &mut Vec<String>) -> Vec<dclaw_sim::fit::LoggedEpisode> {
    idx.iter()
        .filter_map(|&i| {
            let e = &data.episodes[i];
            let untimed = dclaw_sim::fit::LoggedEpisode::from_states(&claw_rows(e.states()), &claw_rows(e.actions()))?;
            Some(untimed.clone().with_send_times(&data.times_s[i]).unwrap_or_else(|| {
                warnings.push(format!(
                    "logged episode piece {i}: its log times run backwards; the fit replays it one control period a tick"
                ));
                untimed
            }))
        })
        .collect()
}

fn rms_pair(e: &dclaw_sim::fit::ReplayError) -> [f64; 2] {
    [e.joint_rms, e.valve_rms]
}

/// Fits the plant to the training episodes of `data` (checked on the held-out ones) and
/// trains `ck`'s learner in it for `sim_steps`, warm-started (`Run::init_from`) into `out`;
/// returns the trained state.
fn simulated_stage(
    ck: Checkpoint,
    from: &Path,
    out: &Path,
    (data, train, holdout): (&LoggedData, &[usize], &[usize]),
    config: &FinetuneConfig,
    warnings: &mut Vec<String>,
    progress: &mut dyn FinetuneProgress,
) -> Result<(Checkpoint, PlantFitReport, Option<OffsetFitReport>)> {
    let start = ck.config.env()?.plant;
    let (train_fit, hold_fit) = (
        fit_episodes(data, train, warnings),
        fit_episodes(data, holdout, warnings),
    );
    let late = train_fit.iter().map(|e| e.irregular_ticks()).sum::<usize>();
    let ticks = train_fit.iter().map(|e| e.len()).sum::<usize>();
    progress.stage(&if late > 0 {
        format!(
            "fitting the plant to the logs ({late} of {ticks} commands held under half or over one and a half periods: the loop ran late there, and the replays hold them as long as the log says)"
        )
    } else {
        "fitting the plant to the logs".to_string()
    });
    let fit = dclaw_sim::fit::fit_plant(&train_fit, start, &mut |done, total| progress.fitting(done, total));
    // The held-out logs are the check that the fit is the claw's and not one episode's: a
    // fit that replays them worse than the starting plant is refused.
    let held = (!hold_fit.is_empty()).then(|| {
        (
            dclaw_sim::fit::replay_error(&hold_fit, &start),
            dclaw_sim::fit::replay_error(&hold_fit, &fit.plant),
        )
    });
    let accepted = held.as_ref().is_none_or(|(s, f)| dclaw_sim::fit::generalises(s, f));
    let report = PlantFitReport {
        plant: (if accepted { fit.plant } else { start }).into(),
        start: start.into(),
        train_before: rms_pair(&fit.before),
        train_after: rms_pair(if accepted { &fit.after } else { &fit.before }),
        holdout_before: held.as_ref().map(|(s, _)| rms_pair(s)),
        holdout_after: held.as_ref().map(|(s, f)| rms_pair(if accepted { f } else { s })),
        rejected: (!accepted).then(|| RejectedFit {
            plant: fit.plant.into(),
            train: rms_pair(&fit.after),
            holdout: held
                .as_ref()
                .map(|(_, f)| rms_pair(f))
                .expect("refused only on held-out logs"),
        }),
        replays: fit.replays,
        sim_steps: config.sim_steps,
        late_ticks: late,
    };
    let found = format!(
        "servo gain {:.3} N·m/rad, dead time {:.0} ms, valve damping {:.4} N·m·s/rad, valve friction {:.4} N·m",
        fit.plant.kp,
        1000.0 * fit.plant.delay,
        fit.plant.valve_damping,
        fit.plant.valve_friction
    );
    progress.stage(&if accepted {
        format!("fitted plant: {found}; training {} env steps in it", config.sim_steps)
    } else {
        format!(
            "fitted plant refused: {found} replays the held-out logs worse than the run's own plant; training {} env steps in the run's plant (more logged episodes may identify the claw)",
            config.sim_steps
        )
    });
    let offset_fit = config
        .fit_offsets
        .then(|| offset_stage(&train_fit, &hold_fit, &report.plant.centre(), progress));
    // A warm start as `train --init-from RUN --plant FILE` makes it: the run's task and
    // learner, the trainer's other defaults, the fitted plant and no gaps. No offsets: the
    // policy is deployed with the corrected calibration, whose readings are the true angles.
    let mut train_config = super::TrainConfig::new(ck.config.task()?, ck.config.learner.clone());
    train_config.env_steps = config.sim_steps;
    train_config.seed = config.seed;
    train_config.plant = Some(report.plant);
    train_config.reset_pose = config.reset_pose || ck.config.reset_pose;
    let mut run = super::Run::init_from(from, ck, train_config, out)?;
    run.train(progress.training())?;
    Ok((run.state, report, offset_fit))
}

/// Fits the joints' calibration errors to the training episodes in `plant` and checks them
/// on the held-out ones.
fn offset_stage(
    train: &[dclaw_sim::fit::LoggedEpisode],
    hold: &[dclaw_sim::fit::LoggedEpisode],
    plant: &dclaw_sim::PlantCentre,
    progress: &mut dyn FinetuneProgress,
) -> OffsetFitReport {
    progress.stage("fitting the joints' calibration errors to the logs");
    let fit = dclaw_sim::fit::fit_offsets(train, plant, &mut |done, total| progress.fitting(done, total));
    let held = (!hold.is_empty()).then(|| {
        (
            dclaw_sim::fit::replay_error(hold, plant),
            dclaw_sim::fit::replay_error_with_offsets(hold, plant, &fit.offsets),
        )
    });
    let accepted = held.as_ref().is_none_or(|(s, f)| dclaw_sim::fit::generalises(s, f));
    let report = OffsetFitReport {
        offsets: fit.offsets,
        accepted,
        train_before: rms_pair(&fit.before),
        train_after: rms_pair(&fit.after),
        holdout_before: held.as_ref().map(|(s, _)| rms_pair(s)),
        holdout_after: held.as_ref().map(|(_, f)| rms_pair(f)),
        replays: fit.replays,
    };
    progress.stage(&format!(
        "joint reading errors {} mrad (valve replay {:.3} -> {:.3} rad){}",
        report.mrad(),
        fit.before.valve_rms,
        fit.after.valve_rms,
        if accepted {
            ""
        } else {
            "; refused: the held-out logs replay worse with them, no calibration written"
        }
    ));
    report
}

/// The offline measures of `agent` on `episodes` (with their desired goals).
pub fn offline_metrics(
    agent: &Agent,
    episodes: &ReplayBuffer,
    goals: &[Vec<[f32; GOAL_DIM]>],
    data: &[Episode],
    seed: u64,
) -> OfflineMetrics {
    let mut m = OfflineMetrics::default();
    let rows = episodes.episodes().min(agent.config.sampling.batch);
    if rows >= 2 && agent.config.algo.is_contrastive() {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let draws = 20;
        let mut acc = 0.0;
        for _ in 0..draws {
            let r = episodes
                .sample(&mut rng, rows, agent.config.sampling.gamma, agent.config.sampling.aug)
                .expect("rows ≤ episodes");
            let l = agent
                .logits(&Batch::from_rows(&r, agent.config.dims))
                .expect("contrastive critic");
            let hits = (0..rows)
                .filter(|&i| {
                    let row = &l[i * rows..(i + 1) * rows];
                    row.iter().all(|&x| x <= row[i])
                })
                .count();
            acc += hits as f64 / rows as f64;
        }
        m.critic_accuracy = acc / draws as f64;
        m.accuracy_rows = rows;
    }
    let mut x = Vec::new();
    let mut acts = Vec::new();
    for (e, g) in data.iter().zip(goals) {
        for ((s, a), g) in e.states().zip(e.actions()).zip(g) {
            let at = x.len();
            x.resize(at + ACTOR_INPUT, 0.0);
            actor_input(s, g, &mut x[at..]);
            acts.push(a);
        }
    }
    if !acts.is_empty() {
        let mut tape = Tape::default();
        let out = agent.actor.forward(&x, acts.len(), &mut tape);
        let mut lp = 0.0;
        for (i, a) in acts.iter().enumerate() {
            let o = &out[i * 2 * JOINTS..(i + 1) * 2 * JOINTS];
            for k in 0..JOINTS {
                lp += losses::tanh_gaussian_log_prob(o[k], o[JOINTS + k], a[k]).0 as f64;
            }
        }
        m.log_likelihood = lp / (acts.len() * JOINTS) as f64;
    }
    m
}

/// Progress of the fine-tuning.
pub trait FinetuneProgress {
    /// After each update on the logs.
    fn update(&mut self, done: u64, total: u64, critic_loss: f32);
    /// A stage begins (fitting the plant, training in it).
    fn stage(&mut self, _what: &str) {}
    /// After each replay of the logs while fitting the plant (done, of total).
    fn fitting(&mut self, _done: usize, _total: usize) {}
    /// The progress of the simulated stage's training.
    fn training(&mut self) -> &mut dyn super::metrics::Progress;
}

impl FinetuneProgress for super::metrics::Quiet {
    fn update(&mut self, _: u64, _: u64, _: f32) {}
    fn training(&mut self) -> &mut dyn super::metrics::Progress {
        self
    }
}

/// Held-out episodes: a seeded shuffle, at least one held out when there are two or more.
/// Returns the indices into `data` of the training episodes and of the held-out ones.
fn split_holdout(data: &LoggedData, holdout: f64, rng: &mut ChaCha8Rng) -> (Vec<usize>, Vec<usize>) {
    let mut order: Vec<usize> = (0..data.episodes.len()).collect();
    order.shuffle(rng);
    let n_hold = if data.episodes.len() >= 2 {
        ((data.episodes.len() as f64 * holdout).round() as usize).clamp(1, data.episodes.len() - 1)
    } else {
        0
    };
    let (hold, train) = order.split_at(n_hold);
    (train.to_vec(), hold.to_vec())
}

/// Writes the fine-tuned checkpoint into `out`, with the run's history (`config.json`,
/// `metrics.csv`) from `from`, so curves and resumption keep working.
fn save_beside(ck: &Checkpoint, from: &Path, out: &Path) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("create {}", out.display()))?;
    for f in ["config.json", "metrics.csv"] {
        let src = from.join(f);
        if src.exists() && out != from {
            std::fs::copy(&src, out.join(f)).with_context(|| format!("copy {}", src.display()))?;
        }
    }
    ck.save(out)
}

/// Fine-tunes the run in `from` on `logs` and writes a new run into `out`.
pub fn finetune(
    logs: &[PathBuf],
    from: &Path,
    out: &Path,
    config: FinetuneConfig,
    progress: &mut dyn FinetuneProgress,
) -> Result<(Checkpoint, FinetuneReport)> {
    if !(0.0..1.0).contains(&config.sim_mix) {
        bail!("--sim-mix must be in [0, 1), got {}", config.sim_mix);
    }
    if !(config.bc >= 0.0 && config.bc.is_finite()) {
        bail!("--bc must be a non-negative number, got {}", config.bc);
    }
    if config.critic_warmup > config.updates {
        bail!(
            "--critic-warmup {} is more than the {} updates it is part of",
            config.critic_warmup,
            config.updates
        );
    }
    for (flag, lr) in [("--lr-actor", config.lr_actor), ("--lr-critic", config.lr_critic)] {
        if let Some(lr) = lr {
            if !(lr > 0.0 && lr.is_finite()) {
                bail!("{flag} must be a positive number, got {lr}");
            }
        }
    }
    if config.fit_offsets && config.sim_steps == 0 {
        bail!("--offsets-from-logs fits in the plant of the simulated stage: it needs --plant-from-logs");
    }
    if config.reset_pose && config.sim_steps == 0 {
        bail!("--reset-pose starts the episodes of the simulated stage: it needs --plant-from-logs");
    }
    if config.sim_steps > 0 && out == from {
        bail!("--plant-from-logs trains a new run: --out must not be --from");
    }
    if out.join("checkpoint.bin").exists() && out != from {
        bail!("{} already holds a run; choose another --out", out.display());
    }
    // The simulated stage starts from the networks alone; mixing in the run's simulated
    // replay needs the full checkpoint, and a run that kept only its learner is not silently
    // fine-tuned on the logs alone.
    let mut ck = Checkpoint::load_learner(from)?;
    if !Checkpoint::keeps_replay(from) && config.sim_steps == 0 && config.sim_mix > 0.0 {
        bail!(
            "{} keeps only its learner ({}, no replay buffer): --sim-mix {} mixes in the run's simulated replay; \
             pass --sim-mix 0 to fine-tune on the logs alone, or --plant-from-logs, which makes its own",
            from.display(),
            super::LEARNER_FILE,
            config.sim_mix
        );
    }
    let ancestors = lineage(&ck, from)?;
    let rules = LogRules {
        task: ck.config.task()?.kind(),
        rate_hz: 1.0 / visa_runtime::contract::CONTROL_PERIOD_S,
        models: (!config.any_model).then(|| ancestors.clone()),
        calibration: match &config.calibration {
            Some(p) => Some(calib::Calibration::load(p).with_context(|| format!("--calib {}", p.display()))?),
            None => None,
        },
    };
    let data = read_logs(logs, &rules);
    if data.episodes.is_empty() {
        bail!(
            "no usable episodes in {} log file(s):\n  {}",
            logs.len(),
            if data.warnings.is_empty() {
                "(the files hold no episodes)".to_string()
            } else {
                data.warnings.join("\n  ")
            }
        );
    }
    let algo = config.algo.unwrap_or(ck.config.learner.algo);
    if !matches!(algo, Algo::Visa | Algo::CrlCpc) {
        bail!("finetune continues visa or crl-cpc; `{algo}` is not offered");
    }
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let (train_idx, hold_idx) = split_holdout(&data, config.holdout, &mut rng);
    let pick = |idx: &[usize]| -> Vec<Episode> { idx.iter().map(|&i| data.episodes[i].clone()).collect() };
    let (train_eps, hold_eps) = (pick(&train_idx), pick(&hold_idx));
    let hold_goals: Vec<_> = hold_idx.iter().map(|&i| data.goals[i].clone()).collect();
    let mut warnings = data.warnings.clone();
    // The simulated stage: the learner trained in the plant the logs show, so the buffer the
    // updates below mix in (`--sim-mix`) is that plant's too.
    let (plant_fit, offset_fit) = if config.sim_steps > 0 {
        let (trained, report, offsets) = simulated_stage(
            ck,
            from,
            out,
            (&data, &train_idx, &hold_idx),
            &config,
            &mut warnings,
            progress,
        )?;
        ck = trained;
        (Some(report), offsets)
    } else {
        (None, None)
    };
    let mut agent = ck
        .agent
        .clone()
        .continue_as(algo, config.seed)
        .map_err(anyhow::Error::msg)?;
    let run_rates = (agent.config.optimiser.lr_actor, agent.config.optimiser.lr_critic);
    agent.config.objective.bc = config.bc;
    agent.set_learning_rates(config.lr_actor, config.lr_critic);
    let mut log_buffer = ReplayBuffer::new(usize::MAX);
    for e in &train_eps {
        log_buffer.push(e.clone());
    }
    let mut hold_buffer = ReplayBuffer::new(usize::MAX);
    for e in &hold_eps {
        hold_buffer.push(e.clone());
    }
    let batch = agent.config.sampling.batch;
    let want_sim = if ck.buffer.episodes() > 0 {
        (config.sim_mix * batch as f64).round() as usize
    } else {
        0
    };
    let rows_sim = want_sim.min(ck.buffer.episodes());
    let rows_log = (batch - rows_sim).min(log_buffer.episodes());
    if rows_log + rows_sim < 2 {
        bail!(
            "{} training episode(s) from the logs and {} simulated rows make a batch of {}: a contrastive batch needs at least 2",
            log_buffer.episodes(),
            rows_sim,
            rows_log + rows_sim
        );
    }
    let before = offline_metrics(&agent, &hold_buffer, &hold_goals, &hold_eps, config.seed);
    let (gamma, aug) = (agent.config.sampling.gamma, agent.config.sampling.aug);
    for u in 0..config.updates {
        let alt = agent.config.needs_alt_augmented();
        let mut rows: Vec<Row> = log_buffer.sample(&mut rng, rows_log, gamma, aug)?;
        if alt {
            log_buffer.redraw_augmented(&mut rows, &mut rng, gamma, aug);
        }
        if rows_sim > 0 {
            let mut sim = ck.buffer.sample(&mut rng, rows_sim, gamma, aug)?;
            if alt {
                ck.buffer.redraw_augmented(&mut sim, &mut rng, gamma, aug);
            }
            rows.extend(sim);
        }
        // Shuffle so the actor's "other rows' goals" mix log and simulated rows.
        rows.shuffle(&mut rng);
        let batch = Batch::from_rows(&rows, agent.config.dims);
        let stats = if u < config.critic_warmup {
            agent.update_critics(&batch)
        } else {
            agent.update(&batch)
        }
        .with_context(|| format!("fine-tuning update {u}"))?;
        progress.update(u + 1, config.updates, stats.critic_loss);
    }
    let after = offline_metrics(&agent, &hold_buffer, &hold_goals, &hold_eps, config.seed);
    // The BC term and the learning rates are fine-tuning's: a run resumed in simulation from
    // here trains with the run's own.
    agent.config.objective.bc = 0.0;
    agent.set_learning_rates(Some(run_rates.0), Some(run_rates.1));
    ck.config.learner = agent.config.clone();
    ck.agent = agent;
    if plant_fit.is_some() {
        // The simulated stage's run is the history: its own config.json and metrics.csv.
        ck.save(out)?;
    } else {
        save_beside(&ck, from, out)?;
    }
    let report = FinetuneReport {
        config,
        files: logs.iter().map(|p| p.display().to_string()).collect(),
        files_used: data.files_used,
        episodes_train: train_eps.len(),
        episodes_holdout: hold_eps.len(),
        rows_log,
        rows_sim,
        before,
        after,
        warnings,
        lineage: ancestors,
        plant_fit,
        offset_fit,
    };
    if let Some(fit) = offset_fit.filter(|f| f.accepted) {
        // Every log read carries its calibration (`misfit` skips one that does not).
        let c = data
            .calibration
            .as_ref()
            .context("the logs carry no calibration to correct")?;
        let path = out.join(CORRECTED_CALIBRATION_FILE);
        c.corrected(&fit.offsets)
            .save(&path)
            .with_context(|| format!("write {}", path.display()))?;
    }
    std::fs::write(out.join("finetune.json"), serde_json::to_string_pretty(&report)?)
        .with_context(|| format!("write {}", out.join("finetune.json").display()))?;
    Ok((ck, report))
}

#[cfg(test)]
mod tests {
    use super::*;
    use visa_runtime::controller::log::{EpisodeEvent, Logger, TickRecord};

    /// The metadata `visa-runtime` writes, for a Turn run at 10 Hz of model `hash`.
    fn metadata(hash: &str, calibration: &calib::Calibration) -> std::collections::BTreeMap<String, String> {
        std::collections::BTreeMap::from([
            ("observation_layout".to_string(), OBSERVATION_LAYOUT.to_string()),
            ("calibration".to_string(), calibration.to_toml()),
            ("task".to_string(), "turn".to_string()),
            ("rate_hz".to_string(), "10".to_string()),
            ("model_hash".to_string(), hash.to_string()),
        ])
    }

    /// A runtime-format log of one ten-step episode whose step 4 failed (a gap event, no tick).
    fn log_with_a_gap(path: &Path) {
        write_log(path, metadata("aa", &calib::Calibration::dclaw_default()), Some(4));
    }

    fn write_log(path: &Path, meta: std::collections::BTreeMap<String, String>, gap_at: Option<u32>) {
        let (logger, mut tx) = Logger::start(path, meta).unwrap();
        tx.episode(
            0,
            EpisodeEvent::Start {
                episode: 0,
                goal: 1.0,
                valve: 0.0,
            },
        );
        for step in 0..10u32 {
            if Some(step) == gap_at {
                tx.episode(10 * step as u64, EpisodeEvent::Gap { episode: 0, step });
                continue;
            }
            let mut state = [0.0f32; 20];
            state[9] = 1.0;
            state[0] = step as f32;
            tx.tick(&TickRecord {
                time_ns: 10 * step as u64,
                step,
                state,
                action: [0.1; 9],
                goal: 1.0,
                ..TickRecord::default()
            });
        }
        tx.episode(
            200,
            EpisodeEvent::End {
                episode: 0,
                angle_error: 1.0,
                success: false,
            },
        );
        drop(tx);
        logger.finish().unwrap();
    }

    #[test]
    fn logs_that_do_not_fit_the_run_are_skipped_naming_file_and_reason() {
        let dir = std::env::temp_dir().join(format!("visa-finetune-rules-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let nominal = calib::Calibration::dclaw_default();
        let mut moved = nominal.clone();
        moved.joints[4].offset += 0.05;
        let with = |k: &str, v: &str| {
            let mut m = metadata("aa", &nominal);
            m.insert(k.to_string(), v.to_string());
            m
        };
        let cases: Vec<(&str, std::collections::BTreeMap<String, String>, &str)> = vec![
            ("good", metadata("aa", &nominal), ""),
            (
                "other-model",
                metadata("bb", &nominal),
                "not this run's nor an ancestor's",
            ),
            (
                "screw",
                with("task", "screw"),
                "it is a screw log; the run learns a turn task",
            ),
            ("fast", with("rate_hz", "100"), "logged at 100 Hz"),
            ("other-calib", metadata("aa", &moved), "differs at servo(s) [21]"),
            (
                "old",
                {
                    let mut m = metadata("aa", &nominal);
                    m.remove("task");
                    m
                },
                "no task in its metadata",
            ),
        ];
        let mut paths = Vec::new();
        for (name, meta, _) in &cases {
            let p = dir.join(format!("{name}.mcap"));
            write_log(&p, meta.clone(), None);
            paths.push(p);
        }
        // A file cut short: the reader keeps what it can and says so; one cut inside its
        // header is skipped.
        let bytes = std::fs::read(&paths[0]).unwrap();
        let header_only = dir.join("cut.mcap");
        std::fs::write(&header_only, &bytes[..12]).unwrap();
        paths.push(header_only);
        let rules = LogRules {
            models: Some(vec!["aa".to_string()]),
            ..LogRules::lenient(visa_runtime::contract::TaskKind::Turn)
        };
        let data = read_logs(&paths, &rules);
        assert_eq!(data.files_used, 1, "{:#?}", data.warnings);
        assert_eq!(data.episodes.len(), 1);
        for (name, _, why) in cases.iter().skip(1) {
            assert!(
                data.warnings
                    .iter()
                    .any(|w| w.contains(&format!("{name}.mcap: skipped")) && w.contains(why)),
                "{name}: {:#?}",
                data.warnings
            );
        }
        assert!(
            data.warnings.iter().any(|w| w.contains("cut.mcap: skipped")),
            "{:#?}",
            data.warnings
        );
        // --any-model takes the other model's log; --calib with the moved calibration takes
        // only the file recorded with it.
        let any = LogRules::lenient(visa_runtime::contract::TaskKind::Turn);
        assert_eq!(read_logs(&paths[..2], &any).files_used, 2);
        let strict = LogRules {
            calibration: Some(moved),
            ..LogRules::lenient(visa_runtime::contract::TaskKind::Turn)
        };
        let d = read_logs(&paths, &strict);
        assert_eq!(d.files_used, 1, "{:#?}", d.warnings);
        assert!(d
            .warnings
            .iter()
            .any(|w| w.contains("good.mcap: skipped") && w.contains("--calib")));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_gap_in_a_log_splits_its_episode_and_no_transition_spans_it() {
        let path = std::env::temp_dir().join(format!("visa-finetune-gap-{}.mcap", std::process::id()));
        log_with_a_gap(&path);
        let data = read_logs(
            std::slice::from_ref(&path),
            &LogRules::lenient(visa_runtime::contract::TaskKind::Turn),
        );
        let _ = std::fs::remove_file(&path);
        assert_eq!(data.files_used, 1, "{:?}", data.warnings);
        // Steps 0–3 and 5–9: two episodes of 4 and 5 states, 3 and 4 transitions.
        let lens: Vec<(usize, usize)> = data
            .episodes
            .iter()
            .map(|e| (e.states().len(), e.actions().len()))
            .collect();
        assert_eq!(lens, vec![(4, 3), (5, 4)]);
        assert_eq!(data.episodes[1].state(0)[0], 5.0, "the second piece starts at step 5");
        // Each piece's log times, one per state, from its own first tick (10 ns a step here).
        let want: Vec<f64> = (0..5).map(|k| k as f64 * 10e-9).collect();
        assert_eq!(data.times_s.len(), 2);
        assert_eq!(data.times_s[0].len(), 4);
        assert!(
            data.times_s[1].iter().zip(&want).all(|(a, b)| (a - b).abs() < 1e-15),
            "{:?}",
            data.times_s
        );
        assert!(
            data.warnings.iter().any(|w| w.contains("gaps at step(s) [4]")),
            "{:?}",
            data.warnings
        );
    }

    /// Settings that cannot work are refused before any file is read.
    #[test]
    fn impossible_settings_are_refused_naming_the_flag() {
        let base = FinetuneConfig {
            algo: None,
            bc: 0.0,
            updates: 10,
            sim_mix: 0.5,
            holdout: 0.2,
            seed: 0,
            any_model: false,
            calibration: None,
            critic_warmup: 0,
            lr_actor: None,
            lr_critic: None,
            sim_steps: 0,
            fit_offsets: false,
            reset_pose: false,
        };
        let missing = Path::new("/nonexistent/run");
        let cases = [
            (
                FinetuneConfig {
                    critic_warmup: 11,
                    ..base.clone()
                },
                "--critic-warmup 11 is more than the 10 updates",
            ),
            (
                FinetuneConfig {
                    lr_actor: Some(0.0),
                    ..base.clone()
                },
                "--lr-actor must be a positive number",
            ),
            (
                FinetuneConfig {
                    lr_critic: Some(f32::NAN),
                    ..base.clone()
                },
                "--lr-critic must be a positive number",
            ),
            (
                FinetuneConfig {
                    sim_mix: 1.0,
                    ..base.clone()
                },
                "--sim-mix must be in [0, 1)",
            ),
            (
                FinetuneConfig {
                    sim_steps: 640,
                    ..base.clone()
                },
                "--out must not be --from",
            ),
            (
                FinetuneConfig {
                    fit_offsets: true,
                    ..base.clone()
                },
                "--offsets-from-logs fits in the plant of the simulated stage",
            ),
            (
                FinetuneConfig {
                    reset_pose: true,
                    ..base.clone()
                },
                "--reset-pose starts the episodes of the simulated stage",
            ),
        ];
        for (config, want) in cases {
            let err = finetune(&[], missing, missing, config, &mut crate::run::metrics::Quiet)
                .unwrap_err()
                .to_string();
            assert!(err.contains(want), "{err}");
        }
    }
}
