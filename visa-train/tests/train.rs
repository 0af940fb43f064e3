//! The training loop end to end on the simulator at toy scale: exact resumption, the export
//! against the trainer's own forward pass, and refusals of bad checkpoints.

use std::path::PathBuf;

use dclaw_sim::Task;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use visa_runtime::contract::{GOAL_DIM, STATE_DIM};
use visa_runtime::model::{DType, Policy, Scratch};
use visa_train::learners::{Algo, LearnerConfig};
use visa_train::run::{read_metrics, Checkpoint, Quiet, Run, TrainConfig};

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("visa-train-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn toy(algo: Algo, env_steps: u64) -> TrainConfig {
    let learner = {
        let mut c = LearnerConfig::new(algo);
        c.sampling.batch = 8;
        c.networks.hidden = vec![16, 16];
        c.networks.repr = 8;
        c
    };
    let mut c = TrainConfig::new(Task::TurnFixed, learner);
    c.env_steps = env_steps;
    c.envs = 4;
    c.warmup = 320;
    c.utd = 0.25;
    c.eval_every = 320;
    c.eval_episodes = 2;
    c.seed = 3;
    c
}

#[test]
fn a_resumed_run_continues_bit_for_bit() {
    for algo in [Algo::Visa, Algo::CLearning] {
        let (a, b) = (temp(&format!("straight-{algo}")), temp(&format!("resumed-{algo}")));
        let mut run = Run::create(toy(algo, 960), &a).unwrap();
        run.train(&mut Quiet).unwrap();
        let mut first = Run::create(toy(algo, 480), &b).unwrap();
        first.train(&mut Quiet).unwrap();
        drop(first);
        let mut resumed = Run::resume(&b).unwrap();
        resumed.state.config.env_steps = 960;
        resumed.train(&mut Quiet).unwrap();
        let (ca, cb) = (Checkpoint::load(&a).unwrap(), Checkpoint::load(&b).unwrap());
        assert!(ca.agent.updates() > 0, "{algo}: the toy run learns");
        assert_eq!(ca.env_steps, 960);
        assert_eq!(ca.agent, cb.agent, "{algo}: networks, optimisers and RNG");
        assert_eq!(ca.buffer, cb.buffer, "{algo}: replay buffer");
        assert_eq!((ca.episodes, ca.iteration), (cb.episodes, cb.iteration));
        // The evaluations agree (loss means cover the rows' intervals, and the stopped run
        // also evaluated at its end, 480 steps, which changes nothing else).
        let (ma, mb) = (read_metrics(&a).unwrap(), read_metrics(&b).unwrap());
        let steps = |m: &[Vec<f64>]| m.iter().map(|r| r[0] as u64).collect::<Vec<_>>();
        assert_eq!(steps(&ma), vec![320, 640, 960]);
        assert_eq!(steps(&mb), vec![320, 480, 640, 960]);
        let mb: Vec<Vec<f64>> = mb.into_iter().filter(|r| r[0] != 480.0).collect();
        for (ra, rb) in ma.iter().zip(&mb) {
            let strip = |r: &Vec<f64>| -> Vec<f64> {
                r.iter()
                    .enumerate()
                    .filter(|(i, _)| [0, 1, 3, 4, 5, 6].contains(i))
                    .map(|(_, v)| *v)
                    .collect()
            };
            assert_eq!(strip(ra), strip(rb), "{algo}");
        }
    }
}

#[test]
fn the_exported_model_matches_the_trainers_forward_pass() {
    let dir = temp("export");
    let mut run = Run::create(toy(Algo::Visa, 480), &dir).unwrap();
    run.train(&mut Quiet).unwrap();
    the_runtime_acts_like_the_trainer(&run);
}

fn the_runtime_acts_like_the_trainer(run: &Run) {
    let agent = &run.state.agent;
    let bytes = visa_train::run::export::model_bytes(agent, Task::TurnFixed, DType::F32).unwrap();
    let mut storage = vec![0f32; bytes.len() + 1024];
    let policy = Policy::load(&bytes, &mut storage).unwrap();
    let mut scratch = Scratch::default();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut worst = 0f32;
    for _ in 0..500 {
        let s: [f32; STATE_DIM] = core::array::from_fn(|_| rng.random_range(-2.0..2.0));
        let g: [f32; GOAL_DIM] = core::array::from_fn(|_| rng.random_range(-1.0..1.0));
        let (mu, ls) = agent.distribution(&s, &g);
        let (rmu, rls) = policy.distribution(&s, &g, &mut scratch);
        for (a, b) in mu.iter().zip(&rmu).chain(ls.iter().zip(&rls)) {
            worst = worst.max((a - b).abs());
        }
    }
    assert!(worst <= 1e-5, "runtime and trainer differ by {worst}");
    // Reduced precision stays close, and export measures it.
    let inputs = run.state.buffer.sample_inputs(200, 1);
    let (max16, _) = visa_train::run::export::action_error(
        &bytes,
        &visa_train::run::export::model_bytes(agent, Task::TurnFixed, DType::F16).unwrap(),
        &inputs,
    )
    .unwrap();
    assert!(max16 > 0.0 && max16 < 1e-2, "f16 action error {max16}");
}

