//! `visa-train experiment <NAME>`: the paper's figures, each one command that trains the runs it
//! needs (resuming any that a previous invocation left unfinished), then writes CSV data, PNG
//! plots (mean over seeds with a ±1 std band) and a markdown summary with final success
//! mean ± std.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use dclaw_sim::Task;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::env::AnyTask;
use crate::learners::{Algo, LearnerConfig, SafeObjective};
use crate::replay::{strong_unbias, truncated_geometric, Augmentation};
use crate::report::mean_std;
use crate::report::mi::{run as mi_run, MiRow, MiSetup, Objective, Positives};
use crate::report::plot::{mean_band, save_grid, Plot, Series};
use crate::run::{metrics_column, read_metrics, Checkpoint, Progress, Run, TrainConfig, LEARNER_FILE};
use fetch_sim::FetchTask;

/// The experiments, by command-line name.
pub const NAMES: [&str; 6] = [
    "robot-tasks",
    "gamma-sweep",
    "augmentation",
    "sign",
    "embedding",
    "mi-estimation",
];

/// How big the runs are.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scale {
    /// Environment steps per run.
    pub env_steps: u64,
    /// Seeds per configuration.
    pub seeds: u64,
    /// Toy networks and batches (CI smoke runs).
    pub tiny: bool,
}

/// One training run of an experiment.
#[derive(Debug, Clone)]
pub struct Planned {
    /// Legend label.
    pub label: String,
    /// Directory under the experiment's output.
    pub dir: PathBuf,
    /// Its settings.
    pub config: TrainConfig,
}

fn learner(algo: Algo, tiny: bool) -> LearnerConfig {
    let mut l = LearnerConfig::new(algo);
    if tiny {
        l.sampling.batch = 8;
        l.networks.hidden = vec![16, 16];
        l.networks.repr = 8;
    }
    l
}

fn config(task: AnyTask, mut l: LearnerConfig, seed: u64, scale: Scale) -> TrainConfig {
    l.dims = task.dims();
    let mut c = TrainConfig::new(task, l);
    c.seed = seed;
    // The update-to-data ratio the committed results/ were made with.
    c.utd = 0.5;
    c.env_steps = scale.env_steps;
    c.eval_every = (scale.env_steps / 10).max(task.episode_len() as u64 * 4);
    if scale.tiny {
        c.envs = 4;
        c.warmup = 320;
        c.eval_episodes = 2;
        c.utd = 0.25;
    } else {
        c.warmup = c.warmup.min(scale.env_steps / 4);
    }
    c
}

/// The runs of experiment `name` (empty for the ones that train nothing).
pub fn plan(name: &str, out: &Path, scale: Scale) -> Result<Vec<Planned>> {
    let mut runs = Vec::new();
    let mut add = |task: AnyTask, label: &str, l: LearnerConfig| {
        for seed in 0..scale.seeds {
            let dir = out
                .join("runs")
                .join(task.name())
                .join(label.replace([' ', '='], "_"))
                .join(format!("s{seed}"));
            runs.push(Planned {
                label: label.to_string(),
                dir,
                config: config(task, l.clone(), seed, scale),
            });
        }
    };
    let t = scale.tiny;
    match name {
        "robot-tasks" => {
            // Fig. 4's six tasks: the claw's two and the four Fetch tasks (fetch-sim).
            let claw = [Task::TurnUniform, Task::ScrewRandom].map(AnyTask::Claw);
            for task in claw.into_iter().chain(FetchTask::ALL.map(AnyTask::Fetch)) {
                for (label, algo) in [
                    ("ViSA", Algo::Visa),
                    ("CRL (NCE)", Algo::CrlNce),
                    ("CRL (CPC)", Algo::CrlCpc),
                    ("C-Learning", Algo::CLearning),
                    ("GCBC", Algo::Gcbc),
                ] {
                    add(task, label, learner(algo, t));
                }
            }
        }
        "gamma-sweep" => {
            // Fig. 5's claim is that CRL is sensitive to γ and ViSA is not: both are swept.
            for (name, algo) in [("CRL", Algo::CrlCpc), ("ViSA", Algo::Visa)] {
                for g in [0.99, 0.999, 0.9999] {
                    add(AnyTask::Claw(Task::ScrewRandom), &format!("{name} g={g}"), {
                        let mut l = learner(algo, t);
                        l.sampling.gamma = g;
                        l
                    });
                }
            }
        }
        "augmentation" => {
            for aug in Augmentation::ALL {
                add(AnyTask::Claw(Task::ScrewRandom), &format!("ViSA {}", aug.name()), {
                    let mut l = learner(Algo::Visa, t);
                    l.sampling.aug = aug;
                    l
                });
            }
            add(AnyTask::Claw(Task::ScrewRandom), "CRL (CPC)", learner(Algo::CrlCpc, t));
        }
        "sign" => {
            for safe in SafeObjective::ALL {
                add(AnyTask::Claw(Task::ScrewRandom), &format!("ViSA {safe}"), {
                    let mut l = learner(Algo::Visa, t);
                    l.objective.safe = safe;
                    l
                });
            }
        }
        "embedding" => add(AnyTask::Claw(Task::TurnUniform), "ViSA", learner(Algo::Visa, t)),
        "mi-estimation" => {}
        other => bail!("unknown experiment `{other}`: expected one of {}", NAMES.join(", ")),
    }
    Ok(runs)
}

