//! The learners' gradient checks and refusals.

use rand::{Rng, SeedableRng};

use super::actor::normals;
use super::contrastive::harmonics;
use super::*;
use crate::env::Dims;
use visa_runtime::contract::{JOINTS, STATE_DIM};

fn tiny(algo: Algo) -> Agent {
    tiny_with_octaves(algo, 0)
}

fn tiny_with_octaves(algo: Algo, angle_octaves: usize) -> Agent {
    let config = {
        let mut c = LearnerConfig::new(algo);
        c.sampling.batch = 6;
        c.networks.hidden = vec![8, 8];
        c.networks.repr = 4;
        c.networks.angle_octaves = angle_octaves;
        c
    };
    Agent::new(config, 5)
}

#[test]
fn harmonics_are_the_multiple_angles() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let theta: Vec<f64> = (0..50).map(|_| rng.random_range(-3.2..3.2)).collect();
    // Rows of width 3 with the unit vector at column 1.
    let x: Vec<f32> = theta
        .iter()
        .flat_map(|t| [7.0, t.cos() as f32, t.sin() as f32])
        .collect();
    // The octaves, every integer multiple up to 9, and a sparse mixture.
    for multiples in [vec![2, 4, 8], (2..=9).collect(), vec![3, 6, 7, 14]] {
        let n = multiples.len();
        let h = harmonics(&x, 3, 1, theta.len(), &multiples);
        for (r, t) in theta.iter().enumerate() {
            for (k, &m) in multiples.iter().enumerate() {
                let a = f64::from(m) * t;
                let (c, s) = (h[r * 2 * n + 2 * k], h[r * 2 * n + 2 * k + 1]);
                assert!(
                    (f64::from(c) - a.cos()).abs() < 1e-5 && (f64::from(s) - a.sin()).abs() < 1e-5,
                    "θ {t}, m {m}"
                );
            }
        }
    }
    assert!(harmonics(&x, 3, 1, theta.len(), &[]).is_empty());
}

/// The critic's inputs with harmonics: the valve's are taken from the state's valve
/// columns (the contract's layout), the goal's from the goal.
#[test]
fn the_critic_sees_the_harmonics_of_the_state_valve_and_of_the_goal() {
    let cfg = tiny_with_octaves(Algo::Visa, 2).config;
    let obs = visa_runtime::contract::ObservationInput {
        joints: [0.1; JOINTS],
        valve: 0.7,
        last_action: [0.2; JOINTS],
        goal: -1.1,
    };
    let mut x = vec![0.0; cfg.sa_width()];
    cfg.sa_input(&obs.state(), &[0.3; JOINTS], 1, &mut x);
    assert_eq!(&x[..STATE_DIM], &obs.state());
    assert_eq!(&x[STATE_DIM..STATE_DIM + JOINTS], &[0.3; JOINTS]);
    for (k, m) in [2.0f64, 4.0].iter().enumerate() {
        let (c, s) = (x[STATE_DIM + JOINTS + 2 * k], x[STATE_DIM + JOINTS + 2 * k + 1]);
        assert!((f64::from(c) - (m * 0.7).cos()).abs() < 1e-5 && (f64::from(s) - (m * 0.7).sin()).abs() < 1e-5);
    }
    let g = cfg.goal_input(&obs.goal(), 1);
    assert_eq!(g.len(), cfg.goal_width());
    assert!((f64::from(g[4]) - (-4.4f64).cos()).abs() < 1e-5 && (f64::from(g[5]) - (-4.4f64).sin()).abs() < 1e-5);
}

