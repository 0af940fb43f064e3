//! `visa-train finetune`: continue a run offline on the robot's own rollouts (visa-runtime MCAP logs).

use super::*;

/// The arguments of `visa-train finetune`.
#[derive(clap::Args, Debug)]
pub(crate) struct Args {
    /// Runtime logs. A log of another task, control rate or calibration, or recorded by a
    /// model outside the run's lineage (its own exports and those of the runs it was
    /// fine-tuned from), is skipped with a warning naming the file and the reason.
    #[arg(required = true)]
    pub(crate) logs: Vec<PathBuf>,
    /// The run to continue.
    #[arg(long)]
    pub(crate) from: PathBuf,
    /// Where to write the fine-tuned run.
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Learner to continue as: visa or crl-cpc (default: the run's own).
    #[arg(long)]
    pub(crate) algo: Option<Algo>,
    /// Weight of a behaviour-cloning term on the logged actions.
    #[arg(long, default_value_t = 0.0)]
    pub(crate) bc: f32,
    /// Gradient updates on the logs (default 2000; 0 with --plant-from-logs, where updates
    /// after the simulated stage lowered success on the HIL claws: results/sim-to-real/fitted).
    #[arg(long)]
    pub(crate) updates: Option<u64>,
    /// Fraction of each batch from the run's simulated replay.
    #[arg(long, default_value_t = 0.5)]
    pub(crate) sim_mix: f64,
    /// Fraction of log episodes held out for the before/after metric.
    #[arg(long, default_value_t = 0.2)]
    pub(crate) holdout: f64,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Also train on logs recorded by models outside the run's lineage.
    #[arg(long)]
    pub(crate) any_model: bool,
    /// The calibration file every log must have been recorded with (default: the logs
    /// must agree with each other).
    #[arg(long)]
    pub(crate) calib: Option<PathBuf>,
    /// Of the --updates, how many first train only the critics (actor and temperature held), so
    /// the actor follows a critic that has already seen the robot's dynamics.
    #[arg(long, default_value_t = 0)]
    pub(crate) critic_warmup: u64,
    /// The actor's learning rate while fine-tuning (default: the run's, 3e-4 unless it was
    /// trained with another); the fine-tuned run keeps the run's own.
    #[arg(long)]
    pub(crate) lr_actor: Option<f32>,
    /// The critics' learning rate while fine-tuning (default: the run's).
    #[arg(long)]
    pub(crate) lr_critic: Option<f32>,
    /// First fit the simulator's plant (servo gain and dead time, valve damping and friction) to the
    /// training logs, by replaying their actions open loop, and train --sim-steps in that
    /// plant, warm-started from the run, every episode starting at the reset pose as the
    /// logged ones did (--task-start: as the task draws them); then any --updates on the logs
    /// (none unless given: on the HIL claws they lowered what the simulated stage had gained),
    /// mixing in the fitted plant's replay. A fit that replays the held-out logs worse than
    /// the run's own plant is refused (the stage then trains in the run's plant).
    /// finetune.json records the fit and how well each plant replays the held-out logs.
    #[arg(long)]
    pub(crate) plant_from_logs: bool,
    /// Env steps of the simulated stage of --plant-from-logs (200,000: about 15 minutes on
    /// one core).
    #[arg(long, requires = "plant_from_logs")]
    pub(crate) sim_steps: Option<u64>,
    /// With --plant-from-logs, also fit each joint's calibration error (how far its reading
    /// is off its true angle, within ±0.1 rad) to the logs, in the fitted plant: a servo
    /// answers its own commands the same wherever its zero is, but where the fingertips meet
    /// the valve shows it. Writes OUT/calibration.toml, the logs' calibration corrected by it
    /// (deploy with `visa-runtime --calib OUT/calibration.toml`), when the held-out logs
    /// replay at least as well with it; finetune.json records the errors and the replays.
    /// About 470 replays of the logs (8 minutes for 80 episodes on one core)
    #[arg(long, requires = "plant_from_logs")]
    pub(crate) offsets_from_logs: bool,
    /// The default with --plant-from-logs, kept so that older commands still run: the
    /// simulated stage's episodes start with the fingers at the reset pose, where
    /// `visa-runtime` starts every logged episode.
    #[arg(long, requires = "plant_from_logs")]
    pub(crate) reset_pose: bool,
    /// With --plant-from-logs, start the simulated stage's fingers where the task draws them
    /// instead of at the reset pose: the default until 2026-12-25, kept to reproduce the lever
    /// `fitted` of results/sim-to-real/sources, which gained less than the reset pose on the
    /// off-nominal HIL claws in most units measured and on the nominal claw in all of them
    /// (its summary.md has the figures). A run trained with `train --reset-pose` keeps its own
    /// start either way.
    #[arg(long, requires = "plant_from_logs", conflicts_with = "reset_pose")]
    pub(crate) task_start: bool,
}

pub(crate) fn run(args: Args) -> Result<()> {
    let Args {
        logs,
        from,
        out,
        algo,
        bc,
        updates,
        sim_mix,
        holdout,
        seed,
        any_model,
        calib,
        critic_warmup,
        lr_actor,
        lr_critic,
        plant_from_logs,
        sim_steps,
        offsets_from_logs,
        reset_pose: _,
        task_start,
    } = args;
    let sim_steps = fitted_stage_steps(plant_from_logs, sim_steps)?;
    let updates = updates.unwrap_or(if plant_from_logs { 0 } else { 2000 });
    let config = visa_train::run::finetune::FinetuneConfig {
        algo,
        bc,
        updates,
        sim_mix,
        holdout,
        seed,
        any_model,
        calibration: calib,
        critic_warmup,
        lr_actor,
        lr_critic,
        sim_steps,
        fit_offsets: offsets_from_logs,
        reset_pose: plant_from_logs && !task_start,
    };
    struct P {
        fit: Option<indicatif::ProgressBar>,
        updates: Option<indicatif::ProgressBar>,
        total: u64,
        sim: Bar,
    }
    impl visa_train::run::finetune::FinetuneProgress for P {
        fn update(&mut self, done: u64, _: u64, critic_loss: f32) {
            let bar = self.updates.get_or_insert_with(|| progress_bar(self.total, "updates"));
            bar.set_position(done);
            if done.is_multiple_of(50) {
                bar.set_message(format!("critic {critic_loss:.3}"));
            }
        }
        fn stage(&mut self, what: &str) {
            if let Some(bar) = self.fit.take() {
                bar.finish_and_clear();
            }
            eprintln!("{what}");
        }
        fn fitting(&mut self, done: usize, total: usize) {
            let bar = self
                .fit
                .get_or_insert_with(|| progress_bar(total as u64, "replays of the logs"));
            // The total is an upper bound until the fit has chosen the dead time.
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        }
        fn training(&mut self) -> &mut dyn run::Progress {
            &mut self.sim
        }
    }
    let mut p = P {
        fit: None,
        updates: None,
        total: updates,
        sim: Bar::new(sim_steps, 0),
    };
    let result = visa_train::run::finetune::finetune(&logs, &from, &out, config, &mut p);
    p.sim.bar.finish_and_clear();
    if let Some(bar) = &p.updates {
        bar.finish_and_clear();
    }
    let (ck, report) = result?;
    for w in &report.warnings {
        eprintln!("warning: {w}");
    }
    let task = ck.config.task()?;
    let model = visa_train::run::export::model_bytes(&ck.agent, task, DType::F32)?;
    std::fs::write(out.join("policy.visa"), model).context("write policy.visa")?;
    if report.config.updates == 0 {
        println!(
            "no updates on the logs (--updates 0): {} episodes from {} of {} files read ({} held out)",
            report.episodes_train + report.episodes_holdout,
            report.files_used,
            report.files.len(),
            report.episodes_holdout
        );
    } else {
        println!(
            "fine-tuned on {} episodes from {} of {} files ({} held out); batches of {} logged + {} simulated rows",
            report.episodes_train,
            report.files_used,
            report.files.len(),
            report.episodes_holdout,
            report.rows_log,
            report.rows_sim
        );
    }
    if report.episodes_holdout > 0 {
        let (b, a) = (report.before, report.after);
        let accuracy = if a.accuracy_rows >= 2 {
            format!(
                "critic accuracy {:.3} -> {:.3} (batch {}, chance {:.3}); ",
                b.critic_accuracy,
                a.critic_accuracy,
                a.accuracy_rows,
                1.0 / a.accuracy_rows as f64
            )
        } else {
            "critic accuracy n/a (fewer than 2 held-out episodes); ".to_string()
        };
        println!(
            "held-out logs: {accuracy}log-likelihood of logged actions {:.3} -> {:.3}",
            b.log_likelihood, a.log_likelihood
        );
    }
    let pair = |a: [f64; 2], b: [f64; 2]| format!("{:.4} / {:.4} -> {:.4} / {:.4} rad", a[0], a[1], b[0], b[1]);
    if let Some(f) = &report.plant_fit {
        let found = f.rejected.map_or(f.plant, |r| r.plant);
        println!(
            "fitted plant: servo gain {:.3} N·m/rad, dead time {:.0} ms, valve damping {:.4} N·m·s/rad, valve friction {:.4} N·m (from {:.3}, {:.0}, {:.4}, {:.4})",
            found.kp,
            1000.0 * found.delay,
            found.valve_damping,
            found.valve_friction,
            f.start.kp,
            1000.0 * f.start.delay,
            f.start.valve_damping,
            f.start.valve_friction
        );
        match (&f.rejected, f.holdout_before) {
            (Some(r), Some(before)) => println!(
                "replay error, joint / valve RMS: training logs {}, held-out logs {}; refused (worse on the held-out logs): the stage trained in the run's own plant",
                pair(f.train_before, r.train),
                pair(before, r.holdout)
            ),
            _ => println!(
                "replay error, joint / valve RMS: training logs {}, held-out logs {}",
                pair(f.train_before, f.train_after),
                match (f.holdout_before, f.holdout_after) {
                    (Some(a), Some(b)) => pair(a, b),
                    _ => "n/a (no episode held out, so the fit was not checked)".to_string(),
                }
            ),
        }
        if f.late_ticks > 0 {
            println!(
                "{} training command(s) held under half or over one and a half control periods (the loop ran late); replayed as long as the log says",
                f.late_ticks
            );
        }
    }
    if let Some(f) = &report.offset_fit {
        println!(
            "joint reading errors (reading - true, mrad, qpos order): {}; replay error, joint / valve RMS: training logs {}, held-out logs {}",
            f.mrad(),
            pair(f.train_before, f.train_after),
            match (f.holdout_before, f.holdout_after) {
                (Some(a), Some(b)) => pair(a, b),
                _ => "n/a (no episode held out, so the errors were not checked)".to_string(),
            }
        );
        if f.accepted {
            let calibration = out.join(visa_train::run::finetune::CORRECTED_CALIBRATION_FILE);
            println!(
                "wrote {}: deploy with `visa-runtime --calib {}`",
                calibration.display(),
                calibration.display()
            );
        } else {
            println!("no calibration written: the held-out logs replay worse with the fitted errors than without");
        }
    }
    println!(
        "wrote {}, {} and {}",
        out.join("checkpoint.bin").display(),
        out.join("policy.visa").display(),
        out.join("finetune.json").display()
    );
    Ok(())
}
