//! The estimator check of `algorithm.md` and the project page's synthetic study: Gaussians with
//! analytic mutual information, and the estimators of CRL and ViSA trained on them.
//!
//! x ~ N(0, I_d), y = x + σ₁ε₁, z = y + σ₂ε₂. Then I(x; y) = d/2·ln(1 + 1/σ₁²), and since z is
//! y plus independent noise, I(x; y, z) = I(x; y): the truth both estimators aim at.
//! - InfoNCE: critic ψ(x)ᵀφ(y) trained to maximise I_NCE; estimate I_NCE + log B (≤ log B).
//! - Boosted (DEMI, ViSA's J): critic ψ(x)ᵀ(φ(y) + φ̂(y, z)) trained to maximise I_BO alone;
//!   estimate I_BO + log B.
//! - SaFE: the same critic trained with ViSA's whole objective I_BO + I_NCE − λ·I_CLUB (our sign
//!   reading, λ = 1); its I_BO, I_NCE and I_CLUB are reported. Note that I_NCE(L) − I_CLUB(L) =
//!   mean_i(mean_j L_ij − logsumexp_j L_ij) ≤ 0, with its maximum at rows of constant logits:
//!   the objective drives L_va flat, which the study shows.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::gemm::{gemm, Precision::F32};
use crate::losses::{self, Softmax};
use crate::nn::{Adam, Mlp, ParamGrad, Tape};

/// One synthetic problem and its training budget.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MiSetup {
    /// Dimension of x, y, z.
    pub dim: usize,
    /// The true I(x; y), nats.
    pub mi: f64,
    /// I(y; z) as a fraction of I(x; y) (when z is a noisier copy of y).
    pub yz_fraction: f64,
    /// z is a second, independent view of x (z = x + σ₁ε₂) instead of a noisier copy of y:
    /// then I(x; y, z) > I(x; y), and the truth is I(x; y, z).
    pub second_view: bool,
    /// Batch (negatives per row + 1).
    pub batch: usize,
    /// Gradient steps per estimator.
    pub steps: usize,
    /// Hidden widths.
    pub hidden: Vec<usize>,
    /// Representation width.
    pub repr: usize,
    /// Adam learning rate.
    pub lr: f32,
    /// Seed.
    pub seed: u64,
}

impl MiSetup {
    /// The project page's setting at batch 256, with a budget that runs in seconds.
    pub fn new(mi: f64) -> MiSetup {
        MiSetup {
            dim: 10,
            mi,
            yz_fraction: 0.5,
            second_view: false,
            batch: 256,
            steps: 1500,
            hidden: vec![128, 128],
            repr: 32,
            lr: 1e-3,
            seed: 0,
        }
    }

    /// σ₁ for the target I(x; y).
    pub fn sigma_xy(&self) -> f64 {
        // d/2·ln(1 + 1/σ²) = I  ⇒  σ² = 1 / (exp(2I/d) − 1).
        (1.0 / ((2.0 * self.mi / self.dim as f64).exp() - 1.0)).sqrt()
    }

    /// The information the full view (y, z) has about x, nats.
    pub fn truth(&self) -> f64 {
        if self.second_view {
            // Two independent Gaussian views with noise σ₁ each: per dimension ½·ln(1 + 2/σ₁²).
            self.dim as f64 / 2.0 * (1.0 + 2.0 / self.sigma_xy().powi(2)).ln()
        } else {
            self.mi
        }
    }

    /// σ₂ for the target I(y; z) = fraction·I(x; y); Var(y) = 1 + σ₁².
    pub fn sigma_yz(&self) -> f64 {
        let iyz = self.yz_fraction * self.mi;
        let var_y = 1.0 + self.sigma_xy().powi(2);
        (var_y / ((2.0 * iyz / self.dim as f64).exp() - 1.0)).sqrt()
    }
}

