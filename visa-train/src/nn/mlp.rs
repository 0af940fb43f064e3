//! Multilayer perceptrons with hand-derived reverse-mode gradients.
//!
//! Every network in CRL and ViSA is the same shape: dense layers, ReLU between them, a linear
//! output. For that one graph a tape of the layer
//! activations is the whole of reverse-mode autodiff, and it lets the update reuse buffers,
//! skip weight gradients where the loss stops them (the actor's pass through the critic) and
//! run independent branches on both cores. The measurements that chose this over burn and
//! candle are in `visa-train/PERF.md`; the gradients are checked against finite differences
//! in this crate's tests.
//!
//! Layout: a batch is row-major `rows × width`; a layer's weights are `inputs × outputs`
//! row-major, so `Y = X·W + b` is one GEMM ([`gemm`], at the tape's [`Precision`]).

use rand::Rng;
use serde::{Deserialize, Serialize};

use super::gemm::{gemm, Precision};

/// A dense ReLU network with a linear output; parameters in one flat vector
/// (layer by layer: `W` then `b`), which keeps Adam and checkpoints trivial.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Mlp {
    /// Widths, input first: `[in, h1, …, out]`.
    pub sizes: Vec<usize>,
    /// All weights and biases.
    pub params: Vec<f32>,
}

/// The activations of one forward pass, kept for the backward pass.
#[derive(Debug, Clone, Default)]
pub struct Tape {
    rows: usize,
    /// `acts[0]` is the input; `acts[l]` the output of layer `l` (after ReLU, linear for the last).
    acts: Vec<Vec<f32>>,
    /// Scratch for the gradient flowing back.
    grad: [Vec<f32>; 2],
    /// The rounding of every product of the passes recorded here.
    pub precision: Precision,
}

impl Tape {
    /// An empty tape whose passes run their products at `precision`.
    pub fn new(precision: Precision) -> Tape {
        Tape {
            precision,
            ..Tape::default()
        }
    }

    /// The network's output of the last forward pass, `rows × out`.
    pub fn output(&self) -> &[f32] {
        self.acts.last().map(Vec::as_slice).unwrap_or(&[])
    }

    /// The input of the last forward pass, for writing it in place before [`Mlp::forward_tape`].
    pub fn input_mut(&mut self, rows: usize, width: usize) -> &mut [f32] {
        if self.acts.is_empty() {
            self.acts.push(Vec::new());
        }
        self.acts[0].resize(rows * width, 0.0);
        &mut self.acts[0]
    }
}

impl Mlp {
    /// Glorot-uniform weights and zero biases.
    pub fn new(sizes: &[usize], rng: &mut impl Rng) -> Mlp {
        let mut params = Vec::with_capacity(Self::count(sizes));
        for w in sizes.windows(2) {
            let (i, o) = (w[0], w[1]);
            let lim = (6.0 / (i + o) as f32).sqrt();
            params.extend((0..i * o).map(|_| rng.random_range(-lim..lim)));
            params.extend(std::iter::repeat_n(0.0, o));
        }
        Mlp {
            sizes: sizes.to_vec(),
            params,
        }
    }

    /// Parameters of a network of these widths.
    pub fn count(sizes: &[usize]) -> usize {
        sizes.windows(2).map(|w| w[0] * w[1] + w[1]).sum()
    }

    /// Input width.
    pub fn inputs(&self) -> usize {
        self.sizes[0]
    }

    /// Output width.
    pub fn outputs(&self) -> usize {
        *self.sizes.last().expect("an MLP has widths")
    }

    /// `(W, b)` of each layer, as slices of `params`.
    pub fn layers(&self) -> impl Iterator<Item = (usize, usize, &[f32], &[f32])> {
        let mut off = 0;
        self.sizes.windows(2).map(move |w| {
            let (i, o) = (w[0], w[1]);
            let wt = &self.params[off..off + i * o];
            let b = &self.params[off + i * o..off + i * o + o];
            off += i * o + o;
            (i, o, wt, b)
        })
    }

