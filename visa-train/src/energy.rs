//! The contrastive critic's energy: how a state-action representation z = ψ(s, a) and a goal
//! representation g = φ(g) combine into a logit.
//!
//! The paper's critic (CRL and ViSA) uses the inner product zᵀg. JaxGCRL (Bortkiewicz et al.
//! 2024) found the negative L2 distance −‖z − g‖ trains goal-reaching critics better: the
//! logit is then a function of the two representations' distance alone, so "this goal is
//! close to where (s, a) leads" is geometry in ψ-space rather than an alignment whose scale
//! the critic has to learn. On the D'Claw main job it did worse (49 % against 68 %; far goals
//! collapse, `results/main-job/summary.md`), so the paper's product stays the default. Both
//! are pure functions on row-major `b × r` blocks.

use crate::gemm::{gemm, Precision};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// Smoothing inside the square root, so the distance has a gradient where z = g.
const EPS: f32 = 1e-6;

/// The critic's energy function.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Energy {
    /// zᵀg, the paper's.
    #[default]
    Dot,
    /// −√(‖z − g‖² + ε).
    L2,
}

impl Energy {
    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Energy::Dot => "dot",
            Energy::L2 => "l2",
        }
    }

    /// `out[i·b + j] = E(z_i, g_j)`, the `b × b` logits of `b` representations of width `r`.
    pub fn logits(self, precision: Precision, b: usize, r: usize, z: &[f32], g: &[f32], out: &mut [f32]) {
        match self {
            Energy::Dot => gemm(precision, b, r, b, 1.0, z, false, g, true, 0.0, out),
            Energy::L2 => {
                // ‖z‖² + ‖g‖² − 2zᵀg with the product in f32 whatever the update's precision:
                // bf16's 8 bits would swamp the differences of nearby representations, which
                // is where the critic must be precise. (f32's cancellation error is ~1e-7·‖z‖²,
                // far below the distances that matter.)
                gemm(Precision::F32, b, r, b, -2.0, z, false, g, true, 0.0, out);
                let gn: Vec<f32> = g.chunks_exact(r).map(|v| dot(v, v)).collect();
                for (zi, row) in z.chunks_exact(r).zip(out.chunks_exact_mut(b)) {
                    let zn = dot(zi, zi);
                    for (o, gj) in row.iter_mut().zip(&gn) {
                        *o = -((*o + zn + gj).max(0.0) + EPS).sqrt();
                    }
                }
            }
        }
    }

    /// One pair's energy E(z, g).
    pub fn pair(self, z: &[f32], g: &[f32]) -> f32 {
        match self {
            Energy::Dot => z.iter().zip(g).map(|(a, c)| a * c).sum(),
            Energy::L2 => -(squared_distance(z, g) + EPS).sqrt(),
        }
    }

    /// The gradient of the actor's loss term −E(z, g)/n with respect to z, into `dz`, where
    /// `e` = E(z, g) and n is the batch the loss averages over.
    pub fn actor_grad_z(self, z: &[f32], g: &[f32], e: f32, n: f32, dz: &mut [f32]) {
        match self {
            Energy::Dot => {
                for (d, c) in dz.iter_mut().zip(g) {
                    *d = -c / n;
                }
            }
            Energy::L2 => {
                // E = −‖z − g‖, so ∂(−E/n)/∂z = (z − g)/(‖z − g‖·n) = −(z − g)/(E·n).
                let k = -1.0 / (e * n);
                for ((d, a), c) in dz.iter_mut().zip(z).zip(g) {
                    *d = k * (a - c);
                }
            }
        }
    }

    /// Adds `Σ_ij D_ij ∂L_ij/∂z_i` to `dz` and `Σ_ij D_ij ∂L_ij/∂g_j` to `dg`, where
    /// `l = logits(z, g)` and `d` is the objective's gradient on the logits.
    #[allow(clippy::too_many_arguments)]
    pub fn backward(
        self,
        precision: Precision,
        b: usize,
        r: usize,
        z: &[f32],
        g: &[f32],
        l: &[f32],
        d: &[f32],
        dz: &mut [f32],
        dg: &mut [f32],
    ) {
        match self {
            Energy::Dot => {
                gemm(precision, b, b, r, 1.0, d, false, g, false, 1.0, dz);
                gemm(precision, b, b, r, 1.0, d, true, z, false, 1.0, dg);
            }
            Energy::L2 => {
                // ∂L_ij/∂z_i = (z_i − g_j)/L_ij = −∂L_ij/∂g_j. With G = D/L elementwise:
                // dZ += rowsum(G)∘Z − G·Γ and dΓ += colsum(G)∘Γ − Gᵀ·Z, in f32 (see `logits`).
                let w: Vec<f32> = d.iter().zip(l).map(|(a, c)| a / c).collect();
                gemm(Precision::F32, b, b, r, -1.0, &w, false, g, false, 1.0, dz);
                gemm(Precision::F32, b, b, r, -1.0, &w, true, z, false, 1.0, dg);
                let mut col = vec![0f32; b];
                for ((row, zi), dzi) in w.chunks_exact(b).zip(z.chunks_exact(r)).zip(dz.chunks_exact_mut(r)) {
                    let k: f32 = row.iter().sum();
                    for (c, x) in col.iter_mut().zip(row) {
                        *c += x;
                    }
                    for (o, a) in dzi.iter_mut().zip(zi) {
                        *o += k * a;
                    }
                }
                for ((k, gj), dgj) in col.iter().zip(g.chunks_exact(r)).zip(dg.chunks_exact_mut(r)) {
                    for (o, a) in dgj.iter_mut().zip(gj) {
                        *o += k * a;
                    }
                }
            }
        }
    }
}

fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn squared_distance(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

impl fmt::Display for Energy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Energy {
    type Err = String;
    fn from_str(s: &str) -> Result<Energy, String> {
        match s {
            "dot" => Ok(Energy::Dot),
            "l2" => Ok(Energy::L2),
            other => Err(format!("unknown energy `{other}` (expected dot or l2)")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random(n: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
        (0..n).map(|_| rng.random_range(-1.0..1.0)).collect()
    }

    /// Σ D_ij L_ij in f64, the scalar whose gradient `backward` returns.
    fn objective(e: Energy, b: usize, r: usize, z: &[f32], g: &[f32], d: &[f32]) -> f64 {
        let mut l = vec![0.0; b * b];
        e.logits(Precision::F32, b, r, z, g, &mut l);
        l.iter().zip(d).map(|(a, c)| *a as f64 * *c as f64).sum()
    }

    #[test]
    fn backward_matches_finite_differences() {
        let (b, r) = (5, 3);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for e in [Energy::Dot, Energy::L2] {
            let (z, g, d) = (
                random(b * r, &mut rng),
                random(b * r, &mut rng),
                random(b * b, &mut rng),
            );
            let mut l = vec![0.0; b * b];
            e.logits(Precision::F32, b, r, &z, &g, &mut l);
            let (mut dz, mut dg) = (vec![0.0; b * r], vec![0.0; b * r]);
            e.backward(Precision::F32, b, r, &z, &g, &l, &d, &mut dz, &mut dg);
            let h = 1e-3;
            for (which, analytic) in [(0, &dz), (1, &dg)] {
                for k in 0..b * r {
                    let (mut zp, mut gp) = (z.clone(), g.clone());
                    let (mut zm, mut gm) = (z.clone(), g.clone());
                    if which == 0 {
                        zp[k] += h;
                        zm[k] -= h;
                    } else {
                        gp[k] += h;
                        gm[k] -= h;
                    }
                    let fd = (objective(e, b, r, &zp, &gp, &d) - objective(e, b, r, &zm, &gm, &d)) / (2.0 * h as f64);
                    assert!(
                        (fd - analytic[k] as f64).abs() < 2e-3 * (1.0 + fd.abs()),
                        "{e} {} [{k}]: fd {fd} analytic {}",
                        ["dz", "dg"][which],
                        analytic[k]
                    );
                }
            }
        }
    }

    #[test]
    fn pairs_agree_with_the_matrix() {
        let (b, r) = (4, 6);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let (z, g) = (random(b * r, &mut rng), random(b * r, &mut rng));
        for e in [Energy::Dot, Energy::L2] {
            let mut l = vec![0.0; b * b];
            e.logits(Precision::F32, b, r, &z, &g, &mut l);
            for i in 0..b {
                for j in 0..b {
                    let p = e.pair(&z[i * r..(i + 1) * r], &g[j * r..(j + 1) * r]);
                    assert!((p - l[i * b + j]).abs() < 1e-5);
                }
            }
            // The actor's gradient over n rows is −1/n times the matrix backward of a
            // one-hot D.
            let (zi, gj) = (&z[r..2 * r], &g[2 * r..3 * r]);
            let mut pg = vec![0.0; r];
            e.actor_grad_z(zi, gj, e.pair(zi, gj), 4.0, &mut pg);
            let mut d = vec![0.0; b * b];
            d[b + 2] = 1.0;
            let (mut dz, mut dg) = (vec![0.0; b * r], vec![0.0; b * r]);
            e.backward(Precision::F32, b, r, &z, &g, &l, &d, &mut dz, &mut dg);
            for t in 0..r {
                assert!(
                    (-4.0 * pg[t] - dz[r + t]).abs() < 1e-5,
                    "{e}: {} vs {}",
                    pg[t],
                    dz[r + t]
                );
            }
        }
    }

    #[test]
    fn l2_logits_are_the_negative_distance() {
        let z = [3.0, 0.0, 0.0, 0.0];
        let g = [0.0, 4.0, 3.0, 0.0];
        let mut l = [0.0; 4];
        Energy::L2.logits(Precision::F32, 2, 2, &z, &g, &mut l);
        // z_0 = (3, 0), z_1 = (0, 0); g_0 = (0, 4), g_1 = (3, 0).
        let want = [-5.0, 0.0, -4.0, -3.0];
        for (a, w) in l.iter().zip(want) {
            assert!((a - w).abs() < 2e-3, "{l:?}");
        }
        assert_eq!("l2".parse::<Energy>(), Ok(Energy::L2));
        assert!("cosine".parse::<Energy>().unwrap_err().contains("dot or l2"));
    }
}
