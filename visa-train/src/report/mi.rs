//! The estimator study of `../shared/docs/algorithm.md`: three Gaussians with analytic D, J and
//! U, and every objective the trainer has, run through the trainer's own loss code
//! ([`crate::losses`] and the agent's `factorcl` step) on critics that can represent the truth.
//!
//! Per dimension (d of them, independent): x ~ N(0, 1), y = ρx + √(1−ρ²)ε,
//! z = a·y + b·x + 0.5ε′. Then D = I(x; y), J = I(x; (y, z)) and U = J − D follow from the 3×3
//! covariance, and b = 0 makes z a noisy function of y alone, so U = 0.
//!
//! The critics are linear maps of fixed features, chosen so that the true pointwise mutual
//! information is exactly representable: ψ = W[x, 1], φ = W[y, y²], φ̂ = W[y, z, y², z², yz]
//! (the Gaussian log-density ratios are quadratic). So every gap between an estimate and the
//! truth is the objective's, not the network's.
//!
//! The biased-positives variant asks the paper's question: positives are drawn only from the
//! near part of p(y | x) (|ε| ≤ 1 in every dimension, as if only near futures were visited),
//! while evaluation uses unbiased pairs, and the error of L_v's values is measured apart on
//! the far pairs (the hard-to-visit goals).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::learners::visa::{
    club_critic, factorcl_step, safe_boosted, safe_conditional, safe_literal, safe_only_bo, safe_ours, SafeObjective,
};
use crate::losses::{self, Logits, Softmax};
use crate::nn::gemm::{gemm, Precision::F32};
use crate::nn::{Adam, Mlp, ParamGrad, Tape};

/// The three Gaussians.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Gaussians {
    /// Independent dimensions (each x, y, z a scalar per dimension).
    pub dim: usize,
    /// corr(x, y).
    pub rho: f64,
    /// z's weight on y.
    pub a: f64,
    /// z's weight on x (0: U = 0).
    pub b: f64,
}

impl Gaussians {
    /// D ≈ 1.02, J ≈ 1.33 nats: two dimensions, ρ = 0.8, a = b = 0.5.
    pub fn standard() -> Gaussians {
        Gaussians {
            dim: 2,
            rho: 0.8,
            a: 0.5,
            b: 0.5,
        }
    }

    /// The per-dimension covariance of (x, y, z).
    fn cov(&self) -> [[f64; 3]; 3] {
        let (r, a, b) = (self.rho, self.a, self.b);
        let xz = a * r + b;
        let yz = a + b * r;
        let zz = a * a + b * b + 2.0 * a * b * r + 0.25;
        [[1.0, r, xz], [r, 1.0, yz], [xz, yz, zz]]
    }

    /// D = I(x; y), nats.
    pub fn d(&self) -> f64 {
        -0.5 * self.dim as f64 * (1.0 - self.rho * self.rho).ln()
    }

    /// J = I(x; (y, z)) = ½·ln(Var x · det Σ_yz / det Σ) per dimension, nats.
    pub fn j(&self) -> f64 {
        let c = self.cov();
        let det_yz = c[1][1] * c[2][2] - c[1][2] * c[1][2];
        let det = c[0][0] * det_yz - c[0][1] * (c[1][0] * c[2][2] - c[1][2] * c[2][0])
            + c[0][2] * (c[1][0] * c[2][1] - c[1][1] * c[2][0]);
        0.5 * self.dim as f64 * (c[0][0] * det_yz / det).ln()
    }

    /// U = J − D: what z adds about x beyond y.
    pub fn u(&self) -> f64 {
        self.j() - self.d()
    }

    /// The true pointwise MI log p(y | x) / p(y) of one (x, y) pair of `dim` values.
    pub fn pmi(&self, x: &[f32], y: &[f32]) -> f64 {
        let s2 = 1.0 - self.rho * self.rho;
        x.iter()
            .zip(y)
            .map(|(&x, &y)| {
                let (x, y) = (f64::from(x), f64::from(y));
                -0.5 * s2.ln() - (y - self.rho * x).powi(2) / (2.0 * s2) + y * y / 2.0
            })
            .sum()
    }
}

