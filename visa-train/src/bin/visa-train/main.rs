//! `visa-train`: train and check D'Claw policies offline.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use dclaw_sim::{EnvConfig, Task};
use visa_runtime::model::DType;
use visa_train::env::{AnyTask, Sim};
use visa_train::learners::{Algo, LearnerConfig, SafeObjective};
use visa_train::nn::gemm::Precision;
use visa_train::replay::Augmentation;
use visa_train::run::{self, TrainConfig};

use learner_args::LearnerArgs;

mod act;
mod bench_sim;
mod bench_update;
mod curves;
mod eval;
mod experiment;
mod export;
mod finetune;
mod learner_args;
mod plot_csv;
mod render;
mod robot_learn;
mod sim_check;
mod slim;
mod train;

#[derive(Parser, Debug)]
#[command(
    name = "visa-train",
    version,
    about = "Offline ViSA / CRL training for the ROBEL D'Claw, and the simulator's checks",
    long_about = "Offline ViSA / CRL training for the ROBEL D'Claw, and the simulator's checks.\n\n\
                  Tasks: dclaw-turn-fixed, dclaw-turn-random, dclaw-turn-uniform, dclaw-screw-fixed, dclaw-screw-random;\n\
                  fetch-push, fetch-push-hard, fetch-pick-place, fetch-pick-place-hard.\n\
                  Learners: visa, crl-cpc, crl-nce, c-learning, gcbc."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Train a goal-conditioned policy in simulation.
    ///
    /// With no arguments: ViSA on dclaw-turn-uniform for 1.2M env steps into
    /// runs/dclaw-turn-uniform-visa-s0 (about 16 minutes on two cores with AMX bf16 products;
    /// f32 machines take longer), with three hidden layers of 256 in every network, its
    /// critic trained on the claw's three symmetric poses of every transition and fed three
    /// angle octaves (--hidden 256,256, --no-symmetry and --angle-octaves 0 give the
    /// paper's learner).
    /// Writes DIR/config.json, DIR/metrics.csv (one row per evaluation), DIR/curve.png and
    /// DIR/checkpoint.bin (networks, optimisers, RNG and replay buffer; `--resume DIR`
    /// continues it exactly), DIR/learner.bin (the same without the replay buffer, a few MB:
    /// enough for eval, export and `--init-from`) and DIR/policy.visa, the exported actor.
    Train(Box<train::Args>),
    /// Evaluate a run's deterministic policy: success rate and final angle error.
    Eval(eval::Args),
    /// Continue a run offline on the robot's own rollouts (visa-runtime MCAP logs).
    ///
    /// Reads the logs (files cut short by a crash included), checks them against the run's
    /// observation layout and joint order, skips corrupt files and episodes with a warning,
    /// runs offline ViSA or CRL updates mixed with the run's simulated replay, and writes a new
    /// run: checkpoint, policy.visa and finetune.json with a before/after offline metric on
    /// held-out log episodes (critic accuracy and the actor's log-likelihood of logged actions).
    Finetune(finetune::Args),
    /// Learn on the claw: rounds of deploy (through visa-runtime) → log → fine-tune → export.
    ///
    /// Round 0 evaluates the starting policy (--from, or a fresh one for --task); each round
    /// then collects --episodes with exploration and fine-tunes on every log so far, and the
    /// next round evaluates the new policy on the same goals. Writes DIR/rounds.csv and
    /// DIR/curve.png (success per round on the robot, the simulated success dashed). Every
    /// step's output appears only when complete, so rerunning the command resumes; a runtime
    /// that fails stops the run (the runtime turns torque off itself) and says what happened.
    RobotLearn(Box<robot_learn::Args>),
    /// Reproduce one of the paper's figures: trains the runs it needs (resuming unfinished
    /// ones), then writes CSV data, PNG plots (mean over seeds, ±1 std band) and summary.md.
    ///
    /// Names: robot-tasks (Fig. 4), gamma-sweep (Fig. 5), augmentation (Fig. 6), sign (the
    /// five --safe readings on Screw), embedding (Fig. 7c), mi-estimation (the estimator study of
    /// algorithm.md: every objective on three Gaussians with analytic D, J and U).
    Experiment(experiment::Args),
    /// Overlay learning curves of runs: success against env steps, runs that differ only in
    /// seed merged into a mean with a ±1 std band.
    Curves(curves::Args),
    /// Plot a column of a CSV file against another, one line per value of a label column
    /// (with --band: mean and ±1 std band over rows sharing x), e.g. the sim-to-real rounds.
    PlotCsv(plot_csv::Args),
    /// Write learner.bin for runs that lack it (written before it existed), and with
    /// --drop-checkpoint delete their 100 MB checkpoint.bin: eval, export, --init-from and
    /// `finetune --plant-from-logs` read learner.bin; only a bit-for-bit resume needs the replay.
    Slim(slim::Args),
    /// Write a run's actor as the runtime's compact postcard model.
    ///
    /// Reports the action error of f16 and int8 weights against f32 on the run's replayed states.
    Export(export::Args),
    /// Replay MuJoCo's recorded open-loop episodes in our simulator and compare.
    ///
    /// Prints the per-step joint-position and valve-angle RMS errors against MuJoCo, the worst
    /// episode and the set's error without it, each episode's final valve error (`--json`), and
    /// per action kind the valve statistics: mean |displacement| per episode, median, fraction
    /// above 0.5 rad and mean total travel. New trace sets come from MuJoCo itself:
    /// `python3 scripts/mujoco_traces.py generate --seed S --episodes 200 --out FILE`.
    ///
    /// With `--task fetch-…` it replays gymnasium-robotics' Fetch episodes (fetch-sim's five
    /// shipped sets unless `--traces` names one) in the Fetch plant and prints, per set and
    /// action source, the grip and block RMS, the median episode's block RMS and how many
    /// grasp-and-lift verdicts equal MuJoCo's. More sets: `scripts/fetch_traces.py`.
    SimCheck(sim_check::Args),
    /// Environment steps per second, on one core and on all cores (claw or Fetch tasks).
    BenchSim(bench_sim::Args),
    /// Time the full learner update (critic, actor, entropy, optimisers) at the standard shapes.
    ///
    /// Shapes: obs 20, goal 2, action 9, MLPs 256×256, repr 64. The last line is the figure:
    /// updates per second, or with --json a JSON object with the key `updates_per_s`.
    BenchUpdate(bench_update::Args),
    /// Serve a run's deterministic policy on stdin/stdout, one request a line, for a peer in
    /// another language (e.g. `scripts/fetch_policy_mujoco.py`, which acts with a Fetch policy
    /// in gymnasium-robotics' MuJoCo scene).
    ///
    /// Each request line: the state's numbers, then the goal's, separated by white space (for
    /// Fetch gymnasium's 25-d `observation` and 3-d `desired_goal`; for the claw the trainer's
    /// 20-d state and 2-d goal). Each reply line: the mean action tanh(μ) in [−1, 1], before any
    /// action transform. A malformed request ends the session with an error naming its line.
    Act(act::Args),
    /// Draw an episode: top view of fingertips, spokes and goal, and the valve angle over time.
    ///
    /// `.png` gives a still with the angle plot; `.gif` an animation of the top view.
    /// Colours: fingertips red, blue, orange; goal green; valve angle blue; marked spoke dark grey.
    /// A Fetch task (`--task fetch-…`, with `--actions push|pick|random|zero`) is drawn from
    /// above (the block blue, the grip grey, the goal's 5 cm zone green, the Hard variants'
    /// corridor and band pale yellow) with the heights over the episode beside.
    Render(render::Args),
}