/// Trains (or resumes) every planned run; `progress` sees the combined env steps. A finished
/// run whose checkpoint was deleted (its `learner.bin` kept) stands as it is; only a directory
/// with neither file, which holds nothing a run could continue from, is cleared.
pub fn train_all(runs: &[Planned], progress: &mut dyn Progress, mut on_start: impl FnMut(&Planned)) -> Result<()> {
    for r in runs {
        let same = |config: &crate::run::TrainConfig| -> Result<()> {
            if config.learner != r.config.learner || config.task != r.config.task {
                bail!(
                    "{} holds a run with other settings; remove it or use another --out",
                    r.dir.display()
                );
            }
            Ok(())
        };
        let mut run = if Checkpoint::keeps_replay(&r.dir) {
            let mut run = Run::resume(&r.dir)?;
            same(&run.state.config)?;
            run.state.config.env_steps = r.config.env_steps;
            run
        } else if r.dir.join(LEARNER_FILE).exists() {
            let kept = Checkpoint::load_learner(&r.dir)?;
            same(&kept.config)?;
            if kept.env_steps >= r.config.env_steps {
                continue;
            }
            bail!(
                "{} holds a run stopped at {} of {} env steps without its checkpoint ({LEARNER_FILE} only), \
                 so it cannot continue; remove it to train it again",
                r.dir.display(),
                kept.env_steps,
                r.config.env_steps
            );
        } else {
            if r.dir.exists() {
                std::fs::remove_dir_all(&r.dir).with_context(|| format!("clear {}", r.dir.display()))?;
            }
            Run::create(r.config.clone(), &r.dir)?
        };
        if run.state.env_steps >= r.config.env_steps {
            continue;
        }
        on_start(r);
        run.train(progress)?;
    }
    Ok(())
}

/// Final success (last evaluation) of each run of `label`.
fn finals(runs: &[&Planned]) -> Result<Vec<f64>> {
    let col = metrics_column("success").expect("column");
    runs.iter()
        .map(|r| {
            let m = read_metrics(&r.dir)?;
            m.last()
                .map(|row| row[col])
                .with_context(|| format!("{} has no evaluation yet", r.dir.display()))
        })
        .collect()
}

/// Success curves per task (CSV, PNG) and the summary table for the trained runs.
pub fn report_runs(name: &str, runs: &[Planned], out: &Path, summary: &mut String) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    let mut tasks: Vec<String> = runs.iter().map(|r| r.config.task.clone()).collect();
    tasks.dedup();
    let col = metrics_column("success").expect("column");
    let mut panels = Vec::new();
    let mut csv = String::from("task,label,seed,env_steps,success\n");
    for task in &tasks {
        let of_task: Vec<&Planned> = runs.iter().filter(|r| &r.config.task == task).collect();
        let mut labels: Vec<String> = of_task.iter().map(|r| r.label.clone()).collect();
        labels.dedup();
        let _ = writeln!(
            summary,
            "\n### {task}\n\n| method | final success (mean ± std over seeds) | seeds | env steps |\n|---|---|---|---|"
        );
        let mut series = Vec::new();
        for label in &labels {
            let group: Vec<&Planned> = of_task.iter().copied().filter(|r| &r.label == label).collect();
            let mut curves = Vec::new();
            for r in &group {
                let m = read_metrics(&r.dir)?;
                for row in &m {
                    let _ = writeln!(csv, "{task},{label},{},{},{}", r.config.seed, row[0], row[col]);
                }
                curves.push(m.iter().map(|row| (row[0], 100.0 * row[col])).collect::<Vec<_>>());
            }
            let f = finals(&group)?;
            let (m, s) = mean_std(&f);
            let _ = writeln!(
                summary,
                "| {label} | {:.1} % ± {:.1} | {} | {} |",
                100.0 * m,
                100.0 * s,
                group.len(),
                group[0].config.env_steps
            );
            let (x, y, band) = mean_band(&curves);
            series.push(Series {
                label: label.clone(),
                x,
                y,
                band,
                dashed: false,
            });
        }
        panels.push(Plot {
            title: format!("{name}: {task}"),
            x_label: "environment steps".into(),
            y_label: "success % (final step, ROBEL)".into(),
            y_range: Some((0.0, 100.0)),
            series,
        });
    }
    let csv_path = out.join(format!("{name}.csv"));
    std::fs::write(&csv_path, csv).with_context(|| format!("write {}", csv_path.display()))?;
    written.push(csv_path);
    let png = out.join(format!("{name}.png"));
    save_grid(&panels, panels.len().min(2), &png, 720, 440)?;
    written.push(png);
    Ok(written)
}