/// Where the positives come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Positives {
    /// p(y | x) itself.
    Unbiased,
    /// p(y | x) restricted to |ε| ≤ [`NEAR`] in every dimension: only the near part is seen.
    Near,
}

impl Positives {
    /// The CSV name.
    pub fn name(self) -> &'static str {
        match self {
            Positives::Unbiased => "unbiased",
            Positives::Near => "near",
        }
    }
}

/// The near region's half-width, in standard deviations of y given x (68 % per dimension).
pub const NEAR: f32 = 1.0;

/// What a critic is trained to maximise: CRL's bound, I_BO alone, or one of ViSA's readings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Objective {
    /// CRL (CPC): I_NCE(L_v) and the logsumexp² term; φ̂ untrained.
    Crl,
    /// I_BO(L_va) alone (`only-augment`).
    BoOnly,
    /// A `--safe` reading.
    Safe(SafeObjective),
}

impl Objective {
    /// Every objective of the study.
    pub fn all() -> Vec<Objective> {
        let mut v = vec![Objective::Crl, Objective::BoOnly];
        v.extend(SafeObjective::ALL.map(Objective::Safe));
        v
    }

    /// The CSV name.
    pub fn name(self) -> String {
        match self {
            Objective::Crl => "crl".into(),
            Objective::BoOnly => "bo-only".into(),
            Objective::Safe(s) => format!("visa-{s}"),
        }
    }
}

/// One study's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MiSetup {
    /// The Gaussians.
    pub gaussians: Gaussians,
    /// Where training positives come from.
    pub positives: Positives,
    /// Training batch B.
    pub batch: usize,
    /// Gradient steps.
    pub steps: usize,
    /// Representation width (at least 2·dim + 1 to represent J's critic).
    pub repr: usize,
    /// Adam learning rate.
    pub lr: f32,
    /// The CPC logsumexp² weight on L_v (the trainer's default).
    pub lse_coef: f32,
    /// λ of the CLUB terms (the trainer's default).
    pub lambda: f32,
    /// Held-out batch sizes K to evaluate at.
    pub eval_k: Vec<usize>,
    /// Held-out rows per K (split into batches of K).
    pub eval_rows: usize,
    /// Seed.
    pub seed: u64,
}

impl MiSetup {
    /// algorithm.md's settings: B = 128, evaluated at K = 128 and 1024.
    pub fn new(positives: Positives) -> MiSetup {
        MiSetup {
            gaussians: Gaussians::standard(),
            positives,
            batch: 128,
            steps: 3000,
            repr: 8,
            lr: 3e-3,
            lse_coef: 0.01,
            lambda: 1.0,
            eval_k: vec![128, 1024],
            eval_rows: 8192,
            seed: 0,
        }
    }
}

/// One objective's figures on held-out data at one K; nats unless said.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MiRow {
    /// The objective.
    pub objective: Objective,
    /// Held-out batch size.
    pub k: usize,
    /// log K, the ceiling of every InfoNCE-type estimate.
    pub log_k: f64,
    /// I_NCE(L_v) + log K: the estimate of D by the critic the actor would use.
    pub i_nce: f64,
    /// I_BO(L_va) + log K: the boosted critic's estimate of J.
    pub i_bo: f64,
    /// I_CLUB(L_va), the NCE-CLUB value of the boosted critic.
    pub i_club: f64,
    /// The SaFE value I_BO + I_NCE − I_CLUB, with one log K: (I_NCE + log K) + (I_BO − I_CLUB).
    pub safe: f64,
    /// Mean over rows of the standard deviation of L_va's row: 0 is a flat boosted critic.
    pub lva_row_std: f64,
    /// Largest |logit| of L_v and L_va: bounded for a sound objective.
    pub max_abs_logit: f64,
    /// RMS error of row-centred L_v against the row-centred true PMI, over all pairs.
    pub pmi_error: f64,
    /// The same error at the positives in the near region (|ε| ≤ [`NEAR`] in every dimension).
    pub pmi_error_near: f64,
    /// The same error at the positives outside it: the hard-to-visit ones.
    pub pmi_error_far: f64,
    /// The update at which training stopped on a non-finite value (`literal` can diverge).
    pub diverged_at: Option<usize>,
}

