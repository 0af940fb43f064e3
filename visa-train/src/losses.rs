//! The contrastive estimators and the tanh-Gaussian policy terms, as pure functions that return
//! a value and its gradient (`../shared/docs/algorithm.md`).
//!
//! Logits are a row-major `B × B` matrix `L[i, j] = ψ_iᵀ φ_j`: row i's positive sits on the
//! diagonal and the other rows' targets are its negatives. Each estimator *adds*
//! `scale · ∂value/∂L` to a gradient buffer, so the objective's terms accumulate into one
//! matrix per critic with their signs and weights.

/// The row-wise softmax of a `b × b` logit matrix, computed once and shared by every term
/// on that matrix (one `exp` per entry).
#[derive(Debug, Clone, Default)]
pub struct Softmax {
    /// logsumexp_j L[i, j].
    pub lse: Vec<f32>,
    /// exp(L[i, j] − lse_i).
    pub p: Vec<f32>,
}

impl Softmax {
    /// The softmax of `l`.
    pub fn of(l: &[f32], b: usize) -> Softmax {
        let mut s = Softmax::default();
        s.compute(l, b);
        s
    }

    /// Recomputes in place for `l`.
    pub fn compute(&mut self, l: &[f32], b: usize) {
        self.lse.clear();
        self.p.resize(b * b, 0.0);
        for (row, p) in l.chunks_exact(b).zip(self.p.chunks_exact_mut(b)) {
            let m = max(row);
            for (x, q) in row.iter().zip(p.iter_mut()) {
                *q = exp_nonpositive(x - m);
            }
            let sum = sum(p);
            let inv = 1.0 / sum;
            for q in p.iter_mut() {
                *q *= inv;
            }
            self.lse.push(m + sum.ln());
        }
    }
}

