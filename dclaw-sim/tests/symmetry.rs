//! The claw's symmetries ([`ClawSymmetry`], the contract's: three turns, each with or without
//! the mirror, and the valve's spoke shifts) are the model's: the training-time `--symmetry`,
//! `--mirror` and `--spokes` augmentations rely on each mapping a scene onto the same scene
//! turned about the valve axis, or mirrored across the plane through finger 2 and then turned,
//! or with the valve one identical spoke on.

use dclaw_sim::model::DClawModel;
use dclaw_sim::sim::{Params, Sim};
use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use visa_runtime::contract::ClawSymmetry;

fn sim(q: [f64; 9], valve: f64) -> Sim {
    let mut s = Sim::new(DClawModel::robel(), Params::default(), 0.0025);
    s.reset(q, valve);
    s
}

/// The map of world points that goes with `sym`: the mirror y → −y (the plane through finger
/// 2 and the valve's zero spoke), then the turn about the valve axis.
fn world(sym: ClawSymmetry) -> Matrix3<f64> {
    let mirror = if sym.mirrors() {
        Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, 1.0))
    } else {
        Matrix3::identity()
    };
    Rotation3::from_axis_angle(&Vector3::z_axis(), sym.turn_radians()).into_inner() * mirror
}

/// Which finger of the original scene finger `f` of the mapped scene stands for.
fn source_finger(sym: ClawSymmetry, f: usize) -> usize {
    let tags: [f64; 9] = core::array::from_fn(|i| (i / 3) as f64 + 1.0);
    sym.joints(&tags)[f * 3 + 1] as usize - 1
}

/// Fingertips and spokes of a mapped scene sit where the original's do, mapped: to a few
/// millimetres (the model's mounting angles are rounded, 0.52 and 2.6 rad for π/6 and 5π/6:
/// up to 4 mm at the fingertips for the turns, 6 mm for the mirrored turns), where a wrong
/// finger order, turning sense or base-joint sign puts them centimetres off.
#[test]
fn each_claw_symmetry_maps_fingertips_and_spokes_onto_the_mapped_scene() {
    let mut rng = StdRng::seed_from_u64(7);
    let half = [0.45, 1.0, 1.5];
    let mut worst_tip = [0.0f64; 2];
    for _ in 0..200 {
        let q: [f64; 9] = core::array::from_fn(|i| rng.random_range(-half[i % 3]..half[i % 3]));
        let valve = rng.random_range(-3.1..3.1);
        let here = sim(q, valve);
        for sym in ClawSymmetry::ALL {
            let m = world(sym);
            let there = sim(sym.joints(&q), sym.valve(valve));
            for f in 0..3 {
                let want = m * here.tips()[source_finger(sym, f)];
                let worst = &mut worst_tip[sym.mirrors() as usize];
                *worst = worst.max((there.tips()[f] - want).norm());
            }
            // The spokes as a set: each mapped spoke lands on one of the mapped scene's.
            for j in 0..3 {
                let (a, b) = here.spoke(j);
                let (a, b) = (m * a, m * b);
                let nearest = (0..3)
                    .map(|k| {
                        let (c, d) = there.spoke(k);
                        (c - a)
                            .norm()
                            .max((d - b).norm())
                            .min((c - b).norm().max((d - a).norm()))
                    })
                    .fold(f64::INFINITY, f64::min);
                assert!(
                    nearest < 2e-3,
                    "{sym:?}: spoke {j} is {nearest} m from any mapped spoke"
                );
            }
        }
    }
    assert!(
        worst_tip[0] < 4e-3,
        "turns: fingertips {} m from the turned ones",
        worst_tip[0]
    );
    assert!(
        worst_tip[1] < 6e-3,
        "mirrors: fingertips {} m from the mirrored ones",
        worst_tip[1]
    );
    // The wrong sense of turn, and a mirror that keeps the base joints, are far off: the
    // check can fail.
    let q: [f64; 9] = [0.3, -0.5, 0.9, -0.2, 0.3, 0.4, 0.05, -0.9, 0.2];
    let turn = ClawSymmetry::turn(1);
    let wrong = Rotation3::from_axis_angle(&Vector3::z_axis(), -turn.turn_radians());
    let (here, there) = (sim(q, 0.0), sim(turn.joints(&q), 0.0));
    assert!((there.tips()[1] - wrong * here.tips()[0]).norm() > 0.02);
    let mirror = ClawSymmetry::mirror();
    let mut keep_base = mirror.joints(&q);
    for f in 0..3 {
        keep_base[f * 3] = -keep_base[f * 3];
    }
    let there = sim(keep_base, 0.0);
    assert!((there.tips()[0] - world(mirror) * here.tips()[1]).norm() > 0.02);
}

/// The valve's spoke shift ([`ClawSymmetry::with_spokes`]) is a symmetry of the physics, not
/// only of the geometry: with the fingers in the same pose and driven to the same targets for
/// one control step, a valve started one spoke on moves as the original does (to what the
/// model's rounded spoke positions allow: its spokes sit 38.0 and 39.0 mm from the axis),
/// where a valve started half a spoke on, which is not a symmetry, does not.
#[test]
fn a_valve_one_spoke_on_moves_as_the_original() {
    let mut rng = StdRng::seed_from_u64(11);
    let half = [0.45, 1.0, 1.5];
    let spoke = 2.0 * std::f64::consts::PI / 3.0;
    let (mut one, mut half_spoke) = (Vec::new(), Vec::new());
    while one.len() < 100 {
        let q: [f64; 9] = core::array::from_fn(|i| rng.random_range(-half[i % 3]..half[i % 3]));
        let ctrl: [f64; 9] = core::array::from_fn(|i| rng.random_range(-half[i % 3]..half[i % 3]));
        let valve = rng.random_range(-3.1..3.1);
        let moved = |start: f64| {
            let mut s = sim(q, start);
            s.set_ctrl(ctrl);
            for _ in 0..40 {
                s.step();
            }
            s.valve() - start
        };
        let reference = moved(valve);
        // Only steps in which the fingers turn the valve say anything.
        if reference.abs() < 0.02 {
            continue;
        }
        one.push((moved(valve + spoke) - reference).abs());
        half_spoke.push((moved(valve + spoke / 2.0) - reference).abs());
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (m1, mh) = (median(&mut one), median(&mut half_spoke));
    // Measured: 3.0 mrad against 139 mrad in the median (the turns' probe gives 2.5–3.4 mrad);
    // the worst single step differs by up to about 0.1 rad in hard contact, for the turns too.
    assert!(
        m1 < 0.01,
        "one spoke on: the valve moves {m1} rad differently in the median"
    );
    assert!(
        mh > 0.05 && mh > 10.0 * m1,
        "half a spoke on: {mh} rad, not far from one spoke's {m1}"
    );
}
