//! The environment API: determinism, episode structure, refusal of bad input, and stability
//! under a million random actions.

use dclaw_sim::{Env, EnvConfig, EnvError, Task, VecEnv};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

fn random_action(rng: &mut StdRng) -> [f32; 9] {
    core::array::from_fn(|_| rng.random_range(-1.0f32..=1.0))
}

fn rollout(config: EnvConfig, seed: u64) -> Vec<(Vec<f32>, f64, bool)> {
    let mut env = Env::new(config);
    let mut rng = StdRng::seed_from_u64(seed ^ 0xABCD);
    let mut out = vec![(env.reset(seed).state.to_vec(), 0.0, false)];
    loop {
        let r = env.step(&random_action(&mut rng)).unwrap();
        out.push((r.observation.state.to_vec(), r.reward, r.success));
        if r.done {
            return out;
        }
    }
}

#[test]
fn same_seed_same_episode_bit_for_bit() {
    for task in Task::ALL {
        for random_dynamics in [false, true] {
            let config = EnvConfig {
                random_dynamics,
                ..EnvConfig::new(task)
            };
            let a = rollout(config, 7);
            let b = rollout(config, 7);
            assert_eq!(a.len(), task.episode_len() + 1);
            // Compare bits, not values: NaN-free and identical.
            let bits = |v: &Vec<(Vec<f32>, f64, bool)>| -> Vec<u64> {
                v.iter()
                    .flat_map(|(s, r, _)| s.iter().map(|x| x.to_bits() as u64).chain([r.to_bits()]))
                    .collect()
            };
            assert_eq!(bits(&a), bits(&b), "{task} random_dynamics={random_dynamics}");
            assert_ne!(bits(&a), bits(&rollout(config, 8)));
        }
    }
}

#[test]
fn batch_matches_sequential() {
    let config = EnvConfig::new(Task::TurnUniform);
    let mut batch = VecEnv::new(config, 4);
    let seeds = [1, 2, 3, 4];
    let obs = batch.reset_all(&seeds);
    let mut singles: Vec<Env> = seeds
        .iter()
        .map(|&s| {
            let mut e = Env::new(config);
            e.reset(s);
            e
        })
        .collect();
    for (o, s) in obs.iter().zip(&seeds) {
        assert_eq!(o, &Env::new(config).reset(*s));
    }
    let mut rng = StdRng::seed_from_u64(5);
    for _ in 0..10 {
        let actions: Vec<[f32; 9]> = (0..4).map(|_| random_action(&mut rng)).collect();
        let results = batch.step(&actions);
        for ((r, e), a) in results.iter().zip(singles.iter_mut()).zip(&actions) {
            assert_eq!(r.as_ref().unwrap(), &e.step(a).unwrap());
        }
    }
}

#[test]
fn bad_input_is_refused_clearly() {
    let mut env = Env::new(EnvConfig::new(Task::TurnFixed));
    assert_eq!(env.step(&[0.0; 9]), Err(EnvError::NeedsReset));
    env.reset(0);
    assert_eq!(
        env.step(&[0.0; 8]),
        Err(EnvError::WrongLength { expected: 9, actual: 8 })
    );
    let mut nan = [0.0f32; 9];
    nan[3] = f32::NAN;
    let e = env.step(&nan).unwrap_err();
    assert_eq!(e.to_string(), "action component 3 is not finite");
    let mut big = [0.0f32; 9];
    big[8] = 1.5;
    assert!(env.step(&big).unwrap_err().to_string().contains("outside [-1, 1]"));
    // Refused actions do not advance the episode.
    assert_eq!(env.steps(), 0);
    for _ in 0..40 {
        env.step(&[0.0; 9]).unwrap();
    }
    assert_eq!(
        env.step(&[0.0; 9]),
        Err(EnvError::NeedsReset),
        "no stepping past the end"
    );
}

#[test]
fn screw_target_advances_before_each_action() {
    let mut env = Env::new(EnvConfig::new(Task::ScrewFixed));
    env.reset(0);
    for k in 1..=5 {
        env.step(&[0.0; 9]).unwrap();
        assert!((env.goal() - 0.05 * k as f64).abs() < 1e-12);
    }
}