/// Histogram (probabilities) of draws in 1..=max.
fn histogram(draws: impl Iterator<Item = usize>, max: usize) -> Vec<f64> {
    let mut h = vec![0.0; max + 1];
    let mut n = 0.0;
    for d in draws {
        h[d.min(max)] += 1.0;
        n += 1.0;
    }
    h.iter().map(|c| c / n).collect()
}

/// The visited-state distributions of the γ sweep: P(k) of the truncated geometric future
/// offset for each γ over one Screw episode (80 steps), from the anchor t = 0.
pub fn gamma_distributions(out: &Path) -> Result<PathBuf> {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let max = Task::ScrewRandom.episode_len();
    let series = [0.99, 0.999, 0.9999]
        .iter()
        .map(|&g| {
            let h = histogram((0..200_000).map(|_| truncated_geometric(&mut rng, g, max)), max);
            Series {
                label: format!("g={g}"),
                x: (1..=max).map(|k| k as f64).collect(),
                y: h[1..].to_vec(),
                band: vec![],
                dashed: false,
            }
        })
        .collect();
    let p = Plot {
        title: "visited-state offsets".into(),
        x_label: "offset k = v - t (Screw, 80 steps, t = 0)".into(),
        y_label: "probability".into(),
        y_range: None,
        series,
    };
    let path = out.join("gamma-sweep-distributions.png");
    p.save(&path, 720, 440)?;
    Ok(path)
}