    /// Forward pass of `rows` inputs already written with [`Tape::input_mut`].
    pub fn forward_tape<'t>(&self, rows: usize, tape: &'t mut Tape) -> &'t [f32] {
        let layers = self.sizes.len() - 1;
        tape.rows = rows;
        tape.acts.resize_with(layers + 1, Vec::new);
        assert_eq!(tape.acts[0].len(), rows * self.inputs(), "input width");
        for (l, (i, o, w, b)) in self.layers().enumerate() {
            let (prev, next) = tape.acts.split_at_mut(l + 1);
            let x = &prev[l];
            let y = &mut next[0];
            y.resize(rows * o, 0.0);
            gemm(tape.precision, rows, i, o, 1.0, x, false, w, false, 0.0, y);
            let relu = l + 1 < layers;
            // Bias and ReLU in one pass over the product.
            for row in y.chunks_exact_mut(o) {
                for (v, b) in row.iter_mut().zip(b) {
                    let z = *v + b;
                    *v = if relu { z.max(0.0) } else { z };
                }
            }
        }
        tape.output()
    }

    /// Forward pass of `x` (`rows × inputs`), recording the tape.
    pub fn forward<'t>(&self, x: &[f32], rows: usize, tape: &'t mut Tape) -> &'t [f32] {
        tape.input_mut(rows, self.inputs()).copy_from_slice(x);
        self.forward_tape(rows, tape)
    }

    /// Backward pass of the tape's forward pass with output gradient `dy` (`rows × out`).
    ///
    /// Puts the parameter gradient where `grad` says (a loss that stops gradients into this
    /// network passes [`ParamGrad::Skip`] and skips the weight GEMMs), and writes the input
    /// gradient to `dx` when given.
    pub fn backward(&self, tape: &mut Tape, dy: &[f32], mut grad: ParamGrad<'_>, dx: Option<&mut [f32]>) {
        let rows = tape.rows;
        let layers = self.sizes.len() - 1;
        assert_eq!(dy.len(), rows * self.outputs(), "output gradient width");
        let [mut cur, mut prev] = std::mem::take(&mut tape.grad);
        cur.clear();
        cur.extend_from_slice(dy);
        let offsets: Vec<usize> = self
            .sizes
            .windows(2)
            .scan(0, |off, w| {
                let o = *off;
                *off += w[0] * w[1] + w[1];
                Some(o)
            })
            .collect();
        let want_dx = dx.is_some();
        for l in (0..layers).rev() {
            let (i, o) = (self.sizes[l], self.sizes[l + 1]);
            let off = offsets[l];
            let x = &tape.acts[l];
            let (g, add) = match &mut grad {
                ParamGrad::Skip => (None, false),
                ParamGrad::Set(g) => (Some(&mut **g), false),
                ParamGrad::Add(g) => (Some(&mut **g), true),
            };
            let (gw, gb) = match g {
                Some(g) => {
                    let (gw, gb) = g[off..off + i * o + o].split_at_mut(i * o);
                    (Some(gw), Some(gb))
                }
                None => (None, None),
            };
            // `cur` is the gradient at this layer's pre-activation `z + b`, which is also the
            // bias gradient.
            if let Some(gb) = gb {
                if !add {
                    gb.fill(0.0);
                }
                for row in cur.chunks_exact(o) {
                    for (b, d) in gb.iter_mut().zip(row) {
                        *b += d;
                    }
                }
            }
            if let Some(gw) = gw {
                gemm(
                    tape.precision,
                    i,
                    rows,
                    o,
                    1.0,
                    x,
                    true,
                    &cur,
                    false,
                    if add { 1.0 } else { 0.0 },
                    gw,
                );
            }
            if l == 0 && !want_dx {
                break;
            }
            let w = &self.params[off..off + i * o];
            prev.resize(rows * i, 0.0);
            gemm(tape.precision, rows, o, i, 1.0, &cur, false, w, true, 0.0, &mut prev);
            if l > 0 {
                // Through the ReLU that produced this layer's input (branch-free, so it
                // vectorises).
                for (d, a) in prev.iter_mut().zip(x) {
                    let keep = ((*a > 0.0) as u32).wrapping_neg();
                    *d = f32::from_bits(d.to_bits() & keep);
                }
            }
            std::mem::swap(&mut cur, &mut prev);
        }
        if let Some(dx) = dx {
            dx.copy_from_slice(&cur[..rows * self.inputs()]);
        }
        tape.grad = [cur, prev];
    }
}

/// Where [`Mlp::backward`] puts the parameter gradient.
#[derive(Debug)]
pub enum ParamGrad<'a> {
    /// Nowhere: the loss treats the network as fixed (no weight GEMMs).
    Skip,
    /// Overwrites the buffer (every parameter is written, so it needs no zeroing first).
    Set(&'a mut [f32]),
    /// Adds to the buffer, for a second loss term on the same network.
    Add(&'a mut [f32]),
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::SeedableRng;

    /// The loss Σ y·r for a fixed random r: its gradients against central differences in f64
    /// terms (f32 parameters, so the tolerance is relative 1e-2 on a well-scaled step).
    #[test]
    #[allow(clippy::needless_range_loop)]
    fn backward_matches_finite_differences() {
        let mut rng = StdRng::seed_from_u64(2);
        let mut net = Mlp::new(&[4, 6, 5, 3], &mut rng);
        // Nonzero biases, so that the bias gradients are exercised away from zero.
        for p in net.params.iter_mut() {
            if *p == 0.0 {
                *p = rng.random_range(-0.5..0.5);
            }
        }
        let rows = 3;
        let x: Vec<f32> = (0..rows * 4).map(|_| rng.random_range(-1.0..1.0)).collect();
        let r: Vec<f32> = (0..rows * 3).map(|_| rng.random_range(-1.0..1.0)).collect();
        let loss = |n: &Mlp, x: &[f32]| -> f64 {
            let mut t = Tape::default();
            n.forward(x, rows, &mut t)
                .iter()
                .zip(&r)
                .map(|(y, r)| (*y as f64) * (*r as f64))
                .sum()
        };
        let mut tape = Tape::default();
        net.forward(&x, rows, &mut tape);
        let mut grad = vec![0.0; net.params.len()];
        let mut dx = vec![0.0; x.len()];
        net.backward(&mut tape, &r, ParamGrad::Set(&mut grad), Some(&mut dx));
        let h = 1e-3;
        for p in 0..net.params.len() {
            let (mut a, mut b) = (net.clone(), net.clone());
            a.params[p] += h;
            b.params[p] -= h;
            let fd = (loss(&a, &x) - loss(&b, &x)) / (2.0 * h as f64);
            assert!(
                (fd - grad[p] as f64).abs() < 2e-3 * (1.0 + fd.abs()),
                "param {p}: fd {fd} vs {}",
                grad[p]
            );
        }
        for i in 0..x.len() {
            let (mut a, mut b) = (x.clone(), x.clone());
            a[i] += h;
            b[i] -= h;
            let fd = (loss(&net, &a) - loss(&net, &b)) / (2.0 * h as f64);
            assert!((fd - dx[i] as f64).abs() < 2e-3 * (1.0 + fd.abs()), "input {i}");
        }
    }
}
