//! `visa-train robot-learn`: learning on the robot, as in the paper's real-world experiment.
//! Each round deploys the current policy through `visa-runtime` (a subprocess: the robot
//! binary never links the trainer), evaluates it deterministically on the same goals every
//! round, collects episodes with exploration noise, fine-tunes offline on every log so far
//! ([`super::finetune`]) and exports the next round's model.
//!
//! The state of a run is its directory and nothing else: every step writes its output under
//! a temporary name and renames it when complete, so an interrupted run resumes at the first
//! step whose output is missing, and [`RoundRecord`]s are read back from the files. This
//! module holds the plan and the bookkeeping; the binary runs the steps.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use super::eval::Evaluation;

/// The settings of a robot-learning run, stored in `DIR/robot-learn.json`; a resumed run must
/// give the same (only `rounds` may grow).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotLearnConfig {
    /// The run round 0 starts from (`--from`), or `None` for a policy learnt from scratch.
    pub from: Option<PathBuf>,
    /// The task, for a run from scratch (otherwise the `--from` run's).
    pub task: String,
    /// Fine-tuning rounds; there is one more evaluation than rounds.
    pub rounds: u32,
    /// Episodes collected with exploration per round.
    pub episodes: u32,
    /// Deterministic evaluation episodes per round, on the same goals every round.
    pub eval_episodes: u32,
    /// Exploration: the policy's σ times this while collecting.
    pub explore: f64,
    /// The calibration the runtime uses (`--calib`; `None`: ROBEL's).
    pub calib: Option<PathBuf>,
    /// Fine-tuning updates per round.
    pub updates: u64,
    /// Share of each fine-tuning batch from the simulated replay.
    pub sim_mix: f64,
    /// Behaviour-cloning weight while fine-tuning.
    pub bc: f32,
    /// Of each round's updates, how many first train only the critics.
    #[serde(default)]
    pub critic_warmup: u64,
    /// Env steps each round trains in the plant fitted to the logs so far before its updates
    /// (`--plant-from-logs`; 0: none).
    #[serde(default)]
    pub sim_steps: u64,
    /// Seed of exploration and fine-tuning (the goals of round r's collection: seed + r).
    pub seed: u64,
    /// Seed of the evaluation goals (the same each round: a paired comparison).
    pub goal_seed: u64,
    /// Simulated evaluation episodes per round (the dashed line).
    pub sim_episodes: usize,
}

impl RobotLearnConfig {
    /// Checks settings before anything touches the robot.
    pub fn validate(&self) -> Result<()> {
        if self.rounds == 0 && self.eval_episodes == 0 {
            bail!("nothing to do: --rounds 0 and --eval-episodes 0");
        }
        if self.rounds > 0 && self.episodes + self.eval_episodes < 2 {
            bail!("a round must log at least 2 episodes (--episodes plus --eval-episodes) to fine-tune on");
        }
        if !(self.explore >= 0.0 && self.explore.is_finite()) {
            bail!("--explore must be a non-negative number, got {}", self.explore);
        }
        if !(0.0..1.0).contains(&self.sim_mix) {
            bail!("--sim-mix must be in [0, 1), got {}", self.sim_mix);
        }
        if self.critic_warmup > self.updates {
            bail!(
                "--critic-warmup {} is more than the {} updates of a round",
                self.critic_warmup,
                self.updates
            );
        }
        if self.sim_episodes == 0 {
            bail!("--sim-episodes must be at least 1");
        }
        Ok(())
    }

    /// Whether `self` may continue a run started with `stored`: everything equal but the
    /// number of rounds, which may grow. `Err` names what differs.
    pub fn continues(&self, stored: &RobotLearnConfig) -> Result<()> {
        let mut a = serde_json::to_value(self)?;
        let mut b = serde_json::to_value(stored)?;
        a["rounds"] = 0.into();
        b["rounds"] = 0.into();
        let (a, b) = (
            a.as_object().cloned().unwrap_or_default(),
            b.as_object().cloned().unwrap_or_default(),
        );
        let differ: Vec<String> = a
            .iter()
            .filter(|(k, v)| b.get(*k) != Some(v))
            .map(|(k, v)| format!("{k} (run: {}, given: {v})", b.get(k).cloned().unwrap_or_default()))
            .collect();
        if !differ.is_empty() {
            bail!(
                "this directory holds a robot-learning run with other settings: {}; resume with the same settings or choose another --out",
                differ.join(", ")
            );
        }
        if self.rounds < stored.rounds {
            bail!(
                "the run was started with --rounds {}; a resumed run may add rounds, not remove them",
                stored.rounds
            );
        }
        Ok(())
    }
}