/// Panel (a) of the augmentation figure: each augmented-state distribution's P(k) from the
/// positive at v = 0 of an 80-step episode; and panel (c)'s coverage N/T of positives and
/// augmented states drawn from a buffer of full episodes (N: steps from the anchor, T: steps
/// left after it). Returns the plot and a markdown table of the coverage quartiles.
pub fn augmentation_distributions(out: &Path) -> Result<(PathBuf, String)> {
    use crate::env::Dims;
    use crate::replay::{Episode, ReplayBuffer};
    use visa_runtime::contract::{GOAL_DIM, JOINTS, STATE_DIM};
    let len = Task::ScrewRandom.episode_len();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let g = 0.99;
    let offsets = |aug: Augmentation, rng: &mut ChaCha8Rng| -> Vec<f64> {
        let draws = (0..100_000).map(|_| match aug {
            Augmentation::Strong | Augmentation::OnlyAugment => strong_unbias(rng, g, len),
            Augmentation::Weak => truncated_geometric(rng, g, len),
            Augmentation::Middle => truncated_geometric(rng, 0.995, len),
            Augmentation::RandomTime | Augmentation::RandomGoal => {
                use rand::Rng;
                rng.random_range(0..=len)
            }
        });
        histogram(draws, len)
    };
    let augs = [
        Augmentation::Strong,
        Augmentation::Weak,
        Augmentation::Middle,
        Augmentation::RandomTime,
    ];
    let series = augs
        .iter()
        .map(|&a| {
            let h = offsets(a, &mut rng);
            Series {
                label: a.name().to_string(),
                x: (0..=len).map(|k| k as f64).collect(),
                y: h,
                band: vec![],
                dashed: false,
            }
        })
        .collect();
    let dist = Plot {
        title: "(a) augmented-state offsets".into(),
        x_label: "k = a - v (80 steps, v = 0; random-time: index a)".into(),
        y_label: "probability".into(),
        y_range: None,
        series,
    };
    // Coverage on a buffer of synthetic full-length episodes (indices only matter).
    let mut buf = ReplayBuffer::new(usize::MAX);
    for i in 0..300 {
        buf.push(
            Episode::from_rows(
                Dims::CLAW,
                &vec![[i as f32; STATE_DIM]; len + 1],
                &vec![[0.0f32; GOAL_DIM]; len + 1],
                &vec![[0.0f32; JOINTS]; len],
            )
            .expect("well-formed"),
        );
    }
    let mut table =
        String::from("| distribution | visited N/T (median, IQR) | augmented N/T (median, IQR) |\n|---|---|---|\n");
    let mut cov_series = Vec::new();
    for (k, aug) in [
        Augmentation::Strong,
        Augmentation::Weak,
        Augmentation::Middle,
        Augmentation::RandomTime,
        Augmentation::RandomGoal,
    ]
    .into_iter()
    .enumerate()
    {
        let mut v = Vec::new();
        let mut a = Vec::new();
        for _ in 0..40 {
            for r in buf.sample(&mut rng, 256, g, aug)? {
                let (_, t, vi, ai) = r.indices;
                let rest = (len - t) as f64;
                v.push((vi - t) as f64 / rest);
                if aug != Augmentation::RandomGoal {
                    a.push((ai as f64 - t as f64) / rest);
                }
            }
        }
        let q = |x: &mut Vec<f64>| -> (f64, f64, f64) {
            if x.is_empty() {
                return (f64::NAN, f64::NAN, f64::NAN);
            }
            x.sort_by(|p, q| p.total_cmp(q));
            let at = |f: f64| x[((x.len() - 1) as f64 * f) as usize];
            (at(0.25), at(0.5), at(0.75))
        };
        let (v1, v2, v3) = q(&mut v);
        let (a1, a2, a3) = q(&mut a);
        let _ = writeln!(
            table,
            "| {} | {v2:.2} ({v1:.2}–{v3:.2}) | {} |",
            aug.name(),
            if a.is_empty() {
                "another episode".to_string()
            } else {
                format!("{a2:.2} ({a1:.2}–{a3:.2})")
            }
        );
        if !a.is_empty() {
            cov_series.push(Series {
                label: aug.name().to_string(),
                x: vec![k as f64 + 0.8, k as f64 + 1.2],
                y: vec![v2, a2],
                band: vec![(v1, v3), (a1, a3)],
                dashed: false,
            });
        }
    }
    let cov = Plot {
        title: "(c) coverage N/T: visited (left) vs augmented (right)".into(),
        x_label: "distribution".into(),
        y_label: "N/T, median and IQR".into(),
        y_range: None,
        series: cov_series,
    };
    let path = out.join("augmentation-distributions.png");
    save_grid(&[dist, cov], 2, &path, 720, 440)?;
    Ok((path, table))
}

/// The estimator study of `algorithm.md` (`crate::report::mi`): every objective on three Gaussians with
/// analytic D, J and U, trained at B = 128 on unbiased and on near-only positives, evaluated on
/// unbiased held-out pairs at K = 128 and 1024, over `seeds`. `steps` gradient steps each.
pub fn mi_estimation(out: &Path, seeds: u64, steps: usize, summary: &mut String) -> Result<Vec<PathBuf>> {
    let (csv, all) = mi_rows(seeds, steps);
    let csv_path = out.join("mi-estimation.csv");
    std::fs::write(&csv_path, csv).with_context(|| format!("write {}", csv_path.display()))?;
    let stats = MiStats(&all);
    mi_tables(&stats, seeds, steps, summary);
    let png = out.join("mi-estimation.png");
    crate::report::plot::save_grid(&mi_panels(&stats), 2, &png, 760, 460)?;
    Ok(vec![csv_path, png])
}