/// Episodes last the task's length unless the configuration sets another horizon, and an
/// ended episode refuses further steps.
#[test]
fn episodes_end_at_the_horizon() {
    for (config, len) in [
        (EnvConfig::new(Task::TurnUniform), 40),
        (EnvConfig::new(Task::ScrewRandom), 80),
        (
            EnvConfig {
                horizon: 57,
                ..EnvConfig::new(Task::TurnUniform)
            },
            57,
        ),
    ] {
        let mut env = Env::new(config);
        env.reset(1);
        for t in 1..=len {
            assert_eq!(env.step(&[0.0; 9]).unwrap().done, t == len, "{config:?} step {t}");
        }
        assert!(matches!(env.step(&[0.0; 9]), Err(EnvError::NeedsReset)));
    }
}

#[test]
fn fixed_turn_starts_where_robel_does() {
    let mut env = Env::new(EnvConfig::new(Task::TurnFixed));
    let o = env.reset(3);
    // Observed through the calibration: the reset pose to the encoders' resolution (2π/4096).
    let calib = calib::Calibration::dclaw_default();
    let expect: Vec<f32> = dclaw_sim::task::RESET_POSE[..3]
        .iter()
        .enumerate()
        .map(|(i, q)| calib.quantize(i, *q) as f32)
        .collect();
    assert_eq!(&o.state[..3], &expect[..]);
    for (got, truth) in o.state[..3].iter().zip(dclaw_sim::task::RESET_POSE) {
        assert!((*got as f64 - truth).abs() <= std::f64::consts::PI / 4096.0 + 1e-6);
    }
    assert_eq!(o.achieved_goal, [1.0, 0.0]);
    assert!((o.desired_goal[0] + 1.0).abs() < 1e-6);
    assert!((o.robel[20] - std::f32::consts::PI).abs() < 1e-6);
}

/// 10⁶ random-action control steps across every task, nominal and randomised dynamics: no
/// panic, no NaN, and every divergence (if any) is counted and ends its episode.
#[test]
fn a_million_random_steps_stay_finite() {
    let per_config = 1_000_000 / (Task::ALL.len() * 2) + 1;
    let mut total = 0usize;
    for task in Task::ALL {
        for random_dynamics in [false, true] {
            let config = EnvConfig {
                random_dynamics,
                ..EnvConfig::new(task)
            };
            let n = 16;
            let mut batch = VecEnv::new(config, n);
            let mut seeds = 0u64..;
            let mut rng = StdRng::seed_from_u64(task as u64);
            let init: Vec<u64> = (0..n).map(|_| seeds.next().unwrap()).collect();
            batch.reset_all(&init);
            let mut steps = 0;
            let mut diverged = 0;
            while steps < per_config {
                let actions: Vec<[f32; 9]> = (0..n).map(|_| random_action(&mut rng)).collect();
                let results = batch.step(&actions);
                for (i, r) in results.into_iter().enumerate() {
                    let r = r.unwrap();
                    if r.diverged {
                        diverged += 1;
                    } else {
                        assert!(r.observation.state.iter().all(|x| x.is_finite()), "{task}");
                        assert!(r.reward.is_finite() && r.angle_error.is_finite());
                    }
                    if r.done {
                        batch.reset(i, seeds.next().unwrap());
                    }
                }
                steps += n;
            }
            let counted: u64 = batch.envs().iter().map(|e| e.diverged_episodes()).sum();
            assert_eq!(counted, diverged, "every divergence is counted");
            assert_eq!(
                diverged, 0,
                "{task} (random dynamics {random_dynamics}) diverged {diverged} times"
            );
            total += steps;
        }
    }
    assert!(total >= 1_000_000);
}

/// A plant centre is the dynamics of every nominal episode and the centre of the random draws.
#[test]
fn the_plant_centre_sets_and_centres_the_dynamics() {
    use dclaw_sim::PlantCentre;
    let centre = PlantCentre {
        kp: 1.0,
        valve_damping: 0.3,
        valve_friction: 0.01,
        delay: 0.0,
    };
    let mut env = Env::new(EnvConfig {
        plant: centre,
        ..EnvConfig::new(Task::TurnFixed)
    });
    env.reset(1);
    let p = env.sim().params();
    assert_eq!((p.kp[4], p.valve_damping, p.valve_friction), (1.0, 0.3, 0.01));
    let mut env = Env::new(EnvConfig {
        plant: centre,
        random_dynamics: true,
        ..EnvConfig::new(Task::TurnFixed)
    });
    for seed in 0..50 {
        env.reset(seed);
        let p = env.sim().params();
        // ROBEL's ranges (kp 1–3 around 2, damping 0.005–0.1 up to 0.1), scaled to the centre.
        assert!(p.kp.iter().all(|k| (0.5..=1.5).contains(k)), "{:?}", p.kp);
        assert!((0.015..=0.3).contains(&p.valve_damping), "{}", p.valve_damping);
        assert!((0.005..=0.015).contains(&p.valve_friction), "{}", p.valve_friction);
    }
    assert_eq!(PlantCentre::default().params(), dclaw_sim::Params::default());
}

