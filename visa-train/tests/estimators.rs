//! The estimator study of `algorithm.md` at CI scale (`visa_train::report::mi`): three Gaussians with
//! analytic D, J and U, every objective through the trainer's own loss code. What is pinned
//! here is what the study measures at full scale (`results/mi-estimation`):
//! - CRL's InfoNCE reaches D from below and its L_v matches the true PMI up to a row constant;
//! - `ours` flattens the boosted critic (I_BO → 0 after + log K) and leaves L_v CRL's;
//! - `literal` diverges;
//! - `boosted` keeps L_va informative, its I_BO reaches J (above D) and L_v stays CRL's;
//! - no reading's I_NCE(L_v) is above D: none is a tighter estimator of D than InfoNCE.

use visa_train::learners::SafeObjective;
use visa_train::report::mi::{run, MiRow, MiSetup, Objective, Positives};

fn setup(positives: Positives) -> MiSetup {
    MiSetup {
        steps: 1500,
        eval_rows: 2048,
        ..MiSetup::new(positives)
    }
}

fn find(rows: &[MiRow], o: Objective, k: usize) -> MiRow {
    *rows.iter().find(|r| r.objective == o && r.k == k).expect("row")
}

#[test]
fn every_objective_against_the_analytic_informations() {
    let s = setup(Positives::Unbiased);
    let (d, j) = (s.gaussians.d(), s.gaussians.j());
    let rows = run(&s);
    assert_eq!(
        rows.len(),
        2 * Objective::all().len(),
        "every objective at K = 128 and 1024"
    );
    for k in [128, 1024] {
        let crl = find(&rows, Objective::Crl, k);
        assert!((crl.i_nce - d).abs() < 0.12 && crl.i_nce < d + 0.05, "{crl:?} D {d}");
        assert!(crl.pmi_error < 0.6, "{crl:?}");

        let ours = find(&rows, Objective::Safe(SafeObjective::Ours), k);
        assert!(
            ours.lva_row_std < 0.2 && ours.i_bo.abs() < 0.1,
            "ours flattens L_va: {ours:?}"
        );
        assert!(
            (ours.i_nce - crl.i_nce).abs() < 0.05,
            "ours' L_v is CRL's: {ours:?} {crl:?}"
        );
        // The SaFE value under ours' sign never exceeds I_NCE(L_v).
        assert!(ours.safe <= ours.i_nce + 1e-6, "{ours:?}");

        let literal = find(&rows, Objective::Safe(SafeObjective::Literal), k);
        assert!(
            literal.diverged_at.is_some() || literal.max_abs_logit > 1e3,
            "literal diverges: {literal:?}"
        );

        let boosted = find(&rows, Objective::Safe(SafeObjective::Boosted), k);
        assert!(boosted.lva_row_std > 1.0, "boosted keeps L_va informative: {boosted:?}");
        assert!(
            (boosted.i_bo - j).abs() < 0.12 && boosted.i_bo > boosted.i_nce + 0.15,
            "{boosted:?} J {j}"
        );
        assert!((boosted.i_nce - crl.i_nce).abs() < 0.1, "{boosted:?} {crl:?}");
        // L_v learns more slowly with the second head on ψ (0.49 against CRL's 0.28 here at
        // 1,500 steps; 0.36 against 0.34 at the study's 3,000): pinned only as learned.
        assert!(boosted.pmi_error < 0.7, "{boosted:?} {crl:?}");

        for safe in SafeObjective::ALL.into_iter().filter(|s| s.is_sound()) {
            let r = find(&rows, Objective::Safe(safe), k);
            assert!(
                r.diverged_at.is_none() && r.max_abs_logit < 500.0,
                "bounded logits: {r:?}"
            );
            assert!(r.i_nce < d + 0.05, "{safe}'s L_v is no tighter than InfoNCE: {r:?}");
            assert!(r.i_bo < j + 0.05, "I_BO is a lower bound on J: {r:?}");
        }
    }
}

/// With b = 0, z adds nothing about x beyond y (U = 0): the boosted critic then gains
/// nothing over InfoNCE on y.
#[test]
fn without_extra_information_boosting_gains_nothing() {
    let mut s = setup(Positives::Unbiased);
    s.gaussians.b = 0.0;
    s.eval_k = vec![128];
    assert!(s.gaussians.u().abs() < 1e-12);
    let rows = run(&s);
    let boosted = find(&rows, Objective::Safe(SafeObjective::Boosted), 128);
    assert!((boosted.i_bo - boosted.i_nce).abs() < 0.1, "{boosted:?}");
}

/// Positives from the near part of p(y | x) only: every critic's values at the far held-out
/// pairs are off, which is the regime where the paper claims ViSA helps; the study reports by
/// how much (this pins only that the variant measures a real bias).
#[test]
fn near_only_positives_bias_the_far_values() {
    let mut s = setup(Positives::Near);
    s.eval_k = vec![128];
    let rows = run(&s);
    let crl = find(&rows, Objective::Crl, 128);
    let unbiased = {
        let mut u = setup(Positives::Unbiased);
        u.eval_k = vec![128];
        find(&run(&u), Objective::Crl, 128)
    };
    assert!(
        crl.pmi_error_far > unbiased.pmi_error_far + 1.0,
        "{crl:?} vs {unbiased:?}"
    );
}
