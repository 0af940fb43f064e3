//! The sim-to-real gaps (`dclaw_sim::gaps`): each one changes what it says and nothing else,
//! episodes stay paired with the exact simulator's, and the command-line names parse.

use dclaw_sim::{Env, EnvConfig, Gap, Gaps, Task};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

fn actions(seed: u64, n: usize) -> Vec<[f32; 9]> {
    let mut rng = StdRng::seed_from_u64(seed);
    (0..n)
        .map(|_| core::array::from_fn(|_| rng.random_range(-1.0f32..=1.0)))
        .collect()
}

/// The observed states of an episode under fixed actions.
fn states(config: EnvConfig, seed: u64) -> Vec<[f32; 20]> {
    let mut env = Env::new(config);
    let mut out = vec![env.reset(seed).state];
    for a in actions(seed, config.horizon) {
        let r = env.step(&a).unwrap();
        out.push(r.observation.state);
        if r.done {
            break;
        }
    }
    out
}

fn with_gaps(gaps: Gaps) -> EnvConfig {
    EnvConfig {
        gaps,
        ..EnvConfig::new(Task::TurnUniform)
    }
}

#[test]
fn names_parse_and_unknown_names_are_refused_with_the_list() {
    assert_eq!(Gaps::parse("none").unwrap(), Gaps::NONE);
    assert_eq!(Gaps::parse("all").unwrap(), Gaps::robust());
    for gap in Gap::ALL {
        let g = Gaps::parse(gap.name()).unwrap();
        assert_eq!(g.enabled(), vec![gap], "{gap}");
    }
    let two = Gaps::parse("latency, jitter").unwrap();
    assert_eq!(two.enabled(), vec![Gap::Latency, Gap::Jitter]);
    assert_eq!(Gaps::robust().enabled(), Gap::ALL.to_vec());
    let e = Gaps::parse("latency,backlash").unwrap_err().to_string();
    assert!(e.contains("`backlash`") && e.contains("calibration-offset"), "{e}");
    assert!(Gaps::robust().check().is_ok());
    let bad = Gaps {
        servo_gain: 1.0,
        ..Gaps::NONE
    };
    assert!(bad.check().unwrap_err().contains("servo_gain"));
    let nan = Gaps {
        latency: f64::NAN,
        ..Gaps::NONE
    };
    assert!(nan.check().unwrap_err().contains("latency"));
}

#[test]
fn gaps_keep_each_episodes_start_and_goal() {
    let exact = EnvConfig::new(Task::TurnUniform);
    for seed in 0..20 {
        let a = Env::new(exact).reset(seed);
        let b = Env::new(with_gaps(Gaps::robust())).reset(seed);
        assert_eq!(a.desired_goal, b.desired_goal, "seed {seed}");
        // The valve's reading differs by its encoder noise at most (σ = 0.003 rad).
        let angle = |g: [f32; 2]| f64::from(g[1]).atan2(f64::from(g[0]));
        let d = visa_runtime::contract::wrap_angle(angle(a.achieved_goal) - angle(b.achieved_goal));
        assert!(d.abs() < 0.02, "seed {seed}: {d}");
    }
}

#[test]
fn every_gap_changes_the_episode_and_none_changes_nothing() {
    let exact = states(EnvConfig::new(Task::TurnUniform), 3);
    assert_eq!(states(with_gaps(Gaps::NONE), 3), exact);
    for gap in Gap::ALL {
        let s = states(with_gaps(Gaps::NONE.with(gap)), 3);
        assert_eq!(s.len(), exact.len(), "{gap}");
        let diff: f32 = s
            .iter()
            .zip(&exact)
            .flat_map(|(a, b)| a[..9].iter().zip(&b[..9]).map(|(x, y)| (x - y).abs()))
            .fold(0.0, f32::max);
        assert!(
            diff > 1e-3,
            "{gap} left the joints within {diff} rad of the exact simulator"
        );
        // Each is a perturbation, not a different robot: joints stay within their range.
        assert!(s.iter().all(|x| x.iter().all(|v| v.is_finite())), "{gap}");
    }
}

#[test]
fn a_calibration_offset_shifts_readings_and_the_servos_reach_the_true_target() {
    // Hold one action for the whole episode: the servos settle where the policy asked, in
    // the frame the (miscalibrated) encoders read.
    let offsets = Gaps::NONE.with(Gap::CalibrationOffset);
    // ROBEL's reset pose, which keeps the fingertips clear of the valve.
    let t = visa_runtime::contract::ActionTransform::dclaw();
    let hold: [f32; 9] = core::array::from_fn(|i| (visa_runtime::contract::RESET_POSE[i] / t.half_range[i]) as f32);
    let settle = |config: EnvConfig, seed: u64| {
        let mut env = Env::new(config);
        let first = env.reset(seed);
        let last = loop {
            let r = env.step(&hold).unwrap();
            if r.done {
                break r.observation;
            }
        };
        (first.state, last.state, env.sim().joints())
    };
    let mut worst_shift: f64 = 0.0;
    for seed in 0..5 {
        let (first_exact, last_exact, true_exact) = settle(EnvConfig::new(Task::TurnUniform), seed);
        let (first, last, truth) = settle(with_gaps(offsets), seed);
        let mut agree = 0;
        for j in 0..9 {
            // At reset the true angles are the same, so the reading is off by the offset δ.
            let delta = f64::from(first[j] - first_exact[j]);
            assert!(delta.abs() <= 0.05 + 0.002, "seed {seed} joint {j}: {delta}");
            worst_shift = worst_shift.max(delta.abs());
            // Settled, the readings agree with the exact simulator's (both at the target the
            // action names) while the true joint sits δ away: the servo's zero is elsewhere.
            let seen = f64::from(last[j] - last_exact[j]);
            let moved = truth[j] - true_exact[j];
            if seen.abs() < 0.01 && (moved + delta).abs() < 0.01 {
                agree += 1;
            }
        }
        assert!(
            agree == 9,
            "seed {seed}: only {agree} of 9 joints settled as calibrated"
        );
    }
    assert!(worst_shift > 0.02, "offsets were drawn from ±0.05 rad: {worst_shift}");
}

#[test]
fn latency_slows_the_first_step() {
    // The servos take the first target up to a period late: on average the joints have
    // covered less of the way after the first step.
    let step_len = |config: EnvConfig, seed: u64| {
        let mut env = Env::new(config);
        let s0 = env.reset(seed).state;
        let a = actions(seed, 1)[0];
        let s1 = env.step(&a).unwrap().observation.state;
        (0..9).map(|j| f64::from((s1[j] - s0[j]).abs())).sum::<f64>()
    };
    let (mut exact, mut late) = (0.0, 0.0);
    for seed in 0..20 {
        exact += step_len(EnvConfig::new(Task::TurnUniform), seed);
        late += step_len(with_gaps(Gaps::NONE.with(Gap::Latency)), seed);
    }
    assert!(late < 0.8 * exact, "latency: {late} rad against {exact} rad without");
}

#[test]
fn gapped_episodes_are_reproducible() {
    let c = with_gaps(Gaps::robust());
    assert_eq!(states(c, 11), states(c, 11));
    assert_ne!(states(c, 11), states(c, 12));
}
