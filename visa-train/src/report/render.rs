//! `visa-train render`: a picture of an episode, so that a person can see what the claw does.
//!
//! Top view (looking down the valve axis): the three spokes (grey; the marked one darker),
//! the goal direction (green), the fingertip paths (red, blue, orange; fading from start to
//! end) and their final positions. Beside it, the valve angle (blue) and goal (green) over
//! the episode, with grid lines every π/2 and every second. A GIF shows the top view step by
//! step.

use std::path::Path;

use anyhow::{bail, Context, Result};
use dclaw_sim::{Env, EnvConfig};
use image::{Rgb, RgbImage};
use nalgebra_like::V3;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Minimal 3-vector for recorded positions (the simulator's nalgebra types stay inside it).
mod nalgebra_like {
    /// x, y, z in metres.
    pub type V3 = [f64; 3];
}

/// How actions are chosen.
#[derive(Debug, Clone, Copy)]
pub enum Policy<'p> {
    /// Uniform random actions from a seed.
    Random(u64),
    /// All zeros: the fingers go to mid-range and stay.
    Zero,
    /// An exported model, run deterministically (tanh of the mean) by the runtime's own core.
    Model(&'p visa_runtime::model::Policy<'p>),
}

/// One recorded control step.
#[derive(Debug, Clone)]
pub struct Frame {
    /// Fingertip positions.
    pub tips: [V3; 3],
    /// Spoke segments.
    pub spokes: [(V3, V3); 3],
    /// Valve angle (unwrapped).
    pub valve: f64,
    /// Goal angle.
    pub goal: f64,
}

/// An episode from `seed` under `policy`.
pub fn record(config: EnvConfig, policy: Policy<'_>, seed: u64) -> Vec<Frame> {
    let mut env = Env::new(config);
    let mut obs = env.reset(seed);
    let mut rng = match policy {
        Policy::Random(s) => StdRng::seed_from_u64(s),
        Policy::Zero | Policy::Model(_) => StdRng::seed_from_u64(0),
    };
    let mut scratch = visa_runtime::model::Scratch::default();
    let frame = |env: &Env| {
        let sim = env.sim();
        let tips = sim.tips().map(|t| [t.x, t.y, t.z]);
        let spokes = core::array::from_fn(|k| {
            let (a, b) = sim.spoke(k);
            ([a.x, a.y, a.z], [b.x, b.y, b.z])
        });
        Frame {
            tips,
            spokes,
            valve: sim.valve(),
            goal: env.goal(),
        }
    };
    let mut frames = vec![frame(&env)];
    loop {
        let a: [f32; 9] = match policy {
            Policy::Random(_) => core::array::from_fn(|_| rng.random_range(-1.0..=1.0)),
            Policy::Zero => [0.0; 9],
            Policy::Model(p) => p.act(
                &obs.state,
                &obs.desired_goal,
                &mut scratch,
                visa_runtime::model::Sampling::Deterministic,
            ),
        };
        let r = env.step(&a).expect("tanh actions are in range");
        obs = r.observation;
        frames.push(frame(&env));
        if r.done {
            return frames;
        }
    }
}

pub(crate) const WHITE: Rgb<u8> = Rgb([255, 255, 255]);
pub(crate) const GRID: Rgb<u8> = Rgb([225, 225, 225]);
pub(crate) const AXIS: Rgb<u8> = Rgb([120, 120, 120]);
const SPOKE: Rgb<u8> = Rgb([170, 170, 170]);
const MARK: Rgb<u8> = Rgb([90, 90, 90]);
pub(crate) const GOAL: Rgb<u8> = Rgb([30, 160, 60]);
pub(crate) const VALVE: Rgb<u8> = Rgb([40, 90, 200]);
const FINGERS: [Rgb<u8>; 3] = [Rgb([210, 50, 50]), Rgb([50, 90, 220]), Rgb([235, 150, 30])];

pub(crate) fn blend(img: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>, alpha: f64) {
    if x < 0 || y < 0 || x >= img.width() as i64 || y >= img.height() as i64 {
        return;
    }
    let p = img.get_pixel_mut(x as u32, y as u32);
    for k in 0..3 {
        p.0[k] = (p.0[k] as f64 * (1.0 - alpha) + c.0[k] as f64 * alpha).round() as u8;
    }
}

pub(crate) fn disk(img: &mut RgbImage, cx: f64, cy: f64, r: f64, c: Rgb<u8>, alpha: f64) {
    let (x0, x1) = ((cx - r).floor() as i64, (cx + r).ceil() as i64);
    let (y0, y1) = ((cy - r).floor() as i64, (cy + r).ceil() as i64);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let d = ((x as f64 - cx).powi(2) + (y as f64 - cy).powi(2)).sqrt();
            // Anti-aliased edge.
            let cover = (r + 0.5 - d).clamp(0.0, 1.0);
            if cover > 0.0 {
                blend(img, x, y, c, alpha * cover);
            }
        }
    }
}

pub(crate) fn line(img: &mut RgbImage, a: (f64, f64), b: (f64, f64), width: f64, c: Rgb<u8>, alpha: f64) {
    let len = ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt();
    let n = (len / (width * 0.35).max(0.5)).ceil().max(1.0) as usize;
    for i in 0..=n {
        let t = i as f64 / n as f64;
        disk(img, a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t, width / 2.0, c, alpha);
    }
}

