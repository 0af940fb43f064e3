//! The claw's turn symmetry ([`ClawTurn`], the `--symmetry` augmentation) is the model's: each
//! turn maps a scene onto the same scene turned about the valve axis.

use dclaw_sim::model::DClawModel;
use dclaw_sim::sim::{Params, Sim};
use nalgebra::{Rotation3, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use visa_train::replay::ClawTurn;

fn sim(q: [f64; 9], valve: f64) -> Sim {
    let mut s = Sim::new(DClawModel::robel(), Params::default(), 0.0025);
    s.reset(q, valve);
    s
}

/// Which finger of the original scene finger `f` of the turned scene stands for.
fn source_finger(sym: ClawTurn, f: usize) -> usize {
    let tags: [f64; 9] = core::array::from_fn(|i| (i / 3) as f64 + 1.0);
    sym.joints(&tags)[f * 3 + 1] as usize - 1
}

/// Fingertips and spokes of a turned scene sit where the original's do, turned: to a few
/// millimetres (the model's mounting angles are rounded, 0.52 and 2.6 rad for π/6 and 5π/6:
/// up to 4 mm at the fingertips), where a wrong finger order or turning sense puts them
/// centimetres off.
#[test]
fn each_turn_maps_fingertips_and_spokes_onto_the_turned_scene() {
    let mut rng = StdRng::seed_from_u64(7);
    let half = [0.45, 1.0, 1.5];
    let mut worst_tip = 0.0f64;
    for _ in 0..200 {
        let q: [f64; 9] = core::array::from_fn(|i| rng.random_range(-half[i % 3]..half[i % 3]));
        let valve = rng.random_range(-3.1..3.1);
        let here = sim(q, valve);
        for sym in ClawTurn::ALL {
            let m = Rotation3::from_axis_angle(&Vector3::z_axis(), sym.radians()).into_inner();
            let there = sim(sym.joints(&q), sym.valve(valve));
            for f in 0..3 {
                let want = m * here.tips()[source_finger(sym, f)];
                worst_tip = worst_tip.max((there.tips()[f] - want).norm());
            }
            // The spokes as a set: each turned spoke lands on one of the turned scene's.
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
                    "{sym:?}: spoke {j} is {nearest} m from any turned spoke"
                );
            }
        }
    }
    assert!(worst_tip < 4e-3, "fingertips {worst_tip} m from the turned ones");
    // The wrong sense of turn is far off: the check can fail.
    let q: [f64; 9] = [0.3, -0.5, 0.9, -0.2, 0.3, 0.4, 0.05, -0.9, 0.2];
    let turn = ClawTurn::new(1);
    let wrong = Rotation3::from_axis_angle(&Vector3::z_axis(), -turn.radians());
    let (here, there) = (sim(q, 0.0), sim(turn.joints(&q), 0.0));
    assert!((there.tips()[1] - wrong * here.tips()[0]).norm() > 0.02);
}