/// One step of a robot-learning run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    /// Write round 0's model from the starting run (export, or a fresh policy from scratch).
    Start,
    /// Simulated evaluation of round r's policy.
    Simulate(u32),
    /// Deterministic episodes of round r's policy on the robot.
    Evaluate(u32),
    /// Exploration episodes of round r's policy on the robot.
    Collect(u32),
    /// Fine-tune round r's run on every log so far into round r + 1.
    Finetune(u32),
}

/// The files of a run directory.
#[derive(Debug, Clone)]
pub struct Layout {
    /// The run directory.
    pub dir: PathBuf,
}

impl Layout {
    /// Round r's directory (round 0 holds its model, logs and evaluation; its run is `--from`).
    pub fn round(&self, r: u32) -> PathBuf {
        self.dir.join(format!("round{r}"))
    }
    /// Round r's model.
    pub fn model(&self, r: u32) -> PathBuf {
        self.round(r).join("policy.visa")
    }
    /// Round r's evaluation logs.
    pub fn eval_logs(&self, r: u32) -> PathBuf {
        self.round(r).join("eval")
    }
    /// Round r's collection logs.
    pub fn collect_logs(&self, r: u32) -> PathBuf {
        self.round(r).join("collect")
    }
    /// Round r's simulated evaluation.
    pub fn sim(&self, r: u32) -> PathBuf {
        self.round(r).join("sim.json")
    }
    /// The settings.
    pub fn config(&self) -> PathBuf {
        self.dir.join("robot-learn.json")
    }
    /// Whether round r (r ≥ 1) has finished fine-tuning: its checkpoint and model exist.
    fn tuned(&self, r: u32) -> bool {
        self.round(r).join("checkpoint.bin").exists() && self.model(r).exists()
    }
    /// The run whose checkpoint round r's policy comes from.
    pub fn run_of(&self, r: u32, config: &RobotLearnConfig) -> PathBuf {
        match (&config.from, r) {
            (Some(from), 0) => from.clone(),
            _ => self.round(r),
        }
    }
    /// Every log of rounds 0..=r, evaluation and collection, in order.
    pub fn logs_through(&self, r: u32) -> Result<Vec<PathBuf>> {
        let mut out = Vec::new();
        for k in 0..=r {
            for d in [self.eval_logs(k), self.collect_logs(k)] {
                if d.exists() {
                    out.extend(mcap_files(&d)?);
                }
            }
        }
        Ok(out)
    }

    /// The next step whose output is missing, or `None` when the run is complete.
    pub fn next_step(&self, config: &RobotLearnConfig) -> Option<Step> {
        if !self.model(0).exists() || (config.from.is_none() && !self.round(0).join("checkpoint.bin").exists()) {
            return Some(Step::Start);
        }
        for r in 0..=config.rounds {
            if r > 0 && !self.tuned(r) {
                return Some(Step::Finetune(r - 1));
            }
            if !self.sim(r).exists() {
                return Some(Step::Simulate(r));
            }
            if config.eval_episodes > 0 && !self.eval_logs(r).exists() {
                return Some(Step::Evaluate(r));
            }
            if r < config.rounds && config.episodes > 0 && !self.collect_logs(r).exists() {
                return Some(Step::Collect(r));
            }
        }
        None
    }
}

/// What a round measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RoundRecord {
    /// Round number (0: the starting policy).
    pub round: u32,
    /// Deterministic episodes on the robot.
    pub robot_episodes: usize,
    /// Their success rate.
    pub robot_success: f64,
    /// Their mean final |angle error|, rad.
    pub robot_final_error: f64,
    /// The same policy in simulation.
    pub sim: Evaluation,
    /// Logged episodes available to fine-tune on after this round (all rounds so far).
    pub logged_episodes: usize,
}