/// A plant's dead time of two control periods holds each target back two periods: the fingers
/// do not move in the two steps after a target is first sent and do in the third, where a
/// prompt plant moves at once; a dead time longer than the simulator models is refused by name.
#[test]
fn a_plant_dead_time_holds_each_target_back() {
    use dclaw_sim::{PlantCentre, MAX_DELAY_S};
    let late = PlantCentre {
        delay: 0.2,
        ..PlantCentre::default()
    };
    assert_eq!(late.check(), Ok(()));
    let mut prompt = Env::new(EnvConfig::new(Task::TurnFixed));
    let mut slow = Env::new(EnvConfig {
        plant: late,
        ..EnvConfig::new(Task::TurnFixed)
    });
    let (a, b) = (prompt.reset(3).state, slow.reset(3).state);
    assert_eq!(a, b, "the same start");
    let moved = |s: &[f32], from: &[f32]| (0..9).map(|i| (s[i] - from[i]).abs()).fold(0.0f32, f32::max);
    let action = [0.8f32; 9];
    let pa = prompt.step(&action).unwrap().observation.state;
    assert!(moved(&pa, &a) > 0.1, "the prompt plant moves: {}", moved(&pa, &a));
    // The late plant's first two periods are the prompt one's with the start pose held.
    let mut held = Env::new(EnvConfig::new(Task::TurnFixed));
    held.reset(3);
    let half = visa_runtime::contract::ActionTransform::dclaw().half_range;
    let hold: [f32; 9] = core::array::from_fn(|i| ((b[i] as f64 / half[i]) as f32).clamp(-1.0, 1.0));
    for period in 1..=2 {
        let ph = held.step(&hold).unwrap().observation.state;
        let pb = slow.step(&action).unwrap().observation.state;
        let d = moved(&pb, &ph);
        assert!(d < 2e-3, "period {period}: the late plant holds ({d} from holding)");
    }
    let pb = slow.step(&action).unwrap().observation.state;
    assert!(moved(&pb, &b) > 0.1, "and then moves: {}", moved(&pb, &b));
    let too_late = PlantCentre {
        delay: 2.0 * MAX_DELAY_S,
        ..PlantCentre::default()
    };
    let err = too_late.check().unwrap_err();
    assert!(err.contains("plant.delay 600 ms"), "{err}");
}

/// A fixed finger start replaces only the task's draw of the fingers: the valve, the goal (and
/// so every episode's pairing) are the same seed's, and the fingers start where asked.
#[test]
fn a_finger_start_moves_only_the_fingers() {
    let pose = visa_runtime::contract::RESET_POSE;
    let mut drawn = Env::new(EnvConfig::new(Task::TurnUniform));
    let mut fixed = Env::new(EnvConfig {
        finger_start: Some(pose),
        ..EnvConfig::new(Task::TurnUniform)
    });
    for seed in 0..20 {
        let (a, b) = (drawn.reset(seed), fixed.reset(seed));
        assert_eq!(a.achieved_goal, b.achieved_goal, "seed {seed}: the valve");
        assert_eq!(a.desired_goal, b.desired_goal, "seed {seed}: the goal");
        for (j, q) in pose.iter().enumerate() {
            assert!(
                (f64::from(b.state[j]) - q).abs() < 2e-3,
                "seed {seed}, joint {j}: {} not {q}",
                b.state[j]
            );
        }
        let off = (0..9).map(|j| (a.state[j] - b.state[j]).abs()).fold(0.0f32, f32::max);
        assert!(off > 0.05, "seed {seed}: Turn's own draw puts the fingers elsewhere");
    }
}