fn parse_precision(s: &str) -> Result<Precision, String> {
    match s {
        "auto" => Ok(visa_train::nn::gemm::Precision::fastest_here()),
        other => other
            .parse()
            .map_err(|_: String| format!("unknown precision `{other}` (expected auto, f32 or bf16)")),
    }
}

fn parse_gaps(s: &str) -> Result<dclaw_sim::Gaps, String> {
    dclaw_sim::Gaps::parse(s).map_err(|e| e.to_string())
}

fn parse_aug(s: &str) -> Result<Augmentation, String> {
    Augmentation::from_name(s).ok_or_else(|| {
        format!(
            "unknown --aug `{s}`: expected one of {}",
            Augmentation::NAMES.join(", ")
        )
    })
}

/// The progress bar: env steps, updates/s, last evaluation and losses; one line per evaluation.
struct Bar {
    bar: indicatif::ProgressBar,
    last_eval: String,
    /// Whether the run is a Fetch run: its errors are metres, and the claw's unit-circle test
    /// means nothing there.
    fetch: bool,
}

/// The env steps of `--plant-from-logs`'s simulated stage (`finetune`, `robot-learn`): none
/// without the flag, `train --init-from`'s warm-start budget unless --sim-steps says.
fn fitted_stage_steps(plant_from_logs: bool, sim_steps: Option<u64>) -> Result<u64> {
    match (plant_from_logs, sim_steps) {
        (false, _) => Ok(0),
        (true, None) => Ok(train::INIT_FROM_ENV_STEPS),
        (true, Some(0)) => bail!("--sim-steps 0 leaves nothing for the fitted plant to do: give a positive number"),
        (true, Some(n)) => Ok(n),
    }
}

/// An evaluation's success as people read it, right-aligned in `width` columns: the claw's
/// with its unit-circle reading beside it (docs/dclaw.md), Fetch's alone, since its errors
/// are metres and the unit-circle test means nothing there.
fn success_text(e: &run::Evaluation, fetch: bool, width: usize) -> String {
    let success = 100.0 * e.success;
    if fetch {
        format!("{success:>width$.1}%")
    } else {
        let unit_circle = 100.0 * e.success_unit_circle;
        format!("{success:>width$.1}% (unit circle {unit_circle:>width$.1}%)")
    }
}

/// The unit of an evaluation's final error: the valve's radians, or metres from the block to
/// Fetch's goal.
fn error_unit(fetch: bool) -> &'static str {
    if fetch {
        "m"
    } else {
        "rad"
    }
}