/// Every learner's critic and actor gradients against central differences of its own
/// losses, along a random direction per network (f32 losses, so a directional check is
/// far better conditioned than per-parameter ones).
#[test]
fn update_gradients_match_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    // Every learner, and ViSA and CRL with fine-tuning's behaviour-cloning term.
    let cases = Algo::ALL
        .map(|a| (a, 0.0))
        .into_iter()
        .chain([(Algo::Visa, 0.5), (Algo::CrlCpc, 0.5)])
        .map(|(a, bc)| (a, bc, 0))
        // And the contrastive critics with angle octaves in their inputs.
        .chain([Algo::Visa, Algo::CrlCpc, Algo::CrlNce].map(|a| (a, 0.0, 2)));
    for (algo, bc, octaves) in cases {
        let mut agent = tiny_with_octaves(algo, octaves);
        agent.config.objective.bc = bc;
        let label = format!("{algo} (bc {bc}, octaves {octaves})");
        assert_gradients_match(&mut agent, &mut rng, 2e-3, &label);
    }
}

/// The same checks for every learner sized for Fetch (25-d states, 3-d goals, 4-d
/// actions): no width of the claw's is left in an update.
#[test]
fn update_gradients_match_finite_differences_at_fetch_widths() {
    let mut rng = ChaCha8Rng::seed_from_u64(19);
    for algo in Algo::ALL {
        let mut config = tiny(algo).config;
        config.dims = Dims::FETCH;
        config
            .validate()
            .expect("a Fetch learner without harmonics or symmetry");
        let mut agent = Agent::new(config, 5);
        assert_eq!(agent.actor.inputs(), 28, "{algo}");
        assert_eq!(agent.actor.outputs(), 8, "{algo}");
        assert_gradients_match(&mut agent, &mut rng, 2e-3, &format!("{algo} at Fetch widths"));
    }
    let mut c = LearnerConfig::main_job_on(Algo::Visa, Dims::FETCH);
    assert_eq!((c.networks.angle_octaves, c.sampling.symmetry), (0, false));
    c.networks.angle_octaves = 2;
    assert!(c.validate().is_err(), "harmonics need an angle goal");
    c.networks.angle_octaves = 0;
    c.sampling.symmetry = true;
    assert!(c.validate().is_err(), "the turn symmetry is the claw's");
}

/// Every SaFE reading's gradients, `factorcl`'s CLUB critic and `conditional`'s
/// ψ-only CLUB included, against central differences of the loss each network descends.
#[test]
fn every_safe_reading_has_the_gradient_of_its_loss() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    for safe in SafeObjective::ALL {
        for seed in 0..4 {
            let config = {
                let mut c = tiny_with_octaves(Algo::Visa, 2 * (seed % 2) as usize).config;
                c.objective.safe = safe;
                c.objective.lambda_club = 0.7;
                c
            };
            let mut agent = Agent::new(config, seed);
            let nets = if safe == SafeObjective::FactorCl { 5 } else { 3 };
            assert_eq!(agent.critics.len(), nets, "{safe}");
            let label = format!("visa --safe {safe}, seed {seed}");
            assert_critic_gradients_match(&mut agent, &mut rng, &label);
        }
    }
}

/// [`assert_gradients_match`] for the critics along directions in their output layers
/// alone: the losses are smooth functions of the features, so no ReLU kink lies in the
/// way of the central difference and the check is exact to f32 rounding at any seed. The
/// deeper layers' backward is the shared [`Mlp::backward`], checked above.
fn assert_critic_gradients_match(agent: &mut Agent, rng: &mut ChaCha8Rng, label: &str) {
    let (dims, a) = (agent.config.dims, agent.config.dims.action);
    let batch = Batch::random(6, dims, rng);
    let mut eps = vec![0.0; 2 * 6 * a];
    normals(rng, &mut eps);
    let (e1, e2) = eps.split_at(6 * a);
    agent.gradients(&batch, e1, e2).expect("finite");
    for net in 0..agent.critics.len() {
        let grad = agent.buffers.grads[net].clone();
        let (i, o, _, _) = agent.critics[net].layers().last().expect("a layer");
        let last = grad.len() - (i * o + o);
        let mut d: Vec<f32> = (0..grad.len())
            .map(|k| if k >= last { rng.random_range(-1.0..1.0) } else { 0.0 })
            .collect();
        let norm = d.iter().map(|x| x * x).sum::<f32>().sqrt();
        d.iter_mut().for_each(|x| *x /= norm);
        let analytic: f32 = grad.iter().zip(&d).map(|(g, x)| g * x).sum();
        let h = 5e-3;
        let loss_at = |sign: f32| {
            let mut a = agent.clone();
            for (p, x) in a.critics[net].params.iter_mut().zip(&d) {
                *p += sign * h * x;
            }
            let st = a.gradients(&batch, e1, e2).expect("finite");
            critic_loss_of(&a.config, net, &st)
        };
        let fd = (loss_at(1.0) - loss_at(-1.0)) / (2.0 * h);
        assert!(
            (fd - analytic).abs() < 0.01 * analytic.abs() + 2e-4,
            "{label} critic network {net}: finite difference {fd} vs analytic {analytic}"
        );
    }
}

