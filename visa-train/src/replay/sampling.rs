//! Where a row's augmented state comes from: the six laws of the paper's Fig. 6, and the
//! truncated geometric law of the positive (`../shared/docs/algorithm.md`).

use rand::Rng;
use serde::{Deserialize, Serialize};

/// How the augmented state s_a = s_{v+k} is drawn relative to the positive s_v.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Augmentation {
    /// The paper's "Strong Unbias": P(k) ∝ 1 − (1−γ)γ^(k−1), k ≥ 1, truncated at the end.
    Strong,
    /// "Weak Unbias": geometric over the future of s_v with the visited-state γ.
    Weak,
    /// "Middle Unbias": geometric with a wider spread, γ′ = 0.995.
    Middle,
    /// "Random Time": uniform over the whole episode, past states included.
    RandomTime,
    /// "Random Goal": a random state of another episode.
    RandomGoal,
    /// "Only Augment": Strong Unbias samples (the objective differs, not the sampling).
    OnlyAugment,
}

impl Augmentation {
    /// Every distribution, in `--aug` order.
    pub const ALL: [Augmentation; 6] = [
        Augmentation::Strong,
        Augmentation::Weak,
        Augmentation::Middle,
        Augmentation::RandomTime,
        Augmentation::RandomGoal,
        Augmentation::OnlyAugment,
    ];

    /// The command-line names (`--aug`).
    pub const NAMES: [&'static str; 6] = ["strong", "weak", "middle", "random-time", "random-goal", "only-augment"];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        Self::NAMES[self as usize]
    }

    /// Parses a `--aug` name.
    pub fn from_name(name: &str) -> Option<Augmentation> {
        match name {
            "strong" => Some(Augmentation::Strong),
            "weak" => Some(Augmentation::Weak),
            "middle" => Some(Augmentation::Middle),
            "random-time" => Some(Augmentation::RandomTime),
            "random-goal" => Some(Augmentation::RandomGoal),
            "only-augment" => Some(Augmentation::OnlyAugment),
            _ => None,
        }
    }
}

/// Draws k ∈ [1, max] with P(k) ∝ γ^(k−1) (inverse CDF of the truncated geometric).
pub fn truncated_geometric(rng: &mut impl Rng, gamma: f64, max: usize) -> usize {
    debug_assert!(max >= 1);
    if max == 1 || gamma <= 0.0 {
        return 1;
    }
    if gamma >= 1.0 {
        return rng.random_range(1..=max);
    }
    let u: f64 = rng.random();
    let mass = 1.0 - gamma.powi(max as i32);
    let k = 1.0 + ((1.0 - u * mass).ln() / gamma.ln()).floor();
    (k as usize).clamp(1, max)
}

/// Draws k ∈ [1, max] with P(k) ∝ 1 − (1−γ)γ^(k−1) (Strong Unbias): close to uniform, favouring
/// late states.
pub fn strong_unbias(rng: &mut impl Rng, gamma: f64, max: usize) -> usize {
    let w = |k: usize| 1.0 - (1.0 - gamma) * gamma.powi(k as i32 - 1);
    let total: f64 = (1..=max).map(w).sum();
    let mut u = rng.random::<f64>() * total;
    for k in 1..=max {
        u -= w(k);
        if u <= 0.0 {
            return k;
        }
    }
    max
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::SeedableRng;

    fn histogram(draws: impl Iterator<Item = usize>, max: usize) -> Vec<f64> {
        let mut h = vec![0.0; max + 1];
        let mut n = 0.0;
        for k in draws {
            h[k] += 1.0;
            n += 1.0;
        }
        h.iter().map(|c| c / n).collect()
    }

    #[test]
    fn geometric_matches_its_law() {
        let mut rng = StdRng::seed_from_u64(1);
        let (gamma, max) = (0.9, 12);
        let h = histogram((0..200_000).map(|_| truncated_geometric(&mut rng, gamma, max)), max);
        let z: f64 = (1..=max).map(|k| gamma.powi(k as i32 - 1)).sum();
        for (k, hk) in h.iter().enumerate().skip(1) {
            let p = gamma.powi(k as i32 - 1) / z;
            assert!((hk - p).abs() < 0.005, "k={k}: {hk} vs {p}");
        }
        assert_eq!(h[0], 0.0);
        assert_eq!(truncated_geometric(&mut rng, 0.99, 1), 1);
    }

    #[test]
    fn strong_unbias_matches_its_law() {
        let mut rng = StdRng::seed_from_u64(2);
        let (gamma, max) = (0.5, 6);
        let h = histogram((0..200_000).map(|_| strong_unbias(&mut rng, gamma, max)), max);
        let w = |k: usize| 1.0 - (1.0 - gamma) * gamma.powi(k as i32 - 1);
        let z: f64 = (1..=max).map(w).sum();
        for (k, hk) in h.iter().enumerate().skip(1) {
            assert!((hk - w(k) / z).abs() < 0.005, "k={k}");
        }
        // Late states are favoured.
        assert!(h[max] > h[1]);
    }
}
