//! `visa-train render --task fetch-…`: a picture of a Fetch episode in our plant.
//!
//! Top view of the table (x away from the robot, to the right; y to the left, up): the goal's
//! 5 cm success zone (green), the Hard variants' corridor (Push Hard, pale yellow), the
//! block's path (blue, fading in) and its square at the end (its start outlined), the grip's
//! path (grey). Beside it, heights over the episode: the block (blue), the grip (grey), the
//! goal (green), the table top, and Pick & Place Hard's carrying band (pale yellow). A GIF
//! shows the top view step by step.

use std::path::Path;

use anyhow::Result;
use fetch_sim::scripted::{Script, Scripted};
use fetch_sim::task::{BAND_HALF_HEIGHT, CARRY_HEIGHT, CORRIDOR_HALF_WIDTH, DISTANCE_THRESHOLD};
use fetch_sim::{FetchEnv, FetchTask};
use image::{Rgb, RgbImage};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use super::plot::{text, text_width};
use super::render::{blend, disk, line, write_picture, AXIS, GOAL, GRID, VALVE, WHITE};

/// How a Fetch episode's actions are chosen.
#[derive(Debug, Clone, Copy)]
pub enum FetchPolicy<'a> {
    /// A trained run's deterministic policy, tanh(μ(s, g)).
    Agent(&'a crate::learners::Agent),
    /// Uniform random actions (the gripper command too) from a seed.
    Random(u64),
    /// All zeros: the grip holds still.
    Zero,
    /// `scripts/fetch_traces.py`'s pusher or picker, without noise.
    Scripted(Script),
}

/// One recorded step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FetchFrame {
    /// The grip site, m.
    pub grip: [f64; 3],
    /// The block's centre, m.
    pub block: [f64; 3],
    /// The block's turn about the vertical, rad.
    pub yaw: f64,
}

/// A recorded episode.
#[derive(Debug, Clone, PartialEq)]
pub struct FetchEpisode {
    /// The task.
    pub task: FetchTask,
    /// The goal, m.
    pub goal: [f64; 3],
    /// The reset state and the state after each action.
    pub frames: Vec<FetchFrame>,
    /// Whether it ended a success (at the goal, no Hard rule broken).
    pub success: bool,
}

/// An episode of `task` reset from `seed` under `policy`.
pub fn record(task: FetchTask, policy: FetchPolicy<'_>, seed: u64) -> FetchEpisode {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut env = FetchEnv::new(task, &mut rng);
    let mut acting = StdRng::seed_from_u64(match policy {
        FetchPolicy::Random(s) => s,
        _ => 0,
    });
    let mut script = match policy {
        FetchPolicy::Scripted(s) => Some(Scripted::new(s)),
        _ => None,
    };
    let frame = |env: &FetchEnv| {
        let p = env.plant();
        FetchFrame {
            grip: p.grip.pos,
            block: p.block.pos,
            yaw: p.block.yaw,
        }
    };
    let mut frames = vec![frame(&env)];
    let mut obs = env.observation();
    loop {
        let a = match (policy, &mut script) {
            (FetchPolicy::Scripted(_), Some(s)) => s.act(&obs, env.goal()),
            (FetchPolicy::Random(_), _) => core::array::from_fn(|_| acting.random_range(-1.0..=1.0)),
            (FetchPolicy::Agent(agent), _) => {
                let state: Vec<f32> = obs.iter().map(|&x| x as f32).collect();
                let goal: Vec<f32> = env.goal().iter().map(|&x| x as f32).collect();
                let a = agent.mean_action(&state, &goal);
                core::array::from_fn(|k| f64::from(a[k]))
            }
            _ => [0.0; 4],
        };
        let s = env.step(a);
        obs = s.obs;
        frames.push(frame(&env));
        if s.done {
            return FetchEpisode {
                task,
                goal: env.goal(),
                frames,
                success: s.success,
            };
        }
    }
}

const TABLE: Rgb<u8> = Rgb([236, 232, 224]);
const BAND: Rgb<u8> = Rgb([250, 236, 170]);
const GRIP: Rgb<u8> = Rgb([110, 110, 110]);

/// The top view's window onto the table, m: x and y ranges, square.
const VIEW_X: (f64, f64) = (0.95, 1.65);
const VIEW_Y: (f64, f64) = (0.40, 1.10);

