//! `visa-train experiment`: reproduce one of the paper's figures: trains the runs it needs (resuming unfinished

use super::*;

/// The arguments of `visa-train experiment`.
#[derive(clap::Args, Debug)]
pub(crate) struct Args {
    /// Which experiment.
    pub(crate) name: String,
    /// Seeds per configuration.
    #[arg(long, default_value_t = 3)]
    pub(crate) seeds: u64,
    /// Environment steps per run.
    #[arg(long, default_value_t = 100_000)]
    pub(crate) env_steps: u64,
    /// Output directory (default: results/<name>).
    #[arg(long)]
    pub(crate) out: Option<PathBuf>,
    /// Toy networks and batches, for smoke runs.
    #[arg(long)]
    pub(crate) tiny: bool,
}

pub(crate) fn run(args: Args) -> Result<()> {
    let Args {
        name,
        seeds,
        env_steps,
        out,
        tiny,
    } = args;
    if seeds == 0 || env_steps == 0 {
        bail!("--seeds and --env-steps must be at least 1");
    }
    let out = out.unwrap_or_else(|| PathBuf::from("results").join(&name));
    let scale = visa_train::report::experiment::Scale { env_steps, seeds, tiny };
    let planned = visa_train::report::experiment::plan(&name, &out, scale)?;
    let total: u64 = planned.iter().map(|p| p.config.env_steps).sum();
    let offset = std::rc::Rc::new(std::cell::Cell::new(0u64));
    let fetch = std::rc::Rc::new(std::cell::Cell::new(false));
    let mut bar = ExperimentBar {
        inner: Bar::new(total.max(1), 0),
        offset: offset.clone(),
        fetch: fetch.clone(),
    };
    let mut starts = Vec::new();
    let mut sum = 0;
    for p in &planned {
        starts.push((p.dir.clone(), sum));
        sum += p.config.env_steps;
    }
    let result = visa_train::report::experiment::run_experiment(&name, &out, scale, &mut bar, |p| {
        offset.set(starts.iter().find(|(d, _)| *d == p.dir).map_or(0, |(_, o)| *o));
        fetch.set(matches!(p.config.any_task(), Ok(AnyTask::Fetch(_))));
        eprintln!(
            "run {}: {} seed {} on {}",
            p.dir.display(),
            p.label,
            p.config.seed,
            p.config.task
        );
    });
    bar.inner.bar.finish_and_clear();
    for f in result? {
        println!("wrote {}", f.display());
    }
    Ok(())
}