/// Rows of one draw, `n` pairs: raw values and the critics' features.
struct Draw {
    n: usize,
    x: Vec<f32>,
    y: Vec<f32>,
    /// Whether pair i's ε lies in the near region in every dimension.
    near: Vec<bool>,
    /// [x] (ψ's bias is the constant feature).
    fx: Vec<f32>,
    /// [y, y²].
    fy: Vec<f32>,
    /// [y, z, y², z², yz].
    fyz: Vec<f32>,
    /// The same with z′ ~ p(z | y), the conditional CLUB's negative.
    fyz_alt: Vec<f32>,
}

fn yz_features(y: &[f32], z: &[f32], d: usize) -> Vec<f32> {
    y.chunks_exact(d)
        .zip(z.chunks_exact(d))
        .flat_map(|(y, z)| {
            let mut row = Vec::with_capacity(5 * d);
            row.extend(y);
            row.extend(z);
            row.extend(y.iter().map(|v| v * v));
            row.extend(z.iter().map(|v| v * v));
            row.extend(y.iter().zip(z).map(|(a, b)| a * b));
            row
        })
        .collect()
}

fn draw(g: &Gaussians, positives: Positives, n: usize, rng: &mut ChaCha8Rng) -> Draw {
    let d = g.dim;
    let (rho, s) = (g.rho as f32, (1.0 - g.rho * g.rho).sqrt() as f32);
    let (a, b) = (g.a as f32, g.b as f32);
    let mut normal = || -> f32 { StandardNormal.sample(&mut *rng) };
    let (mut x, mut y, mut z, mut z_alt) = (vec![0.0; n * d], vec![0.0; n * d], vec![0.0; n * d], vec![0.0; n * d]);
    let mut near = vec![true; n];
    for i in 0..n {
        for k in 0..d {
            let xi = normal();
            let eps = loop {
                let e = normal();
                if positives == Positives::Unbiased || e.abs() <= NEAR {
                    break e;
                }
            };
            near[i] &= eps.abs() <= NEAR;
            let yi = rho * xi + s * eps;
            x[i * d + k] = xi;
            y[i * d + k] = yi;
            z[i * d + k] = a * yi + b * xi + 0.5 * normal();
            // z′ | y: x′ ~ p(x | y) = N(ρy, 1 − ρ²), then z′ = a·y + b·x′ + 0.5ε″.
            let x_alt = rho * yi + s * normal();
            z_alt[i * d + k] = a * yi + b * x_alt + 0.5 * normal();
        }
    }
    let fy = y
        .chunks_exact(d)
        .flat_map(|r| r.iter().copied().chain(r.iter().map(|v| v * v)).collect::<Vec<_>>())
        .collect();
    Draw {
        n,
        fx: x.clone(),
        fyz: yz_features(&y, &z, d),
        fyz_alt: yz_features(&y, &z_alt, d),
        fy,
        x,
        y,
        near,
    }
}

/// ψ, φ, φ̂ (and `factorcl`'s c_ω) with their optimisers.
struct Critic {
    objective: Objective,
    /// ψ, φ, φ̂, then g_ω, h_ω for `factorcl`.
    nets: Vec<Mlp>,
    opts: Vec<Adam>,
    tapes: [Tape; 3],
    club_tapes: [Tape; 2],
    hat_alt: Tape,
    diverged_at: Option<usize>,
}