fn top_view(img: &mut RgbImage, ep: &FetchEpisode, upto: usize, origin: (f64, f64), size: f64) {
    let scale = size / (VIEW_X.1 - VIEW_X.0);
    let px = |x: f64, y: f64| (origin.0 + (x - VIEW_X.0) * scale, origin.1 + (VIEW_Y.1 - y) * scale);
    // The table top.
    let (tx, ty) = (fetch_sim::gripper::TABLE_X, fetch_sim::gripper::TABLE_Y);
    let steps = 120;
    for i in 0..=steps {
        let y = ty.0 + (ty.1 - ty.0) * i as f64 / steps as f64;
        line(
            img,
            px(tx.0, y),
            px(tx.1, y),
            scale * (ty.1 - ty.0) / steps as f64 + 1.0,
            TABLE,
            1.0,
        );
    }
    let start = ep.frames[0].block;
    if ep.task == FetchTask::PushHard {
        line(
            img,
            px(start[0], start[1]),
            px(ep.goal[0], ep.goal[1]),
            2.0 * CORRIDOR_HALF_WIDTH * scale,
            BAND,
            0.8,
        );
    }
    let g = px(ep.goal[0], ep.goal[1]);
    disk(img, g.0, g.1, DISTANCE_THRESHOLD * scale, GOAL, 0.25);
    disk(img, g.0, g.1, 4.0, GOAL, 1.0);
    for t in 1..=upto {
        let alpha = 0.25 + 0.75 * t as f64 / upto.max(1) as f64;
        let (a, b) = (ep.frames[t - 1], ep.frames[t]);
        line(
            img,
            px(a.grip[0], a.grip[1]),
            px(b.grip[0], b.grip[1]),
            2.0,
            GRIP,
            alpha * 0.7,
        );
        line(
            img,
            px(a.block[0], a.block[1]),
            px(b.block[0], b.block[1]),
            3.0,
            VALVE,
            alpha,
        );
    }
    square(img, &px, ep.frames[0], scale, false);
    square(img, &px, ep.frames[upto], scale, true);
    let grip = ep.frames[upto].grip;
    let p = px(grip[0], grip[1]);
    disk(img, p.0, p.1, 5.0, GRIP, 0.9);
}

/// The block's 5 cm square at `f`, filled or outlined.
fn square(img: &mut RgbImage, px: &impl Fn(f64, f64) -> (f64, f64), f: FetchFrame, scale: f64, filled: bool) {
    let h = fetch_sim::plant::BLOCK_HALF;
    let (s, c) = f.yaw.sin_cos();
    let corner = |u: f64, v: f64| px(f.block[0] + u * c - v * s, f.block[1] + u * s + v * c);
    if filled {
        let n = 24;
        for i in 0..=n {
            let v = -h + 2.0 * h * i as f64 / n as f64;
            line(
                img,
                corner(-h, v),
                corner(h, v),
                2.0 * h * scale / n as f64 + 1.0,
                VALVE,
                0.85,
            );
        }
    } else {
        let cs = [corner(-h, -h), corner(h, -h), corner(h, h), corner(-h, h)];
        for k in 0..4 {
            line(img, cs[k], cs[(k + 1) % 4], 1.5, VALVE, 0.8);
        }
    }
}