/// A progress bar counting `unit`s, with elapsed time and an estimate of the time left.
fn progress_bar(total: u64, unit: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template(&format!(
            "{{elapsed_precise}} [{{wide_bar}}] {{pos}}/{{len}} {unit} ({{eta}} left) {{msg}}"
        ))
        .expect("template")
        .progress_chars("=> "),
    );
    bar
}

impl Bar {
    fn new(total: u64, done: u64) -> Bar {
        let bar = progress_bar(total, "env steps");
        bar.set_position(done);
        Bar {
            bar,
            last_eval: "eval –".into(),
            fetch: false,
        }
    }
}

impl run::Progress for Bar {
    fn iteration(&mut self, env_steps: u64, _: u64, ups: f64, s: &visa_train::learners::UpdateStats) {
        self.bar.set_position(env_steps);
        self.bar.set_message(format!(
            "| {ups:.0} upd/s | {} | critic {:.3} actor {:.3} α {:.3}",
            self.last_eval, s.critic_loss, s.actor_loss, s.alpha
        ));
    }

    fn evaluation(&mut self, row: &run::MetricsRow) {
        self.last_eval = format!("eval {:.0}%", 100.0 * row.eval.success);
        let success = success_text(&row.eval, self.fetch, 5);
        let error = format!("final error {:.3} {}", row.eval.final_error, error_unit(self.fetch));
        self.bar.println(format!(
            "env steps {:>8}  updates {:>8}  {:>6.0} s  success {success}  {error}  critic acc {:.2}",
            row.env_steps, row.updates, row.wall_s, row.stats.accuracy
        ));
    }
}

/// The experiment's bar: one run's env steps placed after the runs before it, so the ETA
/// covers the whole experiment.
struct ExperimentBar {
    inner: Bar,
    offset: std::rc::Rc<std::cell::Cell<u64>>,
    /// Whether the run in progress is a Fetch run.
    fetch: std::rc::Rc<std::cell::Cell<bool>>,
}

impl run::Progress for ExperimentBar {
    fn iteration(&mut self, env_steps: u64, total: u64, ups: f64, s: &visa_train::learners::UpdateStats) {
        self.inner.iteration(self.offset.get() + env_steps, total, ups, s);
    }

    fn evaluation(&mut self, row: &run::MetricsRow) {
        self.inner.fetch = self.fetch.get();
        self.inner.evaluation(row);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Train(args) => train::run(&args),
        Command::Eval(args) => eval::run(args),
        Command::Finetune(args) => finetune::run(args),
        Command::RobotLearn(args) => robot_learn::run(*args),
        Command::Experiment(args) => experiment::run(args),
        Command::PlotCsv(args) => plot_csv::run(args),
        Command::Curves(args) => curves::run(args),
        Command::Export(args) => export::run(args),
        Command::Slim(args) => slim::run(args),
        Command::SimCheck(args) => sim_check::run(args),
        Command::BenchSim(args) => bench_sim::run(args),
        Command::BenchUpdate(args) => bench_update::run(args),
        Command::Render(args) => render::run(args),
        Command::Act(args) => act::run(args),
    }
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("visa-train: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// One row per evaluated episode: for the claw angles in radians, errors wrapped to [0, π];
/// for Fetch the block's start, the goal and the block's end, m.
fn write_episodes_csv(path: &Path, outcomes: &[run::EpisodeOutcome]) -> Result<()> {
    use visa_train::run::claw_angle;
    let fetch = outcomes.first().is_some_and(|o| o.goal_start.len() == 3);
    let mut out = String::from(if fetch {
        "seed,block_start_x,block_start_y,block_start_z,goal_x,goal_y,goal_z,start_error_m,final_error_m,success,block_final_x,block_final_y,block_final_z,distance_bin\n"
    } else {
        "seed,start_rad,goal_start_rad,goal_final_rad,start_error_rad,final_error_rad,success,success_unit_circle,diverged,final_rad,distance_bin\n"
    });
    let xyz = |v: &[f32]| format!("{:.4},{:.4},{:.4}", v[0], v[1], v[2]);
    for o in outcomes {
        if fetch {
            out.push_str(&format!(
                "{},{},{},{:.4},{:.4},{},{},{}\n",
                o.seed,
                xyz(&o.achieved_start),
                xyz(&o.goal_final),
                o.goal_distance,
                o.final_error,
                o.success as u8,
                xyz(&o.achieved_final),
                o.distance_bin.name()
            ));
        } else {
            out.push_str(&format!(
                "{},{:.5},{:.5},{:.5},{:.5},{:.5},{},{},{},{:.5},{}\n",
                o.seed,
                claw_angle(&o.achieved_start),
                claw_angle(&o.goal_start),
                claw_angle(&o.goal_final),
                o.goal_distance,
                o.final_error,
                o.success as u8,
                o.success_unit_circle as u8,
                o.diverged as u8,
                claw_angle(&o.achieved_final),
                o.distance_bin.name()
            ));
        }
    }
    std::fs::write(path, out).with_context(|| format!("write {}", path.display()))
}