/// `conditional` refuses a batch whose rows' second augmented states were never drawn
/// (its CLUB would be 0), and changes no weight.
#[test]
fn conditional_refuses_rows_without_a_second_augmented_state() {
    let config = {
        let mut c = tiny(Algo::Visa).config;
        c.objective.safe = SafeObjective::Conditional;
        c
    };
    let mut agent = Agent::new(config, 1);
    let before = agent.clone();
    let mut batch = Batch::random(6, Dims::CLAW, &mut ChaCha8Rng::seed_from_u64(4));
    batch.alt_augmented_goal = batch.augmented_goal.clone();
    let err = agent.update(&batch).unwrap_err();
    assert_eq!(err, UpdateError::NoConditionalNegatives { update: 0 });
    assert!(err.to_string().contains("redraw_augmented"), "{err}");
    assert_eq!((&agent.actor, &agent.critics), (&before.actor, &before.critics));
    // The other readings do not need them.
    let mut boosted = tiny(Algo::Visa);
    assert!(boosted.update(&batch).is_ok());
}

/// The loss that critic network `net` descends: the critic loss, less what a reading
/// keeps away from that network (`conditional`'s CLUB from φ̂), or c_ω's own InfoNCE fit.
fn critic_loss_of(cfg: &LearnerConfig, net: usize, st: &UpdateStats) -> f32 {
    match (cfg.algo, cfg.objective.safe, net) {
        (Algo::Visa, SafeObjective::FactorCl, 3 | 4) => -st.club_fit,
        (Algo::Visa, SafeObjective::Conditional, 2) => st.critic_loss - cfg.objective.lambda_club * st.i_club,
        _ => st.critic_loss,
    }
}

/// Checks every network's analytic gradient of its loss (the actor's and each critic's)
/// along a random direction against a central difference of step `h`.
fn assert_gradients_match(agent: &mut Agent, rng: &mut ChaCha8Rng, h: f32, label: &str) {
    let (dims, a) = (agent.config.dims, agent.config.dims.action);
    let batch = Batch::random(6, dims, rng);
    let mut eps = vec![0.0; 2 * 6 * a];
    normals(rng, &mut eps);
    let (e1, e2) = eps.split_at(6 * a);
    agent.gradients(&batch, e1, e2).expect("finite");
    let nets = agent.critics.len() + 1;
    for net in 0..nets {
        let grad = if net == 0 {
            agent.buffers.actor_grad.clone()
        } else {
            agent.buffers.grads[net - 1].clone()
        };
        let n = grad.len();
        let mut d: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let norm = d.iter().map(|x| x * x).sum::<f32>().sqrt();
        d.iter_mut().for_each(|x| *x /= norm);
        let analytic: f32 = grad.iter().zip(&d).map(|(g, x)| g * x).sum();
        let loss_at = |sign: f32| {
            let mut a = agent.clone();
            let params = if net == 0 {
                &mut a.actor.params
            } else {
                &mut a.critics[net - 1].params
            };
            for (p, x) in params.iter_mut().zip(&d) {
                *p += sign * h * x;
            }
            let st = a.gradients(&batch, e1, e2).expect("finite");
            if net == 0 {
                st.actor_loss
            } else {
                critic_loss_of(&a.config, net - 1, &st)
            }
        };
        let fd = (loss_at(1.0) - loss_at(-1.0)) / (2.0 * h);
        assert!(
            (fd - analytic).abs() < 0.02 * analytic.abs() + 1e-3,
            "{label} network {net}: finite difference {fd} vs analytic {analytic}"
        );
    }
}