/// Heights over the episode in the rectangle `(x, y, w, h)`.
fn height_plot(img: &mut RgbImage, ep: &FetchEpisode, rect: (f64, f64, f64, f64)) {
    let (x, y, w, h) = rect;
    let table = fetch_sim::gripper::TABLE_TOP;
    let (lo, hi) = (table - 0.05, table + 0.55);
    let n = ep.frames.len().max(2) - 1;
    let pt = |t: f64, z: f64| (x + w * t / n as f64, y + h - h * ((z - lo) / (hi - lo)).clamp(0.0, 1.0));
    let mut g = lo;
    while g <= hi + 1e-9 {
        line(img, pt(0.0, g), pt(n as f64, g), 1.0, GRID, 1.0);
        g += 0.1;
    }
    for t in (0..=n).step_by(10) {
        line(img, pt(t as f64, lo), pt(t as f64, hi), 1.0, GRID, 1.0);
    }
    if ep.task == FetchTask::PickPlaceHard {
        let c = table + CARRY_HEIGHT;
        let (top, bottom) = (pt(0.0, c + BAND_HALF_HEIGHT).1, pt(0.0, c - BAND_HALF_HEIGHT).1);
        for row in top.round() as i64..=bottom.round() as i64 {
            for col in x.round() as i64..=(x + w).round() as i64 {
                blend(img, col, row, BAND, 0.9);
            }
        }
    }
    line(img, pt(0.0, table), pt(n as f64, table), 2.0, AXIS, 1.0);
    line(img, pt(0.0, ep.goal[2]), pt(n as f64, ep.goal[2]), 2.0, GOAL, 1.0);
    line(img, (x, y + h), (x + w, y + h), 1.5, AXIS, 1.0);
    line(img, (x, y), (x, y + h), 1.5, AXIS, 1.0);
    for t in 1..=n {
        let (a, b) = (ep.frames[t - 1], ep.frames[t]);
        line(
            img,
            pt((t - 1) as f64, a.grip[2]),
            pt(t as f64, b.grip[2]),
            2.0,
            GRIP,
            1.0,
        );
        line(
            img,
            pt((t - 1) as f64, a.block[2]),
            pt(t as f64, b.block[2]),
            2.5,
            VALVE,
            1.0,
        );
    }
    // Labels: heights above the table every 0.1 m, steps every 10, and a legend.
    for k in 0..=5 {
        let z = table + 0.1 * k as f64;
        let p = pt(0.0, z);
        text(
            img,
            p.0 as i64 - 30,
            p.1 as i64 - 3,
            &format!("{:.1}", 0.1 * k as f64),
            AXIS,
            1,
        );
    }
    for t in (0..=n).step_by(10) {
        let p = pt(t as f64, lo);
        text(img, p.0 as i64 - 5, p.1 as i64 + 6, &t.to_string(), AXIS, 1);
    }
    text(
        img,
        x as i64,
        y as i64 - 16,
        "height above the table (m) over steps",
        AXIS,
        1,
    );
    let mut lx = (x + w) as i64 - 150;
    for (name, c) in [("block", VALVE), ("grip", GRIP), ("goal", GOAL)] {
        line(img, (lx as f64, y - 12.0), (lx as f64 + 12.0, y - 12.0), 2.5, c, 1.0);
        text(img, lx + 16, y as i64 - 15, name, c, 1);
        lx += 16 + text_width(name, 1) + 12;
    }
}

/// Writes a PNG (top view and heights) or an animated GIF (top view per step), by extension.
pub fn write(ep: &FetchEpisode, out: &Path) -> Result<()> {
    let last = ep.frames.len() - 1;
    let still = || {
        let mut img = RgbImage::from_pixel(960, 480, WHITE);
        top_view(&mut img, ep, last, (10.0, 10.0), 460.0);
        height_plot(&mut img, ep, (520.0, 40.0, 420.0, 400.0));
        let verdict = if ep.success { "success" } else { "not a success" };
        text(&mut img, 16, 462, &format!("{}: {verdict}", ep.task), AXIS, 1);
        img
    };
    // 40 ms an action, gymnasium's control period.
    write_picture(out, still, last, 40, |img, t| top_view(img, ep, t, (0.0, 0.0), 360.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_scripted_pick_is_recorded_whole_and_the_zero_policy_holds_still() {
        let ep = record(FetchTask::PickPlace, FetchPolicy::Scripted(Script::Pick), 3);
        assert_eq!(ep.frames.len(), fetch_sim::task::HORIZON + 1);
        assert!(
            ep.success,
            "the noiseless picker places the block: {:?}",
            ep.frames.last()
        );
        // gymnasium's reset leaves the fingertips 5 mm into the table top, which lifts them
        // out at once (MuJoCo's soft contact does so over a few steps); nothing else moves.
        let still = record(FetchTask::Push, FetchPolicy::Zero, 3);
        let (a, b) = (still.frames[0], still.frames[fetch_sim::task::HORIZON]);
        assert!((0..3).all(|k| (a.grip[k] - b.grip[k]).abs() < 6e-3), "{a:?} {b:?}");
        assert_eq!(a.block, b.block);
    }
}