/// One pass's logits (for evaluation) and, with `train`, one step of every network.
struct Pass {
    lv: Vec<f32>,
    lva: Vec<f32>,
}

impl Critic {
    fn new(objective: Objective, g: &Gaussians, setup: &MiSetup, rng: &mut ChaCha8Rng) -> Critic {
        let (d, r) = (g.dim, setup.repr);
        let mut nets = vec![
            Mlp::new(&[d, r], rng),
            Mlp::new(&[2 * d, r], rng),
            Mlp::new(&[5 * d, r], rng),
        ];
        if objective == Objective::Safe(SafeObjective::FactorCl) {
            nets.extend(club_critic(r, rng));
        }
        Critic {
            objective,
            opts: nets.iter().map(|n| Adam::new(n.params.len(), setup.lr)).collect(),
            nets,
            tapes: Default::default(),
            club_tapes: Default::default(),
            hat_alt: Tape::default(),
            diverged_at: None,
        }
    }

    fn pass(&mut self, data: &Draw, setup: &MiSetup, train: bool) -> Pass {
        let (b, r) = (data.n, setup.repr);
        let [t_psi, t_phi, t_hat] = &mut self.tapes;
        let z = self.nets[0].forward(&data.fx, b, t_psi).to_vec();
        let phi = self.nets[1].forward(&data.fy, b, t_phi).to_vec();
        let hat = self.nets[2].forward(&data.fyz, b, t_hat).to_vec();
        let w: Vec<f32> = phi.iter().zip(&hat).map(|(p, h)| p + h).collect();
        let (mut lv, mut lva) = (vec![0.0; b * b], vec![0.0; b * b]);
        gemm(F32, b, r, b, 1.0, &z, false, &phi, true, 0.0, &mut lv);
        gemm(F32, b, r, b, 1.0, &z, false, &w, true, 0.0, &mut lva);
        if !train {
            return Pass { lv, lva };
        }
        let (sm_v, sm_va) = (Softmax::of(&lv, b), Softmax::of(&lva, b));
        let v = Logits { l: &lv, sm: &sm_v, b };
        let va = Logits { l: &lva, sm: &sm_va, b };
        let (mut dlv, mut dlva) = (vec![0.0; b * b], vec![0.0; b * b]);
        let (mut dz_club, mut dw_club) = (vec![0.0; b * r], vec![0.0; b * r]);
        let mut club_grads: Vec<Vec<f32>> = self.nets[3..].iter().map(|n| vec![0.0; n.params.len()]).collect();
        // The trainer's order: the logsumexp² term on L_v first, then the objective.
        losses::lse_squared(&sm_v, b, setup.lse_coef, &mut dlv);
        match self.objective {
            Objective::Crl => {
                losses::i_nce(&lv, &sm_v, b, -1.0, &mut dlv);
            }
            Objective::BoOnly => {
                safe_only_bo(v, va, &mut dlva);
            }
            Objective::Safe(SafeObjective::Ours) => {
                safe_ours(v, va, setup.lambda, &mut dlv, &mut dlva);
            }
            Objective::Safe(SafeObjective::Literal) => {
                safe_literal(v, va, setup.lambda, &mut dlv, &mut dlva);
            }
            Objective::Safe(SafeObjective::Boosted) => {
                safe_boosted(v, va, &mut dlv, &mut dlva);
            }
            Objective::Safe(SafeObjective::FactorCl) => {
                factorcl_step(
                    (F32, setup.lambda),
                    &self.nets[3..5],
                    &mut self.club_tapes,
                    (&z, &w),
                    (v, va),
                    [&mut dlv, &mut dlva],
                    &mut club_grads,
                    (&mut dz_club, &mut dw_club),
                );
            }
            Objective::Safe(SafeObjective::Conditional) => {
                let hat_alt = self.nets[2].forward(&data.fyz_alt, b, &mut self.hat_alt).to_vec();
                safe_conditional(
                    v,
                    va,
                    &z,
                    &hat,
                    &hat_alt,
                    setup.lambda,
                    [&mut dlv, &mut dlva, &mut dz_club],
                );
            }
        }
        // L_v = ZΦᵀ and L_va = Z(Φ + Φ̂)ᵀ: dZ = dL_v·Φ + dL_va·W, dΦ = dL_vᵀZ + dL_vaᵀZ,
        // dΦ̂ = dL_vaᵀZ; the CLUB estimators' feature gradients on top.
        let (mut dz, mut dphi, mut dhat) = (dz_club, vec![0.0; b * r], dw_club);
        gemm(F32, b, b, r, 1.0, &dlv, false, &phi, false, 1.0, &mut dz);
        gemm(F32, b, b, r, 1.0, &dlva, false, &w, false, 1.0, &mut dz);
        gemm(F32, b, b, r, 1.0, &dlv, true, &z, false, 0.0, &mut dphi);
        gemm(F32, b, b, r, 1.0, &dlva, true, &z, false, 1.0, &mut dhat);
        for (p, h) in dphi.iter_mut().zip(&dhat) {
            *p += h;
        }
        let mut grads: Vec<Vec<f32>> = self.nets[..3].iter().map(|n| vec![0.0; n.params.len()]).collect();
        for (k, dy) in [dz, dphi, dhat].iter().enumerate() {
            self.nets[k].backward(&mut self.tapes[k], dy, ParamGrad::Set(&mut grads[k]), None);
        }
        grads.extend(club_grads);
        if grads.iter().flatten().all(|g| g.is_finite()) {
            for ((n, o), g) in self.nets.iter_mut().zip(&mut self.opts).zip(&grads) {
                o.step(&mut n.params, g);
            }
        }
        Pass { lv, lva }
    }
}

