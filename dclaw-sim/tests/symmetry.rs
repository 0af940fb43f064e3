//! The valve's spoke symmetry is the model's: a valve one identical spoke on moves as the
//! original under the same finger motion. (The claw's turn symmetry, a training augmentation,
//! is checked against this simulator in `visa-train/tests/symmetry.rs`.)

use dclaw_sim::model::DClawModel;
use dclaw_sim::sim::{Params, Sim};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

fn sim(q: [f64; 9], valve: f64) -> Sim {
    let mut s = Sim::new(DClawModel::robel(), Params::default(), 0.0025);
    s.reset(q, valve);
    s
}

/// The valve's three spokes are identical, and a shift by one is a symmetry of the physics, not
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
