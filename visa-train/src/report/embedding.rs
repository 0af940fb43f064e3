//! The paper's Fig. 7: t-SNE of a trained critic's representations along a few episodes.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Exact t-SNE (van der Maaten & Hinton 2008) of a few hundred points: Gaussian affinities at
/// `perplexity`, Student-t in 2-D, gradient descent with momentum and early exaggeration.
#[allow(clippy::needless_range_loop)]
pub fn tsne(points: &[Vec<f64>], perplexity: f64, iterations: usize, seed: u64) -> Vec<[f64; 2]> {
    use rand::Rng;
    let n = points.len();
    let d2 = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>();
    let mut p = vec![0.0; n * n];
    for i in 0..n {
        // Binary search of the precision β for the target entropy log(perplexity).
        let (mut lo, mut hi, mut beta) = (0.0, f64::INFINITY, 1.0);
        let dist: Vec<f64> = (0..n).map(|j| d2(&points[i], &points[j])).collect();
        for _ in 0..60 {
            let mut sum = 0.0;
            let mut h = 0.0;
            for j in 0..n {
                if j != i {
                    let w = (-beta * dist[j]).exp();
                    sum += w;
                    h += beta * dist[j] * w;
                }
            }
            let entropy = if sum > 0.0 { sum.ln() + h / sum } else { 0.0 };
            if (entropy - perplexity.ln()).abs() < 1e-5 {
                break;
            }
            if entropy > perplexity.ln() {
                lo = beta;
                beta = if hi.is_finite() { (beta + hi) / 2.0 } else { beta * 2.0 };
            } else {
                hi = beta;
                beta = (beta + lo) / 2.0;
            }
        }
        let sum: f64 = (0..n).filter(|&j| j != i).map(|j| (-beta * dist[j]).exp()).sum();
        for j in 0..n {
            if j != i && sum > 0.0 {
                p[i * n + j] = (-beta * dist[j]).exp() / sum;
            }
        }
    }
    let mut sym = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..n {
            sym[i * n + j] = ((p[i * n + j] + p[j * n + i]) / (2.0 * n as f64)).max(1e-12);
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut y: Vec<[f64; 2]> = (0..n)
        .map(|_| [rng.random_range(-1e-2..1e-2), rng.random_range(-1e-2..1e-2)])
        .collect();
    let mut vel = vec![[0.0; 2]; n];
    for it in 0..iterations {
        let exaggeration = if it < 100 { 12.0 } else { 1.0 };
        let momentum = if it < 250 { 0.5 } else { 0.8 };
        let mut num = vec![0.0; n * n];
        let mut z = 0.0;
        for i in 0..n {
            for j in 0..n {
                if i != j {
                    let q = 1.0 / (1.0 + (y[i][0] - y[j][0]).powi(2) + (y[i][1] - y[j][1]).powi(2));
                    num[i * n + j] = q;
                    z += q;
                }
            }
        }
        for i in 0..n {
            let mut g = [0.0; 2];
            for j in 0..n {
                if i != j {
                    let q = num[i * n + j] / z;
                    let m = 4.0 * (exaggeration * sym[i * n + j] - q) * num[i * n + j];
                    g[0] += m * (y[i][0] - y[j][0]);
                    g[1] += m * (y[i][1] - y[j][1]);
                }
            }
            for k in 0..2 {
                vel[i][k] = momentum * vel[i][k] - 200.0 * g[k];
            }
        }
        for i in 0..n {
            y[i][0] += vel[i][0];
            y[i][1] += vel[i][1];
        }
    }
    y
}

/// Fig. 7c: ψ(s, a) along deterministic rollouts toward `goals` goals from one start, and
/// φ(g) of those goals, embedded together by t-SNE; points coloured by time step, goals as
/// stars.
pub fn embedding(run_dir: &Path, out: &Path, goals: usize) -> Result<PathBuf> {
    use dclaw_sim::{Env, EnvConfig};
    use image::{Rgb, RgbImage};
    use visa_runtime::contract::JOINTS;
    let ck = crate::run::Checkpoint::load_learner(run_dir)?;
    let agent = &ck.agent;
    if !agent.config.algo.is_contrastive() {
        bail!(
            "the embedding needs a contrastive critic; {} is a {} run",
            run_dir.display(),
            agent.config.algo
        );
    }
    let task = ck.config.task()?;
    let mut feats = Vec::new();
    let mut times = Vec::new();
    let mut goal_feats = Vec::new();
    for k in 0..goals {
        let mut env = Env::new(EnvConfig::new(task));
        let mut obs = env.reset(7);
        // Same start; goal spread around the circle.
        let theta = std::f64::consts::TAU * k as f64 / goals as f64 - std::f64::consts::PI;
        let goal = [theta.cos() as f32, theta.sin() as f32];
        goal_feats.push(
            agent
                .encode_goals(&goal, 1)
                .iter()
                .map(|v| *v as f64)
                .collect::<Vec<_>>(),
        );
        for t in 0..task.episode_len() {
            let (mu, _) = agent.distribution(&obs.state, &goal);
            let a: [f32; JOINTS] = core::array::from_fn(|i| mu[i].tanh());
            feats.push(
                agent
                    .encode_state_actions(&obs.state, &a, 1)
                    .iter()
                    .map(|v| *v as f64)
                    .collect::<Vec<_>>(),
            );
            times.push(t);
            let r = env.step(&a).context("rollout step")?;
            obs = r.observation;
            if r.done {
                break;
            }
        }
    }
    let n_traj = feats.len();
    feats.extend(goal_feats);
    let y = tsne(&feats, 20.0, 600, 0);
    let (w, h) = (720u32, 560u32);
    let mut img = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for p in &y {
        x0 = x0.min(p[0]);
        x1 = x1.max(p[0]);
        y0 = y0.min(p[1]);
        y1 = y1.max(p[1]);
    }
    let sx = |v: f64| 40.0 + (v - x0) / (x1 - x0).max(1e-9) * (w as f64 - 80.0);
    let sy = |v: f64| 50.0 + (v - y0) / (y1 - y0).max(1e-9) * (h as f64 - 100.0);
    let tmax = times.iter().copied().max().unwrap_or(1).max(1) as f64;
    let dot = |img: &mut RgbImage, cx: f64, cy: f64, r: i64, c: Rgb<u8>| {
        for dy in -r..=r {
            for dx in -r..=r {
                if dx * dx + dy * dy <= r * r {
                    let (px, py) = (cx as i64 + dx, cy as i64 + dy);
                    if px >= 0 && py >= 0 && (px as u32) < w && (py as u32) < h {
                        img.put_pixel(px as u32, py as u32, c);
                    }
                }
            }
        }
    };
    for (i, p) in y[..n_traj].iter().enumerate() {
        // Early steps blue, late steps red.
        let f = times[i] as f64 / tmax;
        let c = Rgb([(40.0 + 200.0 * f) as u8, 60, (230.0 - 200.0 * f) as u8]);
        dot(&mut img, sx(p[0]), sy(p[1]), 3, c);
    }
    for p in &y[n_traj..] {
        let (cx, cy) = (sx(p[0]), sy(p[1]));
        for r in [7i64, 5] {
            dot(
                &mut img,
                cx,
                cy,
                r,
                if r == 7 { Rgb([0, 0, 0]) } else { Rgb([250, 210, 0]) },
            );
        }
    }
    crate::report::plot::text(
        &mut img,
        20,
        12,
        "t-SNE of psi(s,a) along rollouts; phi(g) of goals as stars",
        Rgb([30, 30, 30]),
        2,
    );
    crate::report::plot::text(
        &mut img,
        20,
        h as i64 - 24,
        "colour: time step (blue early, red late)",
        Rgb([30, 30, 30]),
        1,
    );
    let path = out.join("embedding.png");
    img.save(&path).with_context(|| format!("write {}", path.display()))?;
    Ok(path)
}