fn row_centred(l: &[f32], k: usize) -> Vec<f64> {
    l.chunks_exact(k)
        .flat_map(|row| {
            let m = row.iter().map(|&v| f64::from(v)).sum::<f64>() / k as f64;
            row.iter().map(move |&v| f64::from(v) - m)
        })
        .collect()
}

/// Trains every objective of [`Objective::all`] on the same draws and reports each on the same
/// held-out draws at every K of the setup.
pub fn run(setup: &MiSetup) -> Vec<MiRow> {
    let g = setup.gaussians;
    let mut rng = ChaCha8Rng::seed_from_u64(setup.seed);
    let mut critics: Vec<Critic> = Objective::all()
        .into_iter()
        .map(|o| Critic::new(o, &g, setup, &mut rng))
        .collect();
    for step in 0..setup.steps {
        let data = draw(&g, setup.positives, setup.batch, &mut rng);
        for c in critics.iter_mut().filter(|c| c.diverged_at.is_none()) {
            let p = c.pass(&data, setup, true);
            if !p.lva.iter().chain(&p.lv).all(|v| v.is_finite()) {
                c.diverged_at = Some(step);
            }
        }
    }
    let mut rows = Vec::new();
    for &k in &setup.eval_k {
        let batches = (setup.eval_rows / k).max(1);
        let held: Vec<(Draw, Vec<f64>)> = (0..batches)
            .map(|_| {
                let data = draw(&g, Positives::Unbiased, k, &mut rng);
                let truth = true_pmi_row_centred(&g, &data);
                (data, truth)
            })
            .collect();
        for c in &mut critics {
            rows.push(evaluate(c, &held, setup, k));
        }
    }
    rows
}

/// The row-centred true PMI of every (x_i, y_j) pair of a draw, `n × n`.
fn true_pmi_row_centred(g: &Gaussians, data: &Draw) -> Vec<f64> {
    let (n, d) = (data.n, g.dim);
    let pmi: Vec<f32> = (0..n * n)
        .map(|e| {
            let (i, j) = (e / n, e % n);
            g.pmi(&data.x[i * d..(i + 1) * d], &data.y[j * d..(j + 1) * d]) as f32
        })
        .collect();
    row_centred(&pmi, n)
}

