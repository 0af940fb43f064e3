//! The estimator check of `algorithm.md` on Gaussians with analytic mutual information:
//! InfoNCE stays below log B and below the truth; the boosted estimate I_BO (critic
//! ψ(x)ᵀ(φ(y) + φ̂(y, z)), y the subview) comes closer to the truth than InfoNCE alone when the
//! extra view carries information; and the SaFE objective's behaviour is pinned.
//!
//! Measured here (batch 256, d = 10): with z a noisier copy of y (algorithm.md's chain
//! x → y → z) the truth I(x; y, z) equals I(x; y) and I_BO and I_NCE agree to within a few
//! thousandths of a nat, either one ahead depending on the budget, so that case asserts only
//! that boosting loses nothing. With z a second view of x, I_BO closes most of the gap to
//! I(x; y, z) that I_NCE on y alone cannot.

use visa_train::mi::{run, MiSetup};

#[test]
fn infonce_is_a_lower_bound_and_boosting_with_a_subview_comes_closer() {
    // algorithm.md's chain.
    let chain = run(&MiSetup {
        steps: 800,
        ..MiSetup::new(3.5)
    });
    let r = &chain;
    assert!(r.infonce < r.log_b && r.infonce < r.truth, "{r:?}");
    assert!(r.infonce > 0.7 * r.truth, "the InfoNCE critic learned: {r:?}");
    assert!(r.boosted < r.log_b && r.boosted > r.infonce - 0.05, "{r:?}");
    assert!(r.club > r.truth, "CLUB is an upper-bound estimator: {r:?}");
    // The SaFE objective keeps the φ branch a CRL critic and flattens the boosted one, since
    // I_NCE(L) − I_CLUB(L) = mean_i(mean_j L_ij − logsumexp_j L_ij) peaks at constant rows.
    assert!((r.safe_nce - r.infonce).abs() < 0.3, "{r:?}");
    assert!(r.safe_bo < 0.5 && r.safe_club.abs() < 0.5, "{r:?}");

    // A second view: the subview y alone cannot reach I(x; y, z).
    let views = run(&MiSetup {
        steps: 800,
        second_view: true,
        ..MiSetup::new(2.5)
    });
    let r = &views;
    assert!(r.truth > r.truth_y + 1.0, "{r:?}");
    assert!(r.infonce < r.truth_y, "{r:?}");
    assert!(r.boosted > r.infonce + 0.5, "{r:?}");
    assert!((r.boosted - r.truth).abs() < (r.infonce - r.truth).abs(), "{r:?}");
}