/// Every objective's rows of the study over `seeds` seeds, both positive laws: the CSV and
/// the rows.
fn mi_rows(seeds: u64, steps: usize) -> (String, Vec<(Positives, MiRow)>) {
    let g = MiSetup::new(Positives::Unbiased).gaussians;
    let mut all: Vec<(Positives, MiRow)> = Vec::new();
    let mut csv = String::from(
        "positives,seed,objective,k,d,j,u,log_k,i_nce,i_bo,i_club,safe,lva_row_std,max_abs_logit,pmi_error,pmi_error_near,pmi_error_far,diverged_at\n",
    );
    for positives in [Positives::Unbiased, Positives::Near] {
        for seed in 0..seeds {
            let setup = MiSetup {
                seed,
                steps,
                ..MiSetup::new(positives)
            };
            for r in mi_run(&setup) {
                let _ = writeln!(
                    csv,
                    "{},{seed},{},{},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{}",
                    positives.name(),
                    r.objective.name(),
                    r.k,
                    g.d(),
                    g.j(),
                    g.u(),
                    r.log_k,
                    r.i_nce,
                    r.i_bo,
                    r.i_club,
                    r.safe,
                    r.lva_row_std,
                    r.max_abs_logit,
                    r.pmi_error,
                    r.pmi_error_near,
                    r.pmi_error_far,
                    r.diverged_at.map(|d| d.to_string()).unwrap_or_default()
                );
                all.push((positives, r));
            }
        }
    }
    (csv, all)
}

/// Mean and sample std over seeds of one figure of the study's rows.
struct MiStats<'a>(&'a [(Positives, MiRow)]);

impl MiStats<'_> {
    fn stat(&self, positives: Positives, k: usize, o: Objective, f: fn(&MiRow) -> f64) -> (f64, f64) {
        let v: Vec<f64> = self
            .0
            .iter()
            .filter(|(p, r)| *p == positives && r.k == k && r.objective == o)
            .map(|(_, r)| f(r))
            .collect();
        mean_std(&v)
    }
}

/// The study's tables, one per positive law and K, into `summary`.
fn mi_tables(stats: &MiStats, seeds: u64, steps: usize, summary: &mut String) {
    let g = MiSetup::new(Positives::Unbiased).gaussians;
    let objectives = Objective::all();
    let stat = |p, k, o, f| stats.stat(p, k, o, f);
    let _ = writeln!(
        summary,
        "\nThree Gaussians per dimension (d = {}, ρ = {}, a = {}, b = {}): **D = I(x; y) = {:.3}**, **J = I(x; (y, z)) = {:.3}**, U = J − D = {:.3} nats. Critics: linear maps of [x, 1], [y, y²] and [y, z, y², z², yz] (the true PMI is representable), B = 128, {steps} Adam steps, {seeds} seed(s); held-out unbiased pairs. Mean ± std over seeds. `near` trains on positives with |ε| ≤ {} in every dimension only; the far error is at held-out positives outside that region.",
        g.dim,
        g.rho,
        g.a,
        g.b,
        g.d(),
        g.j(),
        g.u(),
        crate::report::mi::NEAR
    );
    let fmt = |(m, s): (f64, f64)| format!("{m:.3} ± {s:.3}");
    for positives in [Positives::Unbiased, Positives::Near] {
        for k in [128, 1024] {
            let _ = writeln!(
                summary,
                "\n**{} positives, K = {k}** (log K = {:.2})\n\n| objective | I_NCE(L_v) | I_BO | I_CLUB(L_va) | SaFE value | L_va row std | max abs logit | PMI error | near | far |\n|---|---|---|---|---|---|---|---|---|---|",
                positives.name(),
                (k as f64).ln()
            );
            for &o in &objectives {
                let _ = writeln!(
                    summary,
                    "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                    o.name(),
                    fmt(stat(positives, k, o, |r| r.i_nce)),
                    fmt(stat(positives, k, o, |r| r.i_bo)),
                    fmt(stat(positives, k, o, |r| r.i_club)),
                    fmt(stat(positives, k, o, |r| r.safe)),
                    fmt(stat(positives, k, o, |r| r.lva_row_std)),
                    fmt(stat(positives, k, o, |r| r.max_abs_logit)),
                    fmt(stat(positives, k, o, |r| r.pmi_error)),
                    fmt(stat(positives, k, o, |r| r.pmi_error_near)),
                    fmt(stat(positives, k, o, |r| r.pmi_error_far)),
                );
            }
        }
    }
}