/// Success and final error of the complete episodes in the logs under `dir`.
pub fn robot_outcome(dir: &Path) -> Result<(usize, f64, f64)> {
    let mut n = 0usize;
    let (mut ok, mut err) = (0usize, 0.0f64);
    for f in mcap_files(dir)? {
        let bytes = std::fs::read(&f).with_context(|| format!("read {}", f.display()))?;
        let log = visa_runtime::controller::log::read(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", f.display()))?;
        for e in log.episodes.iter().filter(|e| e.complete) {
            let (Some(g), Some(a)) = (e.desired_goals.last(), e.achieved_goals.last()) else {
                continue;
            };
            let angle = |v: &[f32; 2]| f64::from(v[1]).atan2(f64::from(v[0]));
            n += 1;
            ok += usize::from(e.success == Some(true));
            err += visa_runtime::contract::wrap_angle(angle(g) - angle(a)).abs();
        }
    }
    let d = n.max(1) as f64;
    Ok((n, ok as f64 / d, err / d))
}

/// Complete episodes in `files`.
pub fn logged_episodes(files: &[PathBuf]) -> usize {
    files
        .iter()
        .filter_map(|f| std::fs::read(f).ok())
        .filter_map(|b| visa_runtime::controller::log::read(&b).ok())
        .map(|l| l.episodes.iter().filter(|e| e.complete).count())
        .sum()
}

/// The `.mcap` files in `dir`, sorted.
fn mcap_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("read {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    files.sort();
    Ok(files)
}

impl Layout {
    /// The records of every round measured so far, read back from the files.
    pub fn records(&self, config: &RobotLearnConfig) -> Result<Vec<RoundRecord>> {
        let mut out = Vec::new();
        for r in 0..=config.rounds {
            if !self.sim(r).exists() {
                break;
            }
            let sim: Evaluation = serde_json::from_str(
                &std::fs::read_to_string(self.sim(r)).with_context(|| format!("read {}", self.sim(r).display()))?,
            )
            .with_context(|| format!("{} does not parse", self.sim(r).display()))?;
            let (robot_episodes, robot_success, robot_final_error) = if self.eval_logs(r).exists() {
                robot_outcome(&self.eval_logs(r))?
            } else {
                (0, f64::NAN, f64::NAN)
            };
            out.push(RoundRecord {
                round: r,
                robot_episodes,
                robot_success,
                robot_final_error,
                sim,
                logged_episodes: logged_episodes(&self.logs_through(r)?),
            });
        }
        Ok(out)
    }
}

/// `rounds.csv`: one row per round.
pub fn records_csv(records: &[RoundRecord]) -> String {
    let mut s = String::from("round,robot_episodes,robot_success,robot_final_error,sim_episodes,sim_success,sim_final_error,logged_episodes\n");
    for r in records {
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{}\n",
            r.round,
            r.robot_episodes,
            r.robot_success,
            r.robot_final_error,
            r.sim.episodes,
            r.sim.success,
            r.sim.final_error,
            r.logged_episodes
        ));
    }
    s
}

/// The learning curve: success per round on the robot, the simulated success dashed.
pub fn curve(records: &[RoundRecord], title: &str) -> crate::report::plot::Plot {
    use crate::report::plot::{Plot, Series};
    let x: Vec<f64> = records.iter().map(|r| f64::from(r.round)).collect();
    Plot {
        title: title.to_string(),
        x_label: "round".into(),
        y_label: "success".into(),
        y_range: Some((0.0, 1.0)),
        series: vec![
            Series {
                label: "robot".into(),
                x: x.clone(),
                y: records.iter().map(|r| r.robot_success).collect(),
                band: vec![],
                dashed: false,
            },
            Series {
                label: "simulation".into(),
                x,
                y: records.iter().map(|r| r.sim.success).collect(),
                band: vec![],
                dashed: true,
            },
        ],
    }
}