/// The estimates, nats.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MiResult {
    /// The analytic I(x; y, z) (= I(x; y) when z is a noisier copy of y).
    pub truth: f64,
    /// The analytic I(x; y), what a critic of y alone can reach.
    pub truth_y: f64,
    /// log B, the ceiling of every InfoNCE-type bound.
    pub log_b: f64,
    /// I_NCE + log B of the InfoNCE critic.
    pub infonce: f64,
    /// I_BO + log B of the boosted critic trained on I_BO alone.
    pub boosted: f64,
    /// I_CLUB(L_va) of the boosted critic (the upper-bound estimator).
    pub club: f64,
    /// I_BO(L_va) + log B of the SaFE-trained critic.
    pub safe_bo: f64,
    /// I_NCE(L_v) + log B of the SaFE-trained critic's φ-only branch.
    pub safe_nce: f64,
    /// I_CLUB(L_va) of the SaFE-trained critic.
    pub safe_club: f64,
}

fn draw(setup: &MiSetup, rng: &mut ChaCha8Rng) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let n = setup.batch * setup.dim;
    let (s1, s2) = (setup.sigma_xy() as f32, setup.sigma_yz() as f32);
    let mut normal = || {
        let u1: f32 = 1.0 - rng.random::<f32>();
        (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * rng.random::<f32>()).cos()
    };
    let x: Vec<f32> = (0..n).map(|_| normal()).collect();
    let y: Vec<f32> = x.iter().map(|v| v + s1 * normal()).collect();
    let z: Vec<f32> = if setup.second_view {
        x.iter().map(|v| v + s1 * normal()).collect()
    } else {
        y.iter().map(|v| v + s2 * normal()).collect()
    };
    (x, y, z)
}

/// What a critic is trained to maximise.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Objective {
    Nce,
    Boosted,
    Safe,
}

struct Critic {
    objective: Objective,
    nets: Vec<Mlp>,
    opts: Vec<Adam>,
    tapes: Vec<Tape>,
}

/// Values of one batch: (I_NCE(L_v), I_BO(L_va), I_CLUB(L_va)); with `train`, also a step.
fn pass(c: &mut Critic, setup: &MiSetup, x: &[f32], y: &[f32], z: &[f32], train: bool) -> (f64, f64, f64) {
    let (b, d, r) = (setup.batch, setup.dim, setup.repr);
    let boosted = c.objective != Objective::Nce;
    let safe = c.objective == Objective::Safe;
    let yz: Vec<f32> = (0..b)
        .flat_map(|i| y[i * d..(i + 1) * d].iter().chain(&z[i * d..(i + 1) * d]).copied())
        .collect();
    let zx = c.nets[0].forward(x, b, &mut c.tapes[0]).to_vec();
    let py = c.nets[1].forward(y, b, &mut c.tapes[1]).to_vec();
    let mut lv = vec![0.0; b * b];
    gemm(F32, b, r, b, 1.0, &zx, false, &py, true, 0.0, &mut lv);
    let mut dlv = vec![0.0; b * b];
    let sm = Softmax::of(&lv, b);
    let nce_scale = if boosted && !safe { 0.0 } else { -1.0 };
    let nce = losses::infonce(&lv, &sm, b, nce_scale, &mut dlv);
    let (mut bo, mut club) = (f32::NAN, f32::NAN);
    let mut dlva = vec![0.0; b * b];
    let mut sum = py.clone();
    if boosted {
        let ph = c.nets[2].forward(&yz, b, &mut c.tapes[2]).to_vec();
        for (s, h) in sum.iter_mut().zip(&ph) {
            *s += h;
        }
        let mut lva = vec![0.0; b * b];
        gemm(F32, b, r, b, 1.0, &zx, false, &sum, true, 0.0, &mut lva);
        let sm = Softmax::of(&lva, b);
        bo = losses::infonce(&lva, &sm, b, -1.0, &mut dlva);
        club = losses::club(&lva, b, if safe { 1.0 } else { 0.0 }, &mut dlva);
    }
    if train {
        // dZ = dL_v·Φ + dL_va·(Φ+Φ̂); dΦ = dL_vᵀZ + dL_vaᵀZ; dΦ̂ = dL_vaᵀZ.
        let mut dz = vec![0.0; b * r];
        let mut dphi = vec![0.0; b * r];
        gemm(F32, b, b, r, 1.0, &dlv, false, &py, false, 0.0, &mut dz);
        gemm(F32, b, b, r, 1.0, &dlv, true, &zx, false, 0.0, &mut dphi);
        let mut grads: Vec<Vec<f32>> = c.nets.iter().map(|n| vec![0.0; n.params.len()]).collect();
        if boosted {
            gemm(F32, b, b, r, 1.0, &dlva, false, &sum, false, 1.0, &mut dz);
            gemm(F32, b, b, r, 1.0, &dlva, true, &zx, false, 1.0, &mut dphi);
            let mut dhat = vec![0.0; b * r];
            gemm(F32, b, b, r, 1.0, &dlva, true, &zx, false, 0.0, &mut dhat);
            c.nets[2].backward(&mut c.tapes[2], &dhat, ParamGrad::Set(&mut grads[2]), None);
        }
        c.nets[0].backward(&mut c.tapes[0], &dz, ParamGrad::Set(&mut grads[0]), None);
        c.nets[1].backward(&mut c.tapes[1], &dphi, ParamGrad::Set(&mut grads[1]), None);
        for ((n, o), g) in c.nets.iter_mut().zip(&mut c.opts).zip(&grads) {
            o.step(&mut n.params, g);
        }
    }
    (nce as f64, bo as f64, club as f64)
}