/// `eˣ` for `x ≤ 0` (a softmax's shifted logits), branch-free so that the row loops vectorise:
/// `x = n·ln 2 + r` with `|r| ≤ ln 2 / 2`, a degree-6 Taylor polynomial in `r` (relative error
/// below 3·10⁻⁷), and `2ⁿ` built in the exponent bits. Below −87 (where `eˣ` leaves the
/// normal floats) it returns `e⁻⁸⁷`, which is 0 next to the row's maximum term, 1.
#[inline(always)]
pub fn exp_nonpositive(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    // ln 2 split so that n·LN2_HI is exact for the |n| ≤ 126 used here.
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // Adding and subtracting 1.5·2²³ rounds to the nearest integer without a libm call.
    const ROUND: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 0.0);
    let shifted = x * LOG2E + ROUND;
    let n = shifted - ROUND;
    let r = x - n * LN2_HI - n * LN2_LO;
    let p = 1.0 + r * (1.0 + r * (0.5 + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    // The integer n sits in the low mantissa bits of `shifted` (an integer-only step, unlike
    // `as i32`, whose saturation does not vectorise): 2ⁿ has exponent bits n + 127.
    let n_bits = shifted.to_bits().wrapping_sub(ROUND.to_bits());
    p * f32::from_bits(n_bits.wrapping_add(127) << 23)
}

/// The largest element, in eight interleaved partial maxima (one dependent chain of `max`
/// would cost its latency per element). NaN elements are skipped, as by [`f32::max`].
fn max(x: &[f32]) -> f32 {
    let mut acc = [f32::NEG_INFINITY; 8];
    let chunks = x.chunks_exact(8);
    let tail = chunks.remainder().iter().copied().fold(f32::NEG_INFINITY, f32::max);
    for c in chunks {
        for (a, v) in acc.iter_mut().zip(c) {
            *a = a.max(*v);
        }
    }
    acc.iter().copied().fold(tail, f32::max)
}

/// A sum in eight interleaved partial sums (vectorises, and is more accurate than one chain).
fn sum(x: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let chunks = x.chunks_exact(8);
    let tail: f32 = chunks.remainder().iter().sum();
    for c in chunks {
        for (a, v) in acc.iter_mut().zip(c) {
            *a += v;
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// InfoNCE lower bound, up to + log B: `mean_i (L[i,i] − logsumexp_j L[i,j])`.
/// Adds `scale · ∂/∂L` to `grad`.
pub fn i_nce(l: &[f32], sm: &Softmax, b: usize, scale: f32, grad: &mut [f32]) -> f32 {
    let k = scale / b as f32;
    let mut value = 0.0;
    for i in 0..b {
        value += l[i * b + i] - sm.lse[i];
        if k != 0.0 {
            for (g, p) in grad[i * b..(i + 1) * b].iter_mut().zip(&sm.p[i * b..(i + 1) * b]) {
                *g -= k * p;
            }
            grad[i * b + i] += k;
        }
    }
    value / b as f32
}

/// CPC's regulariser `mean_i (logsumexp_j L[i,j])²`, which pins the logits' scale.
/// Adds `scale · ∂/∂L` to `grad`.
pub fn lse_squared(sm: &Softmax, b: usize, scale: f32, grad: &mut [f32]) -> f32 {
    let mut value = 0.0;
    for i in 0..b {
        let lse = sm.lse[i];
        value += lse * lse;
        let k = scale * 2.0 * lse / b as f32;
        for (g, p) in grad[i * b..(i + 1) * b].iter_mut().zip(&sm.p[i * b..(i + 1) * b]) {
            *g += k * p;
        }
    }
    value / b as f32
}

/// The NCE-CLUB upper bound `mean_i L[i,i] − mean_{i,j} L[i,j]`. Adds `scale · ∂/∂L`.
pub fn i_club(l: &[f32], b: usize, scale: f32, grad: &mut [f32]) -> f32 {
    let n = b as f32;
    let diag: f32 = (0..b).map(|i| l[i * b + i]).sum::<f32>() / n;
    let all: f32 = l.iter().sum::<f32>() / (n * n);
    if scale == 0.0 {
        return diag - all;
    }
    let off = scale / (n * n);
    for g in grad.iter_mut() {
        *g -= off;
    }
    for i in 0..b {
        grad[i * b + i] += scale / n;
    }
    diag - all
}

/// Binary NCE (CRL's NCE variant): the *negative* mean sigmoid cross-entropy of every entry
/// against the identity, so that larger is better like the other estimators. Adds `scale · ∂/∂L`.
pub fn binary_nce(l: &[f32], b: usize, scale: f32, grad: &mut [f32]) -> f32 {
    let n2 = (b * b) as f32;
    let mut bce = 0.0;
    for i in 0..b {
        for j in 0..b {
            let x = l[i * b + j];
            let y = if i == j { 1.0 } else { 0.0 };
            // softplus(x) − y·x, stably.
            bce += x.max(0.0) - y * x + (-x.abs()).exp().ln_1p();
            let sig = 1.0 / (1.0 + (-x).exp());
            grad[i * b + j] -= scale * (sig - y) / n2;
        }
    }
    -bce / n2
}

/// One `b × b` logit matrix with its row softmax.
#[derive(Debug, Clone, Copy)]
pub struct Logits<'a> {
    /// `L[i, j]`, row-major.
    pub l: &'a [f32],
    /// Its row softmax ([`Softmax::of`]).
    pub sm: &'a Softmax,
    /// Rows (and columns).
    pub b: usize,
}

/// The conditional CLUB of ViSA's `conditional` reading: `mean_i ψ_iᵀ(φ̂_i − φ̂′_i)`, where `hat` holds
/// φ̂(s_v, s_a) of each row and `hat_alt` φ̂(s_v, s_a′) with s_a′ a second draw from
/// p(s_a | s_v) (the same episode and positive), the conditional negative. An estimate of
/// how much ψ depends on s_a beyond s_v (ψᵀφ's share cancels, s_v being the same). Adds
/// `scale · ∂/∂ψ` to `dz` only: φ̂ is trained by I_BO, and ψ alone is asked not to depend on
/// what s_v does not explain. Rows are `r` wide.
pub fn i_club_conditional(z: &[f32], hat: &[f32], hat_alt: &[f32], r: usize, scale: f32, dz: &mut [f32]) -> f32 {
    let b = z.len() / r;
    let k = scale / b as f32;
    let mut value = 0.0;
    for i in 0..b {
        let row = i * r..(i + 1) * r;
        for ((d, zi), (h, h2)) in dz[row.clone()]
            .iter_mut()
            .zip(&z[row.clone()])
            .zip(hat[row.clone()].iter().zip(&hat_alt[row]))
        {
            value += zi * (h - h2);
            *d += k * (h - h2);
        }
    }
    value / b as f32
}

/// The actor's log-std bounds: the runtime's, so collection on the robot samples the
/// distribution that was trained.
pub use visa_runtime::model::{LOG_STD_MAX, LOG_STD_MIN};
const HALF_LOG_2PI: f32 = 0.918_938_5;

/// One reparameterised tanh-Gaussian sample and what its gradients need.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TanhSample {
    /// tanh(μ + σ·ε).
    pub action: f32,
    /// log π of this component.
    pub log_prob: f32,
    /// ∂ log π / ∂μ.
    pub dlogp_dmu: f32,
    /// ∂ log π / ∂(raw log σ), zero where the clip is active.
    pub dlogp_dlogstd: f32,
    /// ∂ action / ∂μ.
    pub da_dmu: f32,
    /// ∂ action / ∂(raw log σ), zero where the clip is active.
    pub da_dlogstd: f32,
}

/// Samples one action component from raw actor outputs `mu`, `log_std` and noise `eps`.
pub fn tanh_gaussian(mu: f32, raw_log_std: f32, eps: f32) -> TanhSample {
    let clipped = !(LOG_STD_MIN..=LOG_STD_MAX).contains(&raw_log_std);
    let log_std = raw_log_std.clamp(LOG_STD_MIN, LOG_STD_MAX);
    let sigma = log_std.exp();
    let a = (mu + sigma * eps).tanh();
    let one_m = 1.0 - a * a;
    // log π = −ε²/2 − log σ − ½log 2π − log(1 − a² + 1e-6).
    let log_prob = -0.5 * eps * eps - log_std - HALF_LOG_2PI - (one_m + 1e-6).ln();
    // ∂/∂u of −log(1 − tanh²u + 1e-6) = 2a(1 − a²)/(1 − a² + 1e-6).
    let dsquash = 2.0 * a * one_m / (one_m + 1e-6);
    let keep = if clipped { 0.0 } else { 1.0 };
    TanhSample {
        action: a,
        log_prob,
        dlogp_dmu: dsquash,
        dlogp_dlogstd: keep * (-1.0 + dsquash * sigma * eps),
        da_dmu: one_m,
        da_dlogstd: keep * one_m * sigma * eps,
    }
}

/// log π(a | μ, σ) of a given action under the tanh-Gaussian, and its gradients with respect
/// to μ and raw log σ (behaviour cloning). Actions are pulled inside (−1, 1) first.
pub fn tanh_gaussian_log_prob(mu: f32, raw_log_std: f32, action: f32) -> (f32, f32, f32) {
    let clipped = !(LOG_STD_MIN..=LOG_STD_MAX).contains(&raw_log_std);
    let log_std = raw_log_std.clamp(LOG_STD_MIN, LOG_STD_MAX);
    let a = action.clamp(-0.999_999, 0.999_999);
    let u = a.atanh();
    let z = (u - mu) * (-log_std).exp();
    let lp = -0.5 * z * z - log_std - HALF_LOG_2PI - (1.0 - a * a + 1e-6).ln();
    let dmu = z * (-log_std).exp();
    let dls = if clipped { 0.0 } else { z * z - 1.0 };
    (lp, dmu, dls)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    type Term = fn(&[f32], usize, f32, &mut [f32]) -> f32;

    #[test]
    fn the_softmax_exponential_is_accurate_over_its_range() {
        let mut worst = 0.0f64;
        for i in 0..=200_000 {
            let x = -87.0 * i as f32 / 200_000.0;
            let want = (x as f64).exp();
            worst = worst.max(((exp_nonpositive(x) as f64 - want) / want).abs());
        }
        assert!(worst < 5e-7, "relative error {worst:e}");
        assert_eq!(exp_nonpositive(0.0), 1.0);
        // Far below the range it stays a tiny positive number, never NaN or garbage.
        let tiny = exp_nonpositive(-1e30);
        assert!(tiny > 0.0 && tiny < 1e-37);
        assert!(exp_nonpositive(f32::NEG_INFINITY) < 1e-37);
    }

    fn check(name: &str, f: Term) {
        let b = 5;
        let mut rng = StdRng::seed_from_u64(7);
        let l: Vec<f32> = (0..b * b).map(|_| rng.random_range(-2.0..2.0)).collect();
        let mut grad = vec![0.0; b * b];
        f(&l, b, 1.0, &mut grad);
        let h = 1e-2;
        for k in 0..b * b {
            let (mut p, mut m) = (l.clone(), l.clone());
            p[k] += h;
            m[k] -= h;
            let mut sink = vec![0.0; b * b];
            let fd = (f(&p, b, 1.0, &mut sink) - f(&m, b, 1.0, &mut sink)) / (2.0 * h);
            assert!((fd - grad[k]).abs() < 1e-3, "{name} entry {k}: fd {fd} vs {}", grad[k]);
        }
    }

    #[test]
    fn estimator_gradients_match_finite_differences() {
        check("i_nce", |l, b, k, g| i_nce(l, &Softmax::of(l, b), b, k, g));
        check("lse_squared", |l, b, k, g| lse_squared(&Softmax::of(l, b), b, k, g));
        check("i_club", i_club);
        check("binary_nce", binary_nce);
    }

    #[test]
    fn infonce_is_bounded_by_log_b_and_club_is_zero_for_constant_logits() {
        let b = 8;
        let mut g = vec![0.0; b * b];
        // A perfect critic: the bound approaches 0 (i.e. log B after the + log B).
        let perfect: Vec<f32> = (0..b * b).map(|k| if k % (b + 1) == 0 { 50.0 } else { 0.0 }).collect();
        assert!(i_nce(&perfect, &Softmax::of(&perfect, b), b, 1.0, &mut g).abs() < 1e-6);
        let flat = vec![3.0; b * b];
        assert!((i_nce(&flat, &Softmax::of(&flat, b), b, 1.0, &mut g) + (b as f32).ln()).abs() < 1e-5);
        assert!(i_club(&flat, b, 1.0, &mut g).abs() < 1e-6);
    }

    #[test]
    fn tanh_gaussian_gradients_match_finite_differences() {
        let h = 1e-3;
        for (mu, ls, eps) in [(0.3, -0.5, 0.7), (-1.2, 0.4, -1.1), (0.0, -3.0, 2.0)] {
            let s = tanh_gaussian(mu, ls, eps);
            let f = |m: f32, l: f32| tanh_gaussian(m, l, eps);
            let fd = |g: fn(&TanhSample) -> f32, dm: f32, dl: f32| {
                (g(&f(mu + dm, ls + dl)) - g(&f(mu - dm, ls - dl))) / (2.0 * h)
            };
            assert!((fd(|s| s.log_prob, h, 0.0) - s.dlogp_dmu).abs() < 2e-2);
            assert!((fd(|s| s.log_prob, 0.0, h) - s.dlogp_dlogstd).abs() < 2e-2);
            assert!((fd(|s| s.action, h, 0.0) - s.da_dmu).abs() < 1e-3);
            assert!((fd(|s| s.action, 0.0, h) - s.da_dlogstd).abs() < 1e-3);
            let (_, dmu, dls) = tanh_gaussian_log_prob(mu, ls, 0.4);
            let lp = |m: f32, l: f32| tanh_gaussian_log_prob(m, l, 0.4).0;
            assert!(((lp(mu + h, ls) - lp(mu - h, ls)) / (2.0 * h) - dmu).abs() < 1e-2);
            assert!(((lp(mu, ls + h) - lp(mu, ls - h)) / (2.0 * h) - dls).abs() < 1e-2);
        }
        // Clipped log-std passes no gradient.
        assert_eq!(tanh_gaussian(0.0, 5.0, 1.0).dlogp_dlogstd, 0.0);
    }
}