/// A critic deeper than the actor (`critic_hidden`): the critics get the extra layer, the
/// actor (the exported policy) keeps its shape, and every gradient still matches.
#[test]
fn critics_can_be_deeper_than_the_actor() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    for algo in [Algo::Visa, Algo::CrlCpc, Algo::CrlNce, Algo::CLearning] {
        let config = {
            let mut c = LearnerConfig::new(algo);
            c.sampling.batch = 6;
            c.networks.hidden = vec![8, 8];
            c.networks.critic_hidden = Some(vec![8, 8, 8]);
            c.networks.repr = 4;
            c
        };
        config.validate().expect("valid");
        let mut agent = Agent::new(config, 5);
        assert_eq!(agent.actor.sizes.len(), 4, "{algo}: input, two hidden, output");
        assert!(!agent.critics.is_empty());
        for c in agent.critics.iter().chain(&agent.targets) {
            assert_eq!(c.sizes.len(), 5, "{algo}: input, three hidden, output");
            assert_eq!(&c.sizes[1..4], &[8, 8, 8]);
        }
        // ViSA's φ here has a ReLU kink within 1e-3 of the point along the drawn direction:
        // the difference is off by 15 % at h = 1e-3 and 38 % at 4e-3, and matches from 5e-4 down.
        assert_gradients_match(&mut agent, &mut rng, 5e-4, &format!("{algo} with a deeper critic"));
    }
    let empty = {
        let mut c = LearnerConfig::new(Algo::Visa);
        c.networks.critic_hidden = Some(vec![]);
        c
    };
    assert!(empty.validate().is_err(), "a critic without hidden layers is refused");
}

/// bf16 products perturb each gradient (measured 0.5–6.5 % of its norm here: bf16 keeps 8
/// bits, and a gradient is a sum with much cancellation) but not its direction; a wrong
/// packing or transpose would be off by ~100 %.
#[test]
fn bf16_gradients_agree_with_f32_ones() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for algo in [Algo::Visa, Algo::CrlCpc, Algo::CrlNce, Algo::CLearning, Algo::Gcbc] {
        let config = {
            let mut c = LearnerConfig::new(algo);
            c.sampling.batch = 64;
            c.networks.hidden = vec![64, 64];
            c.networks.repr = 16;
            c
        };
        let batch = Batch::random(64, Dims::CLAW, &mut rng);
        let mut eps = vec![0.0; 2 * 64 * JOINTS];
        normals(&mut rng, &mut eps);
        let (e1, e2) = eps.split_at(64 * JOINTS);
        let grads = |precision| {
            let mut agent = Agent::new(
                {
                    let mut c = config.clone();
                    c.precision = precision;
                    c
                },
                3,
            );
            agent.gradients(&batch, e1, e2).expect("finite");
            let mut all = vec![agent.buffers.actor_grad.clone()];
            all.extend(agent.buffers.grads[..agent.critics.len()].iter().cloned());
            all
        };
        let (exact, rounded) = (grads(Precision::F32), grads(Precision::Bf16));
        for (net, (g, h)) in exact.iter().zip(&rounded).enumerate() {
            let dot: f64 = g.iter().zip(h).map(|(a, b)| *a as f64 * *b as f64).sum();
            let (ng, nh) = (
                g.iter().map(|a| (*a as f64).powi(2)).sum::<f64>().sqrt(),
                h.iter().map(|a| (*a as f64).powi(2)).sum::<f64>().sqrt(),
            );
            let err: f64 = g
                .iter()
                .zip(h)
                .map(|(a, b)| (*a as f64 - *b as f64).powi(2))
                .sum::<f64>()
                .sqrt();
            assert!(ng > 0.0, "{algo} network {net}: zero gradient");
            assert!(
                err < 0.1 * ng && dot / (ng * nh) > 0.995,
                "{algo} network {net}: bf16 gradient off by {:.2} % (cosine {})",
                100.0 * err / ng,
                dot / (ng * nh)
            );
        }
    }
}

