//! `visa-train bench-update`: time the full learner update (critic, actor, entropy, optimisers) at the standard shapes.

use super::*;

/// The arguments of `visa-train bench-update`.
#[derive(clap::Args, Debug)]
pub(crate) struct Args {
    /// Learner to time: visa or crl-cpc (also crl-nce, c-learning, gcbc).
    #[arg(long, default_value = "visa")]
    pub(crate) algo: visa_train::learners::Algo,
    /// Seconds to measure.
    #[arg(long, default_value_t = 5.0)]
    pub(crate) seconds: f64,
    /// Threads (default: every core).
    #[arg(long)]
    pub(crate) threads: Option<usize>,
    /// The learner, as `train` builds it (the main job's unless a flag says otherwise).
    #[command(flatten)]
    pub(crate) learner: LearnerArgs,
    /// End with a JSON line: {"updates_per_s": ...}.
    #[arg(long)]
    pub(crate) json: bool,
}

pub(crate) fn run(args: Args) -> Result<()> {
    let Args {
        algo,
        seconds,
        threads,
        learner,
        json,
    } = args;
    if !(seconds > 0.0 && seconds <= 600.0) {
        bail!("--seconds must be in (0, 600]");
    }
    let threads = threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads.max(1)).build()?;
    let config = learner.learner(algo, visa_train::env::Dims::CLAW)?;
    config.validate()?;
    let (batch, precision) = (config.sampling.batch, config.precision);
    match precision {
        Precision::F32 => println!("f32 products: {}", visa_train::nn::gemm::f32_backend()),
        Precision::Bf16 => println!("bf16 products: {}", visa_train::nn::gemm::bf16_backend()),
    }
    let macs = visa_train::report::bench::macs_per_row(&config) * batch as f64;
    let config_safe = (algo == Algo::Visa).then(|| config.objective.safe.name());
    let ups = pool.install(|| visa_train::report::bench::updates(config, Duration::from_secs_f64(seconds)))?;
    if macs.is_finite() {
        println!(
            "{algo} batch {batch}: {:.1} MFLOP per update, {:.1} GFLOP/s on {threads} threads",
            2.0 * macs / 1e6,
            2.0 * macs * ups / 1e9
        );
    }
    if json {
        println!(
            "{}",
            serde_json::json!({"algo": algo.name(), "batch": batch, "threads": threads, "precision": precision.name(), "safe": config_safe, "updates_per_s": ups})
        );
    } else {
        println!("{algo} batch {batch} {precision}: {ups:.1} updates/s");
    }
    Ok(())
}