/// The study's four panels at K = 1024.
fn mi_panels(stats: &MiStats) -> [Plot; 4] {
    let g = MiSetup::new(Positives::Unbiased).gaussians;
    let objectives = Objective::all();
    let stat = |p, k, o, f| stats.stat(p, k, o, f);
    // Panels: one short segment per objective (x = its index, ±1 std band over seeds), so that
    // no line joins two objectives, and the truth as a horizontal line.
    let panel = |title: &str, y_label: &str, positives, f: fn(&MiRow) -> f64, truth: Option<(&str, f64)>| {
        let mut series: Vec<Series> = objectives
            .iter()
            .enumerate()
            .map(|(i, &o)| {
                let (m, s) = stat(positives, 1024, o, f);
                let x = i as f64;
                Series {
                    label: format!("{i} {}", o.name()),
                    x: vec![x - 0.3, x + 0.3],
                    y: vec![m, m],
                    band: vec![(m - s, m + s); 2],
                    dashed: false,
                }
            })
            .collect();
        if let Some((label, v)) = truth {
            series.push(Series {
                label: label.into(),
                x: vec![-0.5, objectives.len() as f64 - 0.5],
                y: vec![v, v],
                band: vec![],
                dashed: false,
            });
        }
        // Divergent readings (literal) leave the axes: clip the range to the others.
        let finite: Vec<f64> = series
            .iter()
            .flat_map(|s| s.y.iter().copied())
            .filter(|v| v.abs() < 50.0)
            .collect();
        let (lo, hi) = finite.iter().fold((0.0f64, 1.0f64), |(a, b), &v| (a.min(v), b.max(v)));
        Plot {
            title: title.into(),
            x_label: "objective (index, see legend)".into(),
            y_label: y_label.into(),
            y_range: Some((lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo))),
            series,
        }
    };
    [
        panel(
            "I_NCE(L_v) + log K, unbiased, K = 1024",
            "nats",
            Positives::Unbiased,
            |r| r.i_nce,
            Some(("D", g.d())),
        ),
        panel(
            "I_BO(L_va) + log K, unbiased, K = 1024",
            "nats",
            Positives::Unbiased,
            |r| r.i_bo,
            Some(("J", g.j())),
        ),
        panel(
            "PMI error of L_v, unbiased positives",
            "RMS error, nats",
            Positives::Unbiased,
            |r| r.pmi_error,
            None,
        ),
        panel(
            "PMI error of L_v at far pairs, near-only positives",
            "RMS error, nats",
            Positives::Near,
            |r| r.pmi_error_far,
            None,
        ),
    ]
}

/// Runs experiment `name` end to end into `out`: trains (resuming), then writes its data,
/// plots and `summary.md`. Returns the files written.
pub fn run_experiment(
    name: &str,
    out: &Path,
    scale: Scale,
    progress: &mut dyn Progress,
    on_start: impl FnMut(&Planned),
) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(out).with_context(|| format!("create {}", out.display()))?;
    let runs = plan(name, out, scale)?;
    train_all(&runs, progress, on_start)?;
    let mut summary = format!(
        "# Experiment `{name}`\n\nRegenerate with `visa-train experiment {name} --seeds {} --env-steps {} --out {}{}`.\n",
        scale.seeds,
        scale.env_steps,
        out.display(),
        if scale.tiny { " --tiny" } else { "" }
    );
    let mut files = Vec::new();
    if !runs.is_empty() && name != "embedding" {
        files.extend(report_runs(name, &runs, out, &mut summary)?);
    }
    match name {
        "gamma-sweep" => {
            files.push(gamma_distributions(out)?);
            summary.push_str("\nThe visited-state distributions (P of the future offset for each γ over an 80-step Screw episode): `gamma-sweep-distributions.png`.\n");
        }
        "augmentation" => {
            let (png, table) = augmentation_distributions(out)?;
            files.push(png);
            summary.push_str("\n### Sample coverage N/T (panel c)\n\nN: steps from the anchor t to the sampled state; T: steps left after t (80-step episodes, γ = 0.99).\n\n");
            summary.push_str(&table);
        }
        "embedding" => {
            files.push(super::embedding::embedding(&runs[0].dir, out, 4)?);
            summary.push_str(&format!(
                "\nt-SNE of ψ(s,a) along deterministic rollouts toward 4 goals from one start, with φ(g) as stars, from the run in `{}`: `embedding.png`.\n",
                runs[0].dir.display()
            ));
        }
        "mi-estimation" => {
            let steps = if scale.tiny { 100 } else { 3000 };
            files.extend(mi_estimation(out, scale.seeds, steps, &mut summary)?);
        }
        _ => {}
    }
    let path = out.join("summary.md");
    std::fs::write(&path, summary).with_context(|| format!("write {}", path.display()))?;
    files.push(path);
    Ok(files)
}