/// What a `visa-runtime` exit code means for the run (the runtime's `--help` lists them).
pub fn runtime_exit_meaning(code: Option<i32>) -> String {
    match code {
        Some(0) => "done".into(),
        Some(1) => "bad arguments or files; torque was never on".into(),
        Some(2) => "start-up failed; torque off".into(),
        Some(3) => "bus failure; torque off".into(),
        Some(4) => "a hardware error or alert; torque off".into(),
        Some(5) => "over-temperature, under-voltage or unreadable health; torque off".into(),
        Some(6) => "the policy produced a bad action; torque off".into(),
        Some(7) => "DANGER: torque could NOT be confirmed off: cut the claw's power".into(),
        Some(8) => "internal error in the runtime; torque off".into(),
        Some(c) => format!("exit code {c}"),
        None => "killed by a signal; the runtime's own handler turns torque off on SIGINT/SIGTERM".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> RobotLearnConfig {
        RobotLearnConfig {
            from: Some(PathBuf::from("runs/sim")),
            task: "dclaw-turn-uniform".into(),
            rounds: 2,
            episodes: 3,
            eval_episodes: 2,
            explore: 0.3,
            calib: None,
            updates: 10,
            sim_mix: 0.5,
            bc: 0.0,
            critic_warmup: 0,
            sim_steps: 0,
            seed: 0,
            goal_seed: 1000,
            sim_episodes: 4,
        }
    }

    #[test]
    fn the_plan_resumes_at_the_first_missing_output() {
        let dir = std::env::temp_dir().join(format!("visa-robot-learn-plan-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let l = Layout { dir: dir.clone() };
        let c = config();
        let touch = |p: PathBuf| {
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, b"x").unwrap();
        };
        let mkdir = |p: PathBuf| std::fs::create_dir_all(p).unwrap();
        let mut seen = Vec::new();
        while let Some(step) = l.next_step(&c) {
            seen.push(step);
            match step {
                Step::Start => touch(l.model(0)),
                Step::Simulate(r) => touch(l.sim(r)),
                Step::Evaluate(r) => mkdir(l.eval_logs(r)),
                Step::Collect(r) => mkdir(l.collect_logs(r)),
                Step::Finetune(r) => {
                    touch(l.round(r + 1).join("checkpoint.bin"));
                    touch(l.model(r + 1));
                }
            }
            assert!(seen.len() < 50, "the plan does not end: {seen:?}");
        }
        use Step::*;
        assert_eq!(
            seen,
            [
                Start,
                Simulate(0),
                Evaluate(0),
                Collect(0),
                Finetune(0),
                Simulate(1),
                Evaluate(1),
                Collect(1),
                Finetune(1),
                Simulate(2),
                Evaluate(2)
            ]
        );
        // An interruption inside round 1's collection: that step again, nothing before it.
        std::fs::remove_dir_all(l.collect_logs(1)).unwrap();
        std::fs::remove_dir_all(l.round(2)).unwrap();
        assert_eq!(l.next_step(&c), Some(Collect(1)));
        // More rounds on a finished run continue it.
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_resumed_run_must_keep_its_settings_but_may_add_rounds() {
        let stored = config();
        let more = RobotLearnConfig { rounds: 5, ..config() };
        assert!(more.continues(&stored).is_ok());
        let fewer = RobotLearnConfig { rounds: 1, ..config() };
        assert!(fewer.continues(&stored).unwrap_err().to_string().contains("--rounds 2"));
        let other = RobotLearnConfig {
            explore: 0.5,
            episodes: 9,
            ..config()
        };
        let e = other.continues(&stored).unwrap_err().to_string();
        assert!(e.contains("explore") && e.contains("episodes"), "{e}");
        assert!(config().validate().is_ok());
        assert!(RobotLearnConfig {
            explore: -1.0,
            ..config()
        }
        .validate()
        .is_err());
        assert!(RobotLearnConfig {
            episodes: 1,
            eval_episodes: 0,
            ..config()
        }
        .validate()
        .is_err());
    }

    #[test]
    fn runtime_exit_codes_say_whether_torque_is_off() {
        assert!(runtime_exit_meaning(Some(3)).contains("torque off"));
        assert!(runtime_exit_meaning(Some(7)).contains("cut the claw's power"));
        assert!(runtime_exit_meaning(None).contains("signal"));
    }
}