/// Draws the top view of `frames[..=upto]` into `img` at `origin` with side `size` pixels.
fn top_view(img: &mut RgbImage, frames: &[Frame], upto: usize, origin: (f64, f64), size: f64) {
    let scale = size / 0.26; // metres across
    let to_px = |p: &V3| {
        (
            origin.0 + size / 2.0 + p[0] * scale,
            origin.1 + size / 2.0 - p[1] * scale,
        )
    };
    let c = (origin.0 + size / 2.0, origin.1 + size / 2.0);
    // Reach circle of the spokes.
    for i in 0..360 {
        let a = i as f64 / 360.0 * std::f64::consts::TAU;
        disk(
            img,
            c.0 + 0.094 * scale * a.cos(),
            c.1 - 0.094 * scale * a.sin(),
            0.6,
            GRID,
            1.0,
        );
    }
    let f = &frames[upto];
    for (k, (a, b)) in f.spokes.iter().enumerate() {
        line(
            img,
            to_px(a),
            to_px(b),
            0.042 * scale,
            if k == 0 { MARK } else { SPOKE },
            0.9,
        );
    }
    let g = (c.0 + 0.11 * scale * f.goal.cos(), c.1 - 0.11 * scale * f.goal.sin());
    line(img, c, g, 3.0, GOAL, 1.0);
    disk(img, g.0, g.1, 5.0, GOAL, 1.0);
    for (finger, colour) in FINGERS.iter().enumerate() {
        for t in 1..=upto {
            let alpha = 0.25 + 0.75 * t as f64 / upto.max(1) as f64;
            line(
                img,
                to_px(&frames[t - 1].tips[finger]),
                to_px(&frames[t].tips[finger]),
                2.0,
                *colour,
                alpha,
            );
        }
        let p = to_px(&f.tips[finger]);
        disk(img, p.0, p.1, 0.011 * scale, *colour, 0.85);
    }
}

/// Draws the valve angle and the goal over time into the rectangle `(x, y, w, h)`.
fn angle_plot(img: &mut RgbImage, frames: &[Frame], rect: (f64, f64, f64, f64)) {
    let (x, y, w, h) = rect;
    let values: Vec<f64> = frames.iter().flat_map(|f| [f.valve, f.goal]).collect();
    let step = std::f64::consts::FRAC_PI_2;
    let lo = (values.iter().cloned().fold(f64::INFINITY, f64::min) / step).floor() * step;
    let hi = (values.iter().cloned().fold(f64::NEG_INFINITY, f64::max) / step).ceil() * step;
    let (lo, hi) = if hi - lo < step {
        (lo - step, hi + step)
    } else {
        (lo, hi)
    };
    let n = frames.len().max(2) - 1;
    let px = |t: usize, v: f64| (x + w * t as f64 / n as f64, y + h - h * (v - lo) / (hi - lo));
    let mut g = lo;
    while g <= hi + 1e-9 {
        line(
            img,
            px(0, g),
            px(n, g),
            1.0,
            if g.abs() < 1e-9 { AXIS } else { GRID },
            1.0,
        );
        g += step;
    }
    // One vertical line per second (10 control steps).
    for t in (0..=n).step_by(10) {
        line(img, px(t, lo), px(t, hi), 1.0, GRID, 1.0);
    }
    line(img, (x, y + h), (x + w, y + h), 1.5, AXIS, 1.0);
    line(img, (x, y), (x, y + h), 1.5, AXIS, 1.0);
    for t in 1..=n {
        line(
            img,
            px(t - 1, frames[t - 1].goal),
            px(t, frames[t].goal),
            2.5,
            GOAL,
            1.0,
        );
        line(
            img,
            px(t - 1, frames[t - 1].valve),
            px(t, frames[t].valve),
            2.5,
            VALVE,
            1.0,
        );
    }
}

/// Writes a PNG (top view and angle plot) or an animated GIF (top view per step), by extension.
pub fn write(frames: &[Frame], out: &Path) -> Result<()> {
    let last = frames.len() - 1;
    let still = || {
        let mut img = RgbImage::from_pixel(960, 480, WHITE);
        top_view(&mut img, frames, last, (10.0, 10.0), 460.0);
        angle_plot(&mut img, frames, (520.0, 30.0, 420.0, 420.0));
        img
    };
    // 100 ms an action, the claw's control period.
    write_picture(out, still, last, 100, |img, t| {
        top_view(img, frames, t, (0.0, 0.0), 360.0)
    })
}

/// The PNG or GIF writer both renders share: `still()` is the PNG; the GIF has a 360 px frame
/// for each of steps 0..=`last`, drawn by `top`, with a progress bar under it, `delay_ms` apart.
pub(crate) fn write_picture(
    out: &Path,
    still: impl FnOnce() -> RgbImage,
    last: usize,
    delay_ms: u32,
    mut top: impl FnMut(&mut RgbImage, usize),
) -> Result<()> {
    let ext = out.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("png") => still().save(out).with_context(|| format!("write {}", out.display())),
        Some("gif") => {
            let file = std::fs::File::create(out).with_context(|| format!("create {}", out.display()))?;
            let mut enc = image::codecs::gif::GifEncoder::new_with_speed(file, 10);
            enc.set_repeat(image::codecs::gif::Repeat::Infinite)?;
            for t in 0..=last {
                let mut img = RgbImage::from_pixel(360, 380, WHITE);
                top(&mut img, t);
                let done = 360.0 * t as f64 / last.max(1) as f64;
                line(&mut img, (0.0, 372.0), (done, 372.0), 6.0, VALVE, 1.0);
                let rgba = image::DynamicImage::ImageRgb8(img).to_rgba8();
                let frame = image::Frame::from_parts(rgba, 0, 0, image::Delay::from_numer_denom_ms(delay_ms, 1));
                enc.encode_frame(frame)?;
            }
            Ok(())
        }
        _ => bail!("--out must end in .png or .gif, got {}", out.display()),
    }
}
