//! `visa-train sim-check`: replay MuJoCo's recorded open-loop episodes in our simulator and compare.

use super::*;

/// The arguments of `visa-train sim-check`.
#[derive(clap::Args, Debug)]
pub(crate) struct Args {
    /// The reference traces. For the claw (the default task) the columns are episode, step,
    /// kind, theta0, a0..a8, q0..q8, valve, valve_vel; for a Fetch task they are
    /// `scripts/fetch_traces.py`'s, and the default is fetch-sim's five shipped sets (three
    /// of scripted and random actions, two of the `press` source).
    #[arg(long)]
    pub(crate) traces: Option<PathBuf>,
    /// Which simulator: a claw task (the default, dclaw-turn-uniform; every claw task replays
    /// the same way) or a Fetch task (fetch-push, fetch-push-hard: the Push scene's episodes;
    /// fetch-pick-place, fetch-pick-place-hard: Pick & Place's).
    #[arg(long, default_value = "dclaw-turn-uniform")]
    pub(crate) task: AnyTask,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub(crate) json: bool,
    /// Also write our simulator's trajectories, in the input's columns (claw only).
    #[arg(long)]
    pub(crate) write: Option<PathBuf>,
}

pub(crate) fn run(args: Args) -> Result<()> {
    let Args {
        traces,
        task,
        json,
        write,
    } = args;
    if let AnyTask::Fetch(fetch) = task {
        if write.is_some() {
            bail!("--write is for the claw's traces; a Fetch replay has no trajectory file");
        }
        return fetch_check(fetch, traces, json);
    }
    let Some(traces) = traces else {
        bail!("--traces FILE is needed for the claw (e.g. ../shared/reference/mujoco-dclaw-traces.csv)");
    };
    let text = std::fs::read_to_string(&traces).with_context(|| format!("read {}", traces.display()))?;
    let reference = dclaw_sim::traces::parse(&text).with_context(|| format!("parse {}", traces.display()))?;
    let ours = visa_train::report::simcheck::replay_all(&reference);
    let report = dclaw_sim::traces::compare(&reference, &ours);
    if let Some(path) = write {
        std::fs::write(&path, dclaw_sim::traces::to_csv(&ours)).with_context(|| format!("write {}", path.display()))?;
    }
    if json {
        println!("{}", visa_train::report::simcheck::to_json(&report));
    } else {
        print!("{}", visa_train::report::simcheck::to_text(&report));
    }
    Ok(())
}

/// The Fetch plant against MuJoCo: every episode of the task's scene replayed open loop, per
/// trace set and action source.
fn fetch_check(task: fetch_sim::FetchTask, traces: Option<PathBuf>, json: bool) -> Result<()> {
    let sets: Vec<PathBuf> = match traces {
        Some(p) => vec![p],
        None => fetch_sim::traces::ALL_SETS
            .iter()
            .chain(&fetch_sim::traces::PRESS_SETS)
            .map(PathBuf::from)
            .collect(),
    };
    let scene = task.scene();
    let mut rows = Vec::new();
    for path in &sets {
        let eps = fetch_sim::traces::read(path).with_context(|| format!("read {}", path.display()))?;
        let mut sources: Vec<&str> = eps
            .iter()
            .filter(|e| e.scene == scene)
            .map(|e| e.source.as_str())
            .collect();
        sources.sort_unstable();
        sources.dedup();
        if sources.is_empty() {
            bail!("{}: no episodes of the {scene:?} scene", path.display());
        }
        for source in sources {
            let f = fetch_sim::plant::fidelity(eps.iter().filter(|e| e.scene == scene && e.source == source));
            rows.push((path.display().to_string(), source.to_string(), f));
        }
    }
    if json {
        let rows: Vec<_> = rows
            .iter()
            .map(|(set, source, f)| {
                serde_json::json!({
                    "traces": set, "source": source, "episodes": f.episodes,
                    "grip_rms_m": f.grip_rms, "block_rms_m": f.block_rms,
                    "block_rms_median_episode_m": f.block_rms_median,
                    "grasp_agreement": f.grasp_agreement,
                })
            })
            .collect();
        println!(
            "{}",
            serde_json::json!({"task": task.name(), "scene": format!("{scene:?}"), "rows": rows})
        );
        return Ok(());
    }
    println!("{task} ({scene:?} scene): our plant replaying MuJoCo's actions open loop from MuJoCo's starts");
    println!(
        "(targets, issue 27: block RMS <= 10 mm on push sequences; grasp-and-lift verdicts equal MuJoCo's in >= 95 %)"
    );
    println!(
        "{:<32} {:<7} {:>8} {:>10} {:>11} {:>14} {:>13}",
        "traces", "source", "episodes", "grip (mm)", "block (mm)", "median ep (mm)", "grasp agrees"
    );
    for (set, source, f) in rows {
        let name = Path::new(&set)
            .file_name()
            .map_or(set.clone(), |n| n.to_string_lossy().into_owned());
        println!(
            "{:<32} {:<7} {:>8} {:>10.1} {:>11.1} {:>14.1} {:>10}/{}",
            name,
            source,
            f.episodes,
            f.grip_rms * 1e3,
            f.block_rms * 1e3,
            f.block_rms_median * 1e3,
            f.grasp_agreement,
            f.episodes
        );
    }
    Ok(())
}
