//! The JAX peer's ViSA update (critic + actor + entropy, Adam) in burn 0.21 on the Flex CPU
//! backend, same shapes: batch B, MLPs (256, 256), repr 64, obs 20, goal 2, action 9.
use burn::backend::{Autodiff, Flex};
use burn::module::{Module, Param};
use burn::nn::{Linear, LinearConfig};
use burn::optim::{AdamConfig, GradientsParams, Optimizer};
use burn::tensor::{activation::relu, backend::Backend, Distribution, Tensor};
use std::time::Instant;

type B = Autodiff<Flex>;

#[derive(Module, Debug, Clone)]
struct Mlp<Bk: Backend> { a: Linear<Bk>, b: Linear<Bk>, c: Linear<Bk> }
impl<Bk: Backend> Mlp<Bk> {
    fn new(i: usize, o: usize, d: &Bk::Device) -> Self {
        Mlp { a: LinearConfig::new(i, 256).init(d), b: LinearConfig::new(256, 256).init(d), c: LinearConfig::new(256, o).init(d) }
    }
    fn forward(&self, x: Tensor<Bk, 2>) -> Tensor<Bk, 2> { self.c.forward(relu(self.b.forward(relu(self.a.forward(x))))) }
}
#[derive(Module, Debug, Clone)]
struct Nets<Bk: Backend> { psi: Mlp<Bk>, phi: Mlp<Bk>, phihat: Mlp<Bk>, actor: Mlp<Bk>, log_alpha: Param<Tensor<Bk, 1>> }

fn lse(l: Tensor<B, 2>) -> Tensor<B, 1> {
    let m = l.clone().max_dim(1).detach();
    ((l - m.clone()).exp().sum_dim(1).log() + m).squeeze_dim(1)
}
fn diag(l: Tensor<B, 2>, eye: &Tensor<B, 2>) -> Tensor<B, 1> { (l * eye.clone()).sum_dim(1).squeeze_dim(1) }
fn infonce(l: Tensor<B, 2>, eye: &Tensor<B, 2>) -> Tensor<B, 1> { (diag(l.clone(), eye) - lse(l)).mean() }
fn club(l: Tensor<B, 2>, eye: &Tensor<B, 2>) -> Tensor<B, 1> { diag(l.clone(), eye).mean() - l.mean() }

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let bsz: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(256);
    let d = Default::default();
    let (s_, g_, a_, r) = (20, 2, 9, 64);
    let mut nets = Nets::<B> { psi: Mlp::new(s_ + a_, r, &d), phi: Mlp::new(g_, r, &d), phihat: Mlp::new(2 * g_, r, &d), actor: Mlp::new(s_ + g_, 2 * a_, &d), log_alpha: Param::from_tensor(Tensor::zeros([1], &d)) };
    let mut opt = AdamConfig::new().init::<B, Nets<B>>();
    let n = |c: usize, lo: f64, hi: f64| Tensor::<B, 2>::random([bsz, c], Distribution::Uniform(lo, hi), &d);
    let (s, act, gv, ga, g) = (n(s_, -1., 1.), n(a_, -1., 1.), n(g_, -1., 1.), n(g_, -1., 1.), n(g_, -1., 1.));
    let eye = Tensor::<B, 2>::eye(bsz, &d);
    let iters = 100;
    let mut t = Instant::now();
    for it in 0..(10 + iters) {
        if it == 10 { t = Instant::now(); }
        let z = nets.psi.forward(Tensor::cat(vec![s.clone(), act.clone()], 1));
        let phi = nets.phi.forward(gv.clone());
        let lv = z.clone().matmul(phi.clone().transpose());
        let lva = lv.clone() + z.matmul(nets.phihat.forward(Tensor::cat(vec![gv.clone(), ga.clone()], 1)).transpose());
        let lv_lse = lse(lv.clone());
        let critic = -(infonce(lva.clone(), &eye) + infonce(lv, &eye) - club(lva, &eye)) + (lv_lse.clone() * lv_lse).mean() * 0.01;
        let out = nets.actor.forward(Tensor::cat(vec![s.clone(), g.clone()], 1));
        let mu = out.clone().slice([0..bsz, 0..a_]);
        let log_std = out.slice([0..bsz, a_..2 * a_]).clamp(-5.0, 2.0);
        let eps = Tensor::<B, 2>::random([bsz, a_], Distribution::Normal(0.0, 1.0), &d);
        let u = mu + log_std.clone().exp() * eps.clone();
        let api = u.tanh();
        let logp = (eps.clone() * eps * -0.5 - log_std - 0.9189385 - (api.clone() * api.clone() * -1.0 + 1.0 + 1e-6).log()).sum_dim(1);
        let psi_frozen: Mlp<B> = Module::<B>::no_grad(nets.psi.clone());
        let phi_frozen: Mlp<B> = Module::<B>::no_grad(nets.phi.clone());
        let zpi = psi_frozen.forward(Tensor::cat(vec![s.clone(), api], 1));
        let q = (zpi * phi_frozen.forward(g.clone())).sum_dim(1);
        let alpha = nets.log_alpha.val().exp();
        let actor = (logp.clone() * alpha.clone().detach().unsqueeze_dim(1) - q).mean();
        let alpha_loss = alpha * (-logp.detach()).mean();
        let loss = critic + actor + alpha_loss;
        let grads = GradientsParams::from_grads::<B, _>(loss.backward(), &nets);
        nets = opt.step(3e-4, nets, grads);
    }
    let _ = nets.log_alpha.val().into_data();
    println!("burn-flex visa batch {bsz}: {:.1} updates/s", iters as f64 / t.elapsed().as_secs_f64());
}