#[test]
fn a_nan_in_the_batch_is_refused_without_touching_the_weights() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for algo in Algo::ALL {
        let mut agent = tiny(algo);
        let before = agent.clone();
        let mut batch = Batch::random(6, Dims::CLAW, &mut rng);
        batch.state[3] = f32::NAN;
        let err = agent.update(&batch).expect_err("NaN must be refused");
        assert!(matches!(err, UpdateError::NonFinite { update: 0, .. }), "{err}");
        assert_eq!(agent.actor, before.actor, "{algo}");
        assert_eq!(agent.critics, before.critics, "{algo}");
        assert!(err.to_string().contains("not finite"), "{err}");
    }
}

#[test]
fn algo_names_round_trip_and_unknown_ones_are_named() {
    for a in Algo::ALL {
        assert_eq!(a.name().parse::<Algo>(), Ok(a));
    }
    let e = "sac".parse::<Algo>().unwrap_err().to_string();
    assert!(e.contains("sac") && e.contains("visa"), "{e}");
}

/// A critics-only update (fine-tuning's `--critic-warmup`) moves every critic and leaves the
/// actor, its optimiser and the temperature exactly where they were; a normal update after it
/// moves the actor again.
#[test]
fn a_critics_only_update_leaves_actor_and_temperature_alone() {
    for algo in [Algo::Visa, Algo::CrlCpc, Algo::CLearning] {
        let mut agent = tiny(algo);
        let batch = Batch::random(6, Dims::CLAW, &mut ChaCha8Rng::seed_from_u64(9));
        let before = agent.clone();
        agent.update_critics(&batch).unwrap();
        assert_eq!(agent.actor, before.actor, "{algo}: the actor moved");
        assert_eq!(agent.actor_opt, before.actor_opt, "{algo}: the actor's Adam stepped");
        assert_eq!(agent.log_alpha, before.log_alpha, "{algo}: α moved");
        for (k, (c, b)) in agent.critics.iter().zip(&before.critics).enumerate() {
            assert_ne!(c.params, b.params, "{algo}: critic {k} did not move");
        }
        assert_eq!(agent.updates(), 1);
        agent.update(&batch).unwrap();
        assert_ne!(agent.actor, before.actor, "{algo}: a normal update must move the actor");
    }
}

/// New learning rates reach the optimisers: the same update from the same state with a ten
/// times smaller actor rate moves the actor's first weight about ten times less (Adam's first
/// step is lr·sign(g)).
#[test]
fn set_learning_rates_scales_the_steps() {
    let batch = Batch::random(6, Dims::CLAW, &mut ChaCha8Rng::seed_from_u64(3));
    let step = |lr: Option<f32>| {
        let mut a = tiny(Algo::CrlCpc);
        let w0 = a.actor.params.clone();
        a.set_learning_rates(lr, None);
        a.update(&batch).unwrap();
        let d: f32 = a.actor.params.iter().zip(&w0).map(|(x, y)| (x - y).abs()).sum();
        (d, a.config.optimiser.lr_actor)
    };
    let (full, lr) = step(None);
    let (small, lr_small) = step(Some(lr / 10.0));
    assert_eq!(lr_small, lr / 10.0);
    let ratio = full / small;
    assert!((9.0..11.0).contains(&ratio), "step ratio {ratio}");
}