#[test]
fn damaged_checkpoints_are_refused_with_the_path() {
    let dir = temp("damaged");
    let mut run = Run::create(toy(Algo::CrlCpc, 320), &dir).unwrap();
    run.train(&mut Quiet).unwrap();
    let path = dir.join("checkpoint.bin");
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let e = format!("{:#}", Checkpoint::load(&dir).unwrap_err());
    assert!(e.contains("checkpoint.bin") && e.contains("truncated"), "{e}");
    std::fs::write(&path, b"not a checkpoint").unwrap();
    assert!(Checkpoint::load(&dir).is_err());
    std::fs::remove_file(&path).unwrap();
    let e = format!("{:#}", Checkpoint::load(&dir).unwrap_err());
    assert!(e.contains("keeps only its learner"), "{e}");
    // A damaged learner file is refused by its own path, and with neither file the checkpoint
    // that is missing is named.
    let learner = dir.join("learner.bin");
    let bytes = std::fs::read(&learner).unwrap();
    std::fs::write(&learner, &bytes[..bytes.len() / 2]).unwrap();
    let e = format!("{:#}", Checkpoint::load_learner(&dir).unwrap_err());
    assert!(e.contains("learner.bin") && e.contains("truncated"), "{e}");
    std::fs::remove_file(&learner).unwrap();
    let e = format!("{:#}", Checkpoint::load(&dir).unwrap_err());
    assert!(e.contains("read checkpoint") && e.contains("checkpoint.bin"), "{e}");
    // A fresh run refuses to overwrite an existing one.
    let dir2 = temp("occupied");
    Run::create(toy(Algo::CrlCpc, 320), &dir2)
        .unwrap()
        .train(&mut Quiet)
        .unwrap();
    let e = Run::create(toy(Algo::CrlCpc, 320), &dir2)
        .err()
        .expect("refused")
        .to_string();
    assert!(e.contains("--resume"), "{e}");
}

/// `train --init-from`: the new run starts from the source's learner (networks, optimisers,
/// RNG) with an empty buffer, learns in its own simulator, keeps the source's model lineage,
/// and refuses another learner or another task family.
#[test]
fn a_warm_start_begins_with_the_sources_learner_and_a_fresh_buffer() {
    use visa_train::run::finetune::lineage;
    let (src, dst) = (temp("warm-source"), temp("warm-start"));
    Run::create(toy(Algo::CrlCpc, 640), &src)
        .unwrap()
        .train(&mut Quiet)
        .unwrap();
    let source = Checkpoint::load(&src).unwrap();
    let mut config = toy(Algo::CrlCpc, 640);
    config.plant = Some(visa_train::run::Plant {
        kp: 1.2,
        valve_damping: 0.2,
        valve_friction: 0.0,
        delay: 0.0,
    });
    let mut run = Run::init_from(&src, source.clone(), config.clone(), &dst).unwrap();
    assert_eq!(run.state.agent, source.agent, "the source's learner, untouched");
    assert_eq!(
        (run.state.env_steps, run.state.buffer.transitions()),
        (0, 0),
        "a fresh buffer"
    );
    run.train(&mut Quiet).unwrap();
    let adapted = Checkpoint::load(&dst).unwrap();
    assert_eq!(adapted.env_steps, 640);
    assert_eq!(adapted.buffer.transitions(), 640, "only this run's own transitions");
    assert!(adapted.agent.updates() > source.agent.updates(), "it learns on");
    assert_eq!(adapted.config.plant, config.plant);
    // Logs of the source's exports stay in the adapted run's lineage.
    let theirs = lineage(&source, &src).unwrap();
    let ours = lineage(&adapted, &dst).unwrap();
    assert!(theirs.iter().all(|h| ours.contains(h)), "{theirs:?} in {ours:?}");
    assert!(ours.len() > theirs.len(), "and its own exports");
    // Another learner, or a Screw run from a Turn one, is refused.
    let mut other = toy(Algo::CrlCpc, 320);
    other.learner.networks.hidden = vec![8, 8];
    let e = Run::init_from(&src, source.clone(), other, &temp("warm-other"))
        .err()
        .expect("refused")
        .to_string();
    assert!(e.contains("learner settings differ"), "{e}");
    let mut screw = toy(Algo::CrlCpc, 320);
    screw.task = Task::ScrewFixed.name().to_string();
    let e = Run::init_from(&src, source, screw, &temp("warm-screw"))
        .err()
        .expect("refused")
        .to_string();
    assert!(e.contains("another task family"), "{e}");
}

/// Every checkpoint has a learner-only twin, `learner.bin`: the same run (networks,
/// optimisers, RNG, counters, settings) with an empty replay buffer, which is what a run
/// directory keeps once its 100 MB checkpoint is deleted. It loads as that run; a resume from
/// it is refused, naming the warm start that works instead.
#[test]
fn the_learner_file_is_the_checkpoint_without_its_replay() {
    let dir = temp("learner-only");
    Run::create(toy(Algo::Visa, 640), &dir)
        .unwrap()
        .train(&mut Quiet)
        .unwrap();
    let full = Checkpoint::load(&dir).unwrap();
    assert!(full.buffer.transitions() > 0);
    std::fs::remove_file(dir.join("checkpoint.bin")).unwrap();
    assert!(!Checkpoint::keeps_replay(&dir));
    let lean = Checkpoint::load_learner(&dir).unwrap();
    assert_eq!(lean.agent, full.agent);
    assert_eq!(
        (lean.config.clone(), lean.env_steps, lean.episodes, lean.iteration),
        (full.config.clone(), full.env_steps, full.episodes, full.iteration)
    );
    assert_eq!(lean.buffer, visa_train::replay::ReplayBuffer::new(full.config.buffer));
    let e = format!("{:#}", Checkpoint::load(&dir).unwrap_err());
    assert!(e.contains("keeps only its learner") && e.contains("--init-from"), "{e}");
    let e = format!("{:#}", Run::resume(&dir).err().expect("refused"));
    assert!(e.contains("keeps only its learner"), "{e}");
    // A warm start from it is the same as one from the full checkpoint.
    let run = Run::init_from(&dir, lean, toy(Algo::Visa, 320), &temp("learner-warm")).unwrap();
    assert_eq!(run.state.agent, full.agent);
    let _ = std::fs::remove_dir_all(&dir);
}