/// Trains both estimators on fresh batches and reports their estimates on held-out batches.
pub fn run(setup: &MiSetup) -> MiResult {
    let mut rng = ChaCha8Rng::seed_from_u64(setup.seed);
    let widths = |i: usize| {
        let mut w = vec![i];
        w.extend(&setup.hidden);
        w.push(setup.repr);
        w
    };
    let d = setup.dim;
    let mut make = |objective: Objective| {
        let inputs: &[usize] = if objective == Objective::Nce {
            &[d, d]
        } else {
            &[d, d, 2 * d]
        };
        let nets: Vec<Mlp> = inputs.iter().map(|&i| Mlp::new(&widths(i), &mut rng)).collect();
        Critic {
            objective,
            opts: nets.iter().map(|n| Adam::new(n.params.len(), setup.lr)).collect(),
            tapes: nets.iter().map(|_| Tape::default()).collect(),
            nets,
        }
    };
    let mut critics = [make(Objective::Nce), make(Objective::Boosted), make(Objective::Safe)];
    for _ in 0..setup.steps {
        let (x, y, z) = draw(setup, &mut rng);
        for c in &mut critics {
            pass(c, setup, &x, &y, &z, true);
        }
    }
    let log_b = (setup.batch as f64).ln();
    let evals = 20;
    let mut sums = [[0.0; 3]; 3];
    for _ in 0..evals {
        let (x, y, z) = draw(setup, &mut rng);
        for (c, s) in critics.iter_mut().zip(&mut sums) {
            let (n, bo, club) = pass(c, setup, &x, &y, &z, false);
            s[0] += n / evals as f64;
            s[1] += bo / evals as f64;
            s[2] += club / evals as f64;
        }
    }
    MiResult {
        truth: setup.truth(),
        truth_y: setup.mi,
        log_b,
        infonce: sums[0][0] + log_b,
        boosted: sums[1][1] + log_b,
        club: sums[1][2],
        safe_bo: sums[2][1] + log_b,
        safe_nce: sums[2][0] + log_b,
        safe_club: sums[2][2],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_levels_give_the_asked_information() {
        let s = MiSetup::new(4.5);
        let i = s.dim as f64 / 2.0 * (1.0 + 1.0 / s.sigma_xy().powi(2)).ln();
        assert!((i - 4.5).abs() < 1e-9);
        let var_y = 1.0 + s.sigma_xy().powi(2);
        let iyz = s.dim as f64 / 2.0 * (1.0 + var_y / s.sigma_yz().powi(2)).ln();
        assert!((iyz - 2.25).abs() < 1e-9);
    }
}
