//! `visa-train export`: write a run's actor as the runtime's compact postcard model.

use super::*;

/// The arguments of `visa-train export`.
#[derive(clap::Args, Debug)]
pub(crate) struct Args {
    /// Run directory (holds checkpoint.bin, or only learner.bin).
    pub(crate) dir: PathBuf,
    /// Output model file.
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Weight storage: f32, f16 or int8.
    #[arg(long, default_value = "f32")]
    pub(crate) dtype: String,
}

pub(crate) fn run(args: Args) -> Result<()> {
    let Args { dir, out, dtype } = args;
    let dtype = match dtype.as_str() {
        "f32" => DType::F32,
        "f16" => DType::F16,
        "int8" | "i8" => DType::I8,
        other => bail!("unknown --dtype `{other}`: expected f32, f16 or int8"),
    };
    let ck = run::Checkpoint::load_learner(&dir)?;
    let task = match ck.config.any_task()? {
        AnyTask::Claw(t) => t,
        AnyTask::Fetch(t) => bail!(
            "{}: a {t} run has no model file: the format is the claw runtime's contract (its observation layout \
             and action transform are the claw's, and no robot here runs Fetch); `eval` and `render` read the run itself",
            dir.display()
        ),
    };
    let reference = visa_train::run::export::model_bytes(&ck.agent, task, DType::F32)?;
    let bytes = visa_train::run::export::model_bytes(&ck.agent, task, dtype)?;
    std::fs::write(&out, &bytes).with_context(|| format!("write {}", out.display()))?;
    println!(
        "wrote {} ({} bytes, {dtype:?} weights, task {task})",
        out.display(),
        bytes.len()
    );
    let inputs = ck.buffer.sample_inputs(2000, ck.config.seed);
    if inputs.is_empty() {
        println!("the run's buffer is empty: no states to measure the reduced-precision error on");
    } else {
        for (name, d) in [("f16", DType::F16), ("int8", DType::I8)] {
            let reduced = visa_train::run::export::model_bytes(&ck.agent, task, d)?;
            let (max, mean) = visa_train::run::export::action_error(&reference, &reduced, &inputs)?;
            println!(
                "{name} weights: {} bytes, action error vs f32 on {} replayed states: max {max:.2e}, mean {mean:.2e}",
                reduced.len(),
                inputs.len()
            );
        }
    }
    Ok(())
}
