//! Adam (Kingma & Ba), the optimiser of every network.

use serde::{Deserialize, Serialize};

/// Adam (Kingma & Ba) over one flat parameter vector, as optax's `adam` (eps outside the root).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Adam {
    /// Learning rate.
    pub lr: f32,
    m: Vec<f32>,
    v: Vec<f32>,
    t: u64,
}

impl Adam {
    /// First-moment decay.
    const B1: f32 = 0.9;
    /// Second-moment decay.
    const B2: f32 = 0.999;
    /// Denominator floor.
    const EPS: f32 = 1e-8;

    /// State for `n` parameters.
    pub fn new(n: usize, lr: f32) -> Adam {
        Adam {
            lr,
            m: vec![0.0; n],
            v: vec![0.0; n],
            t: 0,
        }
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.t
    }

    /// One descent step of `params` along `grad`.
    pub fn step(&mut self, params: &mut [f32], grad: &[f32]) {
        assert_eq!(params.len(), self.m.len(), "Adam state size");
        self.t += 1;
        let c1 = 1.0 - Self::B1.powi(self.t.min(i32::MAX as u64) as i32);
        let c2 = 1.0 - Self::B2.powi(self.t.min(i32::MAX as u64) as i32);
        let lr = self.lr;
        for (((p, g), m), v) in params.iter_mut().zip(grad).zip(&mut self.m).zip(&mut self.v) {
            *m = Self::B1 * *m + (1.0 - Self::B1) * g;
            *v = Self::B2 * *v + (1.0 - Self::B2) * g * g;
            *p -= lr * (*m / c1) / ((*v / c2).sqrt() + Self::EPS);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adam_minimises_a_quadratic() {
        let mut p = vec![3.0f32, -2.0];
        let mut opt = Adam::new(2, 0.1);
        for _ in 0..500 {
            let g: Vec<f32> = p.iter().map(|x| 2.0 * x).collect();
            opt.step(&mut p, &g);
        }
        assert!(p.iter().all(|x| x.abs() < 1e-2), "{p:?}");
        assert_eq!(opt.steps(), 500);
    }
}