fn evaluate(c: &mut Critic, held: &[(Draw, Vec<f64>)], setup: &MiSetup, k: usize) -> MiRow {
    let n = held.len() as f64;
    let (mut i_nce, mut i_bo, mut i_club, mut spread, mut max_abs) = (0.0, 0.0, 0.0, 0.0, 0.0f64);
    let (mut sq_all, mut sq_near, mut sq_far, mut n_near, mut n_far) = (0.0, 0.0, 0.0, 0usize, 0usize);
    for (data, truth) in held {
        let Pass { lv, lva } = c.pass(data, setup, false);
        let (sm_v, sm_va) = (Softmax::of(&lv, k), Softmax::of(&lva, k));
        i_nce += f64::from(losses::i_nce(&lv, &sm_v, k, 0.0, &mut [])) / n;
        i_bo += f64::from(losses::i_nce(&lva, &sm_va, k, 0.0, &mut [])) / n;
        i_club += f64::from(losses::i_club(&lva, k, 0.0, &mut [])) / n;
        spread += lva
            .chunks_exact(k)
            .map(|row| {
                let m = row.iter().map(|&v| f64::from(v)).sum::<f64>() / k as f64;
                (row.iter().map(|&v| (f64::from(v) - m).powi(2)).sum::<f64>() / k as f64).sqrt()
            })
            .sum::<f64>()
            / (k as f64 * n);
        max_abs = lv.iter().chain(&lva).fold(max_abs, |m, &v| m.max(f64::from(v).abs()));
        let ours = row_centred(&lv, k);
        sq_all += ours.iter().zip(truth).map(|(a, b)| (a - b).powi(2)).sum::<f64>() / (k * k) as f64 / n;
        for i in 0..k {
            let e = (ours[i * k + i] - truth[i * k + i]).powi(2);
            if data.near[i] {
                sq_near += e;
                n_near += 1;
            } else {
                sq_far += e;
                n_far += 1;
            }
        }
    }
    let log_k = (k as f64).ln();
    MiRow {
        objective: c.objective,
        k,
        log_k,
        i_nce: i_nce + log_k,
        i_bo: i_bo + log_k,
        i_club,
        safe: i_nce + log_k + i_bo - i_club,
        lva_row_std: spread,
        max_abs_logit: max_abs,
        pmi_error: sq_all.sqrt(),
        pmi_error_near: (sq_near / n_near.max(1) as f64).sqrt(),
        pmi_error_far: (sq_far / n_far.max(1) as f64).sqrt(),
        diverged_at: c.diverged_at,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_analytic_informations_match_the_covariance() {
        let g = Gaussians::standard();
        // Per dimension: D = −½ ln(1 − 0.64), and Σ has det Σ_yz = 0.34, det Σ = 0.09.
        assert!((g.d() - 2.0 * -0.5 * 0.36f64.ln()).abs() < 1e-12);
        assert!((g.j() - (0.34f64 / 0.09).ln()).abs() < 1e-9, "{}", g.j());
        assert!(g.u() > 0.3);
        // b = 0: z is y plus noise, so it adds nothing about x.
        let chain = Gaussians { b: 0.0, ..g };
        assert!(chain.u().abs() < 1e-12, "{}", chain.u());
    }

    #[test]
    fn the_pmi_averages_to_d_over_the_joint() {
        let g = Gaussians::standard();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let data = draw(&g, Positives::Unbiased, 20_000, &mut rng);
        let d = g.dim;
        let mean: f64 = (0..data.n)
            .map(|i| g.pmi(&data.x[i * d..(i + 1) * d], &data.y[i * d..(i + 1) * d]))
            .sum::<f64>()
            / data.n as f64;
        assert!((mean - g.d()).abs() < 0.03, "E[PMI] {mean} vs D {}", g.d());
    }
}
