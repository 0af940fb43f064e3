//! The plant that best replays a robot's logged episodes: the servo gain and the valve hinge
//! chosen so that the simulator, sent the actions the robot was sent, moves as the robot did.
//!
//! Why this and not only `visa-calib sysid`: sysid fits its servo law to an excitation
//! routine, and a drive that is not that law (a current loop, a dead band, gearbox friction)
//! comes out with a gain that makes the simulator harsher than the robot (30–38 % low on the
//! HIL claws, `results/sysid-truth`). What fine-tuning needs is the simulator that reproduces
//! the episodes the policy is judged on, so each parameter here minimises the error of
//! open-loop replays of those very episodes. Each replay starts at the episode's first
//! logged state, at rest, and commands at every tick the target the robot was commanded
//! (the action transform applied to the *logged* joints), so an early difference does not
//! change the later commands. Each command is held as long as the log's clock says it was
//! (a loop that ran late held its last command longer, and the claw moved that long), not
//! one nominal period. The servo gain is fitted to the joints, which it governs; the valve's
//! damping and friction to the valve, with the gain held; then the gain again. Each stage
//! keeps the values it started from unless it finds better ones, so the fit never replays
//! its own logs worse than the plant it began at.
//!
//! The search is a coarse log-spaced grid and a golden-section refinement around its best
//! point, one parameter at a time: the replay error is not smooth in the parameters (contacts
//! make and break), and a grid does not get caught in a ripple the way a local step does.

use rayon::prelude::*;
use visa_runtime::contract::{ActionTransform, CONTROL_PERIOD_S, JOINTS, STATE_DIM, VALVE_IN_STATE};

use crate::deadtime::DeadTime;
use crate::env::{EnvConfig, PlantCentre, MAX_DELAY_S};
use crate::model::DClawModel;
use crate::sim::Sim;
use crate::task::Task;

/// One logged episode, as the fit reads it: what the encoders reported at each tick and the
/// action the policy took there.
#[derive(Debug, Clone, PartialEq)]
pub struct LoggedEpisode {
    /// Joint angles at ticks 0..=T, rad.
    pub joints: Vec<[f64; JOINTS]>,
    /// Valve angle at ticks 0..=T, rad, unwrapped (continuous over turns).
    pub valve: Vec<f64>,
    /// The actions of ticks 0..T, in [−1, 1].
    pub actions: Vec<[f32; JOINTS]>,
    /// How long each action was held before the next state was read, s: one control period,
    /// or what the log's clock says ([`LoggedEpisode::with_send_times`]).
    pub held_s: Vec<f64>,
}

/// The longest a replay holds one command, in control periods: a loop stalled longer than
/// this (a suspended process) is replayed as if it had stalled this long, which bounds a
/// replay's cost; such a tick is far from anything a policy is trained on anyway.
pub const MAX_HELD_PERIODS: f64 = 10.0;

impl LoggedEpisode {
    /// From the observation states of an episode (the runtime's layout: joints, cos θ, sin θ,
    /// last action) and the actions taken in all but the last. `None` unless there is exactly
    /// one more state than actions and at least one action.
    pub fn from_states(states: &[[f32; STATE_DIM]], actions: &[[f32; JOINTS]]) -> Option<LoggedEpisode> {
        if actions.is_empty() || states.len() != actions.len() + 1 {
            return None;
        }
        let mut valve: Vec<f64> = Vec::with_capacity(states.len());
        for s in states {
            let raw = (s[VALVE_IN_STATE + 1] as f64).atan2(s[VALVE_IN_STATE] as f64);
            // The valve turns well under half a turn in one 0.1 s period: take the nearest turn.
            let v = match valve.last() {
                Some(&prev) => prev + visa_runtime::contract::wrap_angle(raw - prev),
                None => raw,
            };
            valve.push(v);
        }
        Some(LoggedEpisode {
            joints: states.iter().map(|s| core::array::from_fn(|i| s[i] as f64)).collect(),
            valve,
            actions: actions.to_vec(),
            held_s: vec![CONTROL_PERIOD_S; actions.len()],
        })
    }

    /// The same episode with each action held from when it was sent to when the next was:
    /// `times_s[t]` is the log's time of tick t (one per state, the last one's only ending
    /// the one before). `None` unless there is one time per state, each finite and none
    /// earlier than the one before.
    pub fn with_send_times(mut self, times_s: &[f64]) -> Option<LoggedEpisode> {
        if times_s.len() != self.joints.len() || times_s.iter().any(|t| !t.is_finite()) {
            return None;
        }
        let held: Vec<f64> = times_s.windows(2).map(|w| w[1] - w[0]).collect();
        if held.iter().any(|&h| h < 0.0) {
            return None;
        }
        self.held_s = held;
        Some(self)
    }

    /// Ticks whose action was held under half or over one and a half control periods (the
    /// controller's own measure of an overrun): the loop ran late there.
    pub fn irregular_ticks(&self) -> usize {
        self.held_s
            .iter()
            .filter(|&&h| !(0.5 * CONTROL_PERIOD_S..=1.5 * CONTROL_PERIOD_S).contains(&h))
            .count()
    }

    /// Transitions (control periods) in the episode.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    /// Whether the episode holds no transition.
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }
}

/// How far replays land from the logs, over every tick after the first.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ReplayError {
    /// RMS of the joint angle error over joints and ticks, rad.
    pub joint_rms: f64,
    /// RMS of the valve angle error over ticks, rad.
    pub valve_rms: f64,
    /// Replays that left the simulator's sane range (their ticks from there on count at the
    /// last sane error).
    pub diverged: usize,
}

/// Replays every episode in the simulator centred on `plant` (ROBEL's timing and every other
/// parameter), in parallel over episodes, the logged joints taken as true angles.
pub fn replay_error(episodes: &[LoggedEpisode], plant: &PlantCentre) -> ReplayError {
    replay_error_with_offsets(episodes, plant, &[0.0; JOINTS])
}

/// [`replay_error`] for a claw whose joint readings are `offsets` off the true angles
/// (reading = true + offset, rad; a calibration's error): each replay starts at the logged
/// pose less the offsets, sends each logged target less the offsets (the robot converted both
/// with the same calibration), and is compared with the log through the same offsets. The
/// servos' own response does not see the offsets; where the fingers touch the valve does.
pub fn replay_error_with_offsets(
    episodes: &[LoggedEpisode],
    plant: &PlantCentre,
    offsets: &[f64; JOINTS],
) -> ReplayError {
    let true_pose = |q: &[f64; JOINTS]| -> [f64; JOINTS] { core::array::from_fn(|i| q[i] - offsets[i]) };
    let env = EnvConfig::new(Task::TurnUniform);
    let params = plant.params();
    let transform = ActionTransform::dclaw();
    // Per episode: (Σ joint error², Σ valve error², ticks, diverged).
    let sums: Vec<(f64, f64, usize, bool)> = episodes
        .par_iter()
        .map(|e| {
            let mut sim = Sim::new(DClawModel::robel(), params.clone(), env.dt);
            sim.reset(true_pose(&e.joints[0]), e.valve[0]);
            let (mut sj, mut sv, mut diverged) = (0.0, 0.0, false);
            let (mut last_j, mut last_v) = (0.0, 0.0);
            // The plant's dead time: each target takes over this many physics steps after it
            // is sent, as in the environment.
            let mut dead = DeadTime::new((plant.delay / env.dt).round() as usize, true_pose(&e.joints[0]));
            for (t, a) in e.actions.iter().enumerate() {
                if !diverged {
                    // The logged action is in range (the reader checked); a target the
                    // transform refuses holds the logged pose.
                    dead.send(true_pose(&transform.apply(a, &e.joints[t]).unwrap_or(e.joints[t])));
                    let held = e.held_s[t].min(MAX_HELD_PERIODS * CONTROL_PERIOD_S);
                    for _ in 0..(held / env.dt).round() as usize {
                        sim.set_ctrl(dead.step());
                        sim.step();
                    }
                    if sim.is_sane() {
                        let q = sim.joints();
                        last_j = (0..JOINTS)
                            .map(|i| (q[i] + offsets[i] - e.joints[t + 1][i]).powi(2))
                            .sum::<f64>();
                        last_v = (sim.valve() - e.valve[t + 1]).powi(2);
                    } else {
                        diverged = true;
                    }
                }
                sj += last_j;
                sv += last_v;
            }
            (sj, sv, e.len(), diverged)
        })
        .collect();
    let ticks: usize = sums.iter().map(|s| s.2).sum();
    if ticks == 0 {
        return ReplayError::default();
    }
    ReplayError {
        joint_rms: (sums.iter().map(|s| s.0).sum::<f64>() / (ticks * JOINTS) as f64).sqrt(),
        valve_rms: (sums.iter().map(|s| s.1).sum::<f64>() / ticks as f64).sqrt(),
        diverged: sums.iter().filter(|s| s.3).count(),
    }
}

/// Whether a fitted plant replays a validation set (logged episodes it was not fitted on) at
/// least as well as the plant it started from, judged by the mean of the two ratios
/// fitted / start of the joint and valve RMS (scale-free, so neither unit dominates; 0.1 mrad
/// added to each so a perfect replay does not divide by zero). A fit to a handful of episodes
/// can be pulled far off by one whose contacts went another way (open-loop replays of
/// contact-rich motion diverge with a few milliseconds' difference in timing); this is the
/// check that catches it.
pub fn generalises(start: &ReplayError, fitted: &ReplayError) -> bool {
    let ratio = |f: f64, s: f64| (f + 1e-4) / (s + 1e-4);
    0.5 * (ratio(fitted.joint_rms, start.joint_rms) + ratio(fitted.valve_rms, start.valve_rms)) <= 1.0
}

/// The outcome of [`fit_plant`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantFit {
    /// The fitted plant.
    pub plant: PlantCentre,
    /// Replay error of the starting plant.
    pub before: ReplayError,
    /// Replay error of the fitted plant.
    pub after: ReplayError,
    /// Replays of the whole set the search ran.
    pub replays: usize,
}

/// The searched range of each parameter: wide enough for a servo at a sixth or five times
/// ROBEL's gain and a valve from free to ten times ROBEL's damping, not so wide that the
/// stiffest corner makes the simulator's step unstable.
const KP_RANGE: (f64, f64) = (0.3, 10.0);
const DAMPING_RANGE: (f64, f64) = (0.005, 1.0);
/// Friction loss is searched on a linear scale from zero (ROBEL's value).
const FRICTION_RANGE: (f64, f64) = (0.0, 0.2);
/// Grid points per parameter before refinement.
const GRID: usize = 9;
/// Dead times tried: 0 to [`MAX_DELAY_S`] in quarters of a control period, upward, until
/// [`DELAY_PATIENCE`] in a row fit worse than the best so far.
const DELAY_GRID: usize = (MAX_DELAY_S / DELAY_STEP_S + 0.5) as usize + 1;
/// The dead time's resolution: a quarter period (25 ms) is finer than a 100 Hz log can place
/// a lag, and the simulator's physics step (2.5 ms) divides it.
const DELAY_STEP_S: f64 = CONTROL_PERIOD_S / 4.0;
/// The joints' replay error is unimodal in the dead time (too little or too much both put the
/// response off the logged one), so two worse quarters past the best end the search: a prompt
/// claw costs 3 gain searches, a claw a tick late 7, where the whole grid is 13.
const DELAY_PATIENCE: usize = 2;
/// Golden-section steps after the grid: the bracket shrinks to 0.618^12 ≈ 0.3 % of two grid
/// cells, far below what the logs can tell apart.
const REFINE: usize = 12;

/// Which scale a parameter is searched on.
#[derive(Clone, Copy)]
enum Scale {
    Log,
    Linear,
}

impl Scale {
    /// A parameter's value on this scale.
    fn to(self, x: f64) -> f64 {
        match self {
            Scale::Log => x.ln(),
            Scale::Linear => x,
        }
    }

    /// The parameter's value at `u` on this scale.
    fn from(self, u: f64) -> f64 {
        match self {
            Scale::Log => u.exp(),
            Scale::Linear => u,
        }
    }
}

/// Minimises `f` over `range`: the best of a `GRID`-point grid, then [`REFINE`] golden-section
/// steps between its neighbours ([`search_with`]).
fn search(range: (f64, f64), scale: Scale, f: &mut dyn FnMut(f64) -> f64) -> (f64, f64) {
    search_with(range, scale, (GRID, REFINE), f)
}

/// Minimises `f` over `range`: the best of a `grid`-point grid, then `refine` golden-section
/// steps between its neighbours. Returns the minimiser and its value (every evaluation is
/// kept, so the result is never worse than the best point visited); costs grid + 2 + refine
/// evaluations.
fn search_with(
    range: (f64, f64),
    scale: Scale,
    (grid, refine): (usize, usize),
    f: &mut dyn FnMut(f64) -> f64,
) -> (f64, f64) {
    let (lo, hi) = (scale.to(range.0), scale.to(range.1));
    let step = (hi - lo) / (grid - 1) as f64;
    let mut best = (f64::NAN, f64::INFINITY);
    let mut eval = |u: f64, best: &mut (f64, f64)| {
        let v = f(scale.from(u));
        if v < best.1 {
            *best = (u, v);
        }
        v
    };
    for k in 0..grid {
        eval(lo + step * k as f64, &mut best);
    }
    let (mut a, mut b) = ((best.0 - step).max(lo), (best.0 + step).min(hi));
    let r = (5f64.sqrt() - 1.0) / 2.0;
    let (mut c, mut d) = (b - r * (b - a), a + r * (b - a));
    let (mut fc, mut fd) = (eval(c, &mut best), eval(d, &mut best));
    for _ in 0..refine {
        if fc < fd {
            b = d;
            (d, fd) = (c, fc);
            c = b - r * (b - a);
            fc = eval(c, &mut best);
        } else {
            a = c;
            (c, fc) = (d, fd);
            d = a + r * (b - a);
            fd = eval(d, &mut best);
        }
    }
    (scale.from(best.0), best.1)
}

/// Replays of the whole set a fit runs at most: the starting plant, the dead-time search's
/// starting values and a gain search at each dead time of the grid (fewer when the search
/// stops early), then [`AFTER_DELAY_REPLAYS`].
pub const MAX_FIT_REPLAYS: usize = 2 + DELAY_GRID * SEARCH_REPLAYS + AFTER_DELAY_REPLAYS;
/// Replays after the dead-time search, a fixed count (so the progress total is exact from
/// there on): the valve's starting values and grid, its two rounds of two one-axis searches,
/// the final gain search and the gain it starts from, and the replay after.
const AFTER_DELAY_REPLAYS: usize = 1 + GRID * GRID + 4 * SEARCH_REPLAYS + SEARCH_REPLAYS + 1 + 1;
/// Evaluations of one [`search`]: the grid, the two first golden-section points, the steps.
const SEARCH_REPLAYS: usize = GRID + 2 + REFINE;

/// Replays `episodes`, counting, and tells `progress` (done, of `total`) after each.
struct Replayer<'a> {
    episodes: &'a [LoggedEpisode],
    done: usize,
    /// [`MAX_FIT_REPLAYS`] until the dead-time search ends, the exact count after.
    total: usize,
    progress: &'a mut dyn FnMut(usize, usize),
}

impl Replayer<'_> {
    fn replay(&mut self, plant: &PlantCentre) -> ReplayError {
        self.replay_with_offsets(plant, &[0.0; JOINTS])
    }

    fn replay_with_offsets(&mut self, plant: &PlantCentre, offsets: &[f64; JOINTS]) -> ReplayError {
        let e = replay_error_with_offsets(self.episodes, plant, offsets);
        self.done += 1;
        (self.progress)(self.done, self.total);
        e
    }
}

/// Fits the servo gain and its dead time, then the valve's damping and friction, then the
/// gain again, to the replays of `episodes`, starting from `start`'s values. Costs 270
/// replays of the set for a prompt claw, 362 for one a tick late, at most [`MAX_FIT_REPLAYS`]
/// (500) (eighty 40-step episodes of a policy replay in about a second on one core);
/// `progress` hears (done, total) after each, the total an upper bound until the dead time
/// is chosen and exact from then on.
pub fn fit_plant(episodes: &[LoggedEpisode], start: PlantCentre, progress: &mut dyn FnMut(usize, usize)) -> PlantFit {
    let mut r = Replayer {
        episodes,
        done: 0,
        total: MAX_FIT_REPLAYS,
        progress,
    };
    let before = r.replay(&start);
    let mut plant = start;
    let fit_kp = |plant: &mut PlantCentre, r: &mut Replayer| {
        let base = *plant;
        let current = r.replay(&base).joint_rms;
        let (kp, v) = search(KP_RANGE, Scale::Log, &mut |kp| {
            r.replay(&PlantCentre { kp, ..base }).joint_rms
        });
        if v < current {
            plant.kp = kp;
        }
    };
    // The gain and the dead time together: a latency the plant lacks reads as a weaker servo
    // (and a weaker servo as a latency), so one at a time stalls between them. The gain is
    // searched at each dead time of a grid of quarter periods, from zero up.
    let base = plant;
    let mut best = r.replay(&base).joint_rms;
    let mut worse = 0;
    for k in 0..DELAY_GRID {
        let delay = DELAY_STEP_S * k as f64;
        let (kp, v) = search(KP_RANGE, Scale::Log, &mut |kp| {
            r.replay(&PlantCentre { kp, delay, ..base }).joint_rms
        });
        if v < best {
            (best, plant.kp, plant.delay, worse) = (v, kp, delay, 0);
        } else {
            worse += 1;
            if worse == DELAY_PATIENCE {
                break;
            }
        }
    }
    r.total = r.done + AFTER_DELAY_REPLAYS;
    // Damping and friction trade off against each other (both slow the valve), so a search
    // along one at a time stalls on the ridge between them: a grid over both first.
    let (d_lo, d_hi) = (Scale::Log.to(DAMPING_RANGE.0), Scale::Log.to(DAMPING_RANGE.1));
    let (d_step, f_step) = (
        (d_hi - d_lo) / (GRID - 1) as f64,
        (FRICTION_RANGE.1 - FRICTION_RANGE.0) / (GRID - 1) as f64,
    );
    let mut best = r.replay(&plant).valve_rms;
    for i in 0..GRID {
        for j in 0..GRID {
            let trial = PlantCentre {
                valve_damping: (d_lo + d_step * i as f64).exp(),
                valve_friction: FRICTION_RANGE.0 + f_step * j as f64,
                ..plant
            };
            let v = r.replay(&trial).valve_rms;
            if v < best {
                (best, plant) = (v, trial);
            }
        }
    }
    // Then each along its own axis within a grid cell of the best, twice round.
    for _ in 0..2 {
        let base = plant;
        let d = base.valve_damping.ln();
        let range = ((d - d_step).max(d_lo).exp(), (d + d_step).min(d_hi).exp());
        let (damping, v) = search(range, Scale::Log, &mut |valve_damping| {
            r.replay(&PlantCentre { valve_damping, ..base }).valve_rms
        });
        if v < best {
            (best, plant.valve_damping) = (v, damping);
        }
        let base = plant;
        let f = base.valve_friction;
        let range = ((f - f_step).max(FRICTION_RANGE.0), (f + f_step).min(FRICTION_RANGE.1));
        let (friction, v) = search(range, Scale::Linear, &mut |valve_friction| {
            r.replay(&PlantCentre { valve_friction, ..base }).valve_rms
        });
        if v < best {
            (best, plant.valve_friction) = (v, friction);
        }
    }
    fit_kp(&mut plant, &mut r);
    let after = r.replay(&plant);
    PlantFit {
        plant,
        before,
        after,
        replays: r.done,
    }
}

/// The outcome of [`fit_offsets`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OffsetFit {
    /// Joint reading minus true angle per joint, rad (the sign of
    /// [`crate::gaps::EpisodeGaps::offsets`]): what the logs' calibration got wrong. The
    /// corrected calibration subtracts each from its joint's offset.
    pub offsets: [f64; JOINTS],
    /// Replay error with no offsets.
    pub before: ReplayError,
    /// Replay error with `offsets`.
    pub after: ReplayError,
    /// Replays of the whole set the search ran: always [`OFFSET_FIT_REPLAYS`].
    pub replays: usize,
}

/// The calibration errors searched, rad either way of zero: twice the ±0.05 rad the robust
/// preset trains for (`Gaps::robust`). A servo horn a spline tooth off is a larger error, and
/// one `visa-calib check` sees at once.
pub const MAX_OFFSET: f64 = 0.1;
/// Grid points of the first pass over ±[`MAX_OFFSET`] (25 mrad apart).
const OFFSET_GRID: usize = 9;
/// The passes after the first: each joint searched again within this far either side of its
/// value, on a [`OFFSET_FINE_GRID`]-point grid. The fingertip's place depends on all three of
/// a finger's joints, so one pass leaves a finger's joints traded against each other along the
/// ridge where its tip stays put; each pass walks further along it (on the unit test's
/// mis-assembled claw, two passes left the valve's replay at 0.042 rad, four at 0.016).
const OFFSET_WINDOWS: [f64; 3] = [0.025, 0.025, 0.0125];
/// Grid points of each pass after the first.
const OFFSET_FINE_GRID: usize = 5;
/// Golden-section steps after each grid: a 50 mrad bracket shrinks to about 4.5 mrad, three
/// encoder ticks.
const OFFSET_REFINE: usize = 5;
/// Replays of [`fit_offsets`]: the set without offsets, the passes over the joints, and the
/// replay of the result.
pub const OFFSET_FIT_REPLAYS: usize = 1
    + JOINTS * (OFFSET_GRID + 2 + OFFSET_REFINE)
    + OFFSET_WINDOWS.len() * JOINTS * (OFFSET_FINE_GRID + 2 + OFFSET_REFINE)
    + 1;

/// Fits a calibration error per joint to the replays of `episodes` in `plant`: the offset
/// between what the encoders read and where the joint really is.
///
/// Why from the logs: a servo answers its own commands the same wherever its zero is (the
/// robot converts reading and command with one calibration), so the joints' replay cannot see
/// an offset; where the fingertips meet the valve can, and so the valve's replay (and the
/// joints' where the valve stops them) is what is fitted. Each joint is searched in turn over
/// ±[`MAX_OFFSET`], the others held, then three times more in narrowing windows around its
/// value ([`OFFSET_WINDOWS`]). The score is the sum of the joint and valve RMS, each over its
/// value without offsets (scale-free, as in [`generalises`]); a search moves a joint only
/// when it scores better, so the result never replays its own logs worse than none, and a
/// claw calibrated right keeps zeros. Costs [`OFFSET_FIT_REPLAYS`] (470) replays of the set,
/// about 8 minutes for eighty logged episodes on one core; `progress` hears (done, total)
/// after each.
pub fn fit_offsets(
    episodes: &[LoggedEpisode],
    plant: &PlantCentre,
    progress: &mut dyn FnMut(usize, usize),
) -> OffsetFit {
    let mut r = Replayer {
        episodes,
        done: 0,
        total: OFFSET_FIT_REPLAYS,
        progress,
    };
    let before = r.replay(plant);
    let score = |e: &ReplayError| {
        (e.joint_rms + 1e-4) / (before.joint_rms + 1e-4) + (e.valve_rms + 1e-4) / (before.valve_rms + 1e-4)
    };
    let mut offsets = [0.0; JOINTS];
    let mut best = score(&before);
    let passes = core::iter::once((OFFSET_GRID, None)).chain(OFFSET_WINDOWS.map(|w| (OFFSET_FINE_GRID, Some(w))));
    for (grid, width) in passes {
        for j in 0..JOINTS {
            let base = offsets;
            let range = match width {
                None => (-MAX_OFFSET, MAX_OFFSET),
                Some(w) => ((base[j] - w).max(-MAX_OFFSET), (base[j] + w).min(MAX_OFFSET)),
            };
            let (x, v) = search_with(range, Scale::Linear, (grid, OFFSET_REFINE), &mut |x| {
                let mut trial = base;
                trial[j] = x;
                score(&r.replay_with_offsets(plant, &trial))
            });
            if v < best {
                (best, offsets[j]) = (v, x);
            }
        }
    }
    let after = r.replay_with_offsets(plant, &offsets);
    OffsetFit {
        offsets,
        before,
        after,
        replays: r.done,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Env;
    use rand::{Rng, SeedableRng};

    /// Episodes of `plant`'s simulator under smooth random actions that sweep the fingers
    /// through the valve (so its hinge shows in the motion), as the runtime would log them.
    fn episodes_of(plant: PlantCentre, n: usize, seed: u64) -> Vec<LoggedEpisode> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        (0..n)
            .map(|k| {
                let mut env = Env::new(EnvConfig {
                    plant,
                    ..EnvConfig::new(Task::TurnUniform)
                });
                let mut states = vec![env.reset(seed * 1000 + k as u64).state];
                let mut actions = Vec::new();
                let mut a = [0f32; JOINTS];
                for _ in 0..40 {
                    for x in a.iter_mut() {
                        *x = (0.7 * *x + 0.6 * rng.random_range(-1.0f32..1.0)).clamp(-1.0, 1.0);
                    }
                    states.push(env.step(&a).unwrap().observation.state);
                    actions.push(a);
                }
                LoggedEpisode::from_states(&states, &actions).unwrap()
            })
            .collect()
    }

    /// Episodes of `plant`'s simulator as a loop that runs late logs them: most commands held
    /// a period give or take a few milliseconds, one held three and a half, the two after it
    /// sent in a hurry (the absolute deadlines catching up). Returns them with the log's send
    /// times, and the same motion as a log without times would give.
    fn late_episodes_of(plant: PlantCentre, n: usize, seed: u64) -> Vec<(LoggedEpisode, LoggedEpisode)> {
        let env = EnvConfig::new(Task::TurnUniform);
        let transform = ActionTransform::dclaw();
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        (0..n)
            .map(|k| {
                let start = Env::new(EnvConfig { plant, ..env }).reset(seed * 1000 + k as u64).state;
                let mut sim = Sim::new(DClawModel::robel(), plant.params(), env.dt);
                let q0: [f64; JOINTS] = core::array::from_fn(|i| start[i] as f64);
                sim.reset(q0, 0.0);
                let (mut joints, mut valve, mut actions, mut times) = (vec![q0], vec![0.0], Vec::new(), vec![0.0]);
                let mut a = [0f32; JOINTS];
                for t in 0..40 {
                    for x in a.iter_mut() {
                        *x = (0.7 * *x + 0.6 * rng.random_range(-1.0f32..1.0)).clamp(-1.0, 1.0);
                    }
                    let physics_steps = match t {
                        10 => 140,
                        11 => 1,
                        12 => 15,
                        _ => rng.random_range(37..=43),
                    };
                    sim.set_ctrl(transform.apply(&a, &joints[t]).unwrap());
                    for _ in 0..physics_steps {
                        sim.step();
                    }
                    joints.push(sim.joints());
                    valve.push(sim.valve());
                    actions.push(a);
                    times.push(times[t] + physics_steps as f64 * env.dt);
                }
                let untimed = LoggedEpisode {
                    joints,
                    valve,
                    held_s: vec![CONTROL_PERIOD_S; actions.len()],
                    actions,
                };
                (untimed.clone().with_send_times(&times).unwrap(), untimed)
            })
            .collect()
    }

    /// A late loop's log replays exactly when each command is held as long as the log's clock
    /// says, and the fit on it recovers the plant; held one period each, it does neither.
    #[test]
    fn replays_hold_each_command_as_long_as_the_log_says() {
        let truth = PlantCentre {
            kp: 1.2,
            valve_damping: 0.25,
            valve_friction: 0.03,
            delay: 0.0,
        };
        let (timed, untimed): (Vec<_>, Vec<_>) = late_episodes_of(truth, 4, 4).into_iter().unzip();
        assert!(
            timed.iter().all(|e| e.irregular_ticks() == 3),
            "the stall and the two hurried ticks"
        );
        assert_eq!(untimed[0].irregular_ticks(), 0);
        let (own, blind) = (replay_error(&timed, &truth), replay_error(&untimed, &truth));
        assert!(own.joint_rms < 1e-9 && own.valve_rms < 1e-9, "{own:?}");
        assert!(blind.joint_rms > 1e-3, "{blind:?}");
        let fit = fit_plant(&timed, PlantCentre::default(), &mut |_, _| {});
        assert!((fit.plant.kp - truth.kp).abs() < 0.05 * truth.kp, "{fit:?}");
        assert!(
            fit.after.joint_rms <= fit.before.joint_rms && fit.after.valve_rms <= fit.before.valve_rms,
            "{fit:?}"
        );
    }

    #[test]
    fn a_fit_generalises_when_its_validation_replays_are_no_worse_on_balance() {
        let e = |joint_rms, valve_rms| ReplayError {
            joint_rms,
            valve_rms,
            diverged: 0,
        };
        assert!(generalises(&e(0.08, 0.45), &e(0.034, 0.12)), "both better");
        assert!(
            generalises(&e(0.01, 0.10), &e(0.005, 0.12)),
            "joints halved, valve 20 % worse"
        );
        assert!(
            !generalises(&e(0.0025, 0.013), &e(0.0196, 0.021)),
            "CI's fit to a diverged episode"
        );
        assert!(generalises(&e(0.0, 0.0), &e(0.0, 0.0)), "equal is no worse");
    }

    #[test]
    fn send_times_must_be_one_per_state_and_in_order() {
        let e = &late_episodes_of(PlantCentre::default(), 1, 5)[0].1;
        let n = e.joints.len();
        let times: Vec<f64> = (0..n).map(|t| t as f64 * 0.1).collect();
        assert_eq!(e.clone().with_send_times(&times).unwrap().held_s.len(), n - 1);
        assert!(e.clone().with_send_times(&times[1..]).is_none());
        let mut back = times.clone();
        back[5] = 0.0;
        assert!(e.clone().with_send_times(&back).is_none());
        back[5] = f64::NAN;
        assert!(e.clone().with_send_times(&back).is_none());
    }

    #[test]
    fn the_valve_is_unwrapped_across_turns() {
        let mut states = vec![[0f32; STATE_DIM]; 4];
        for (s, th) in states.iter_mut().zip([3.0f64, 3.1, -3.1, -3.0]) {
            s[VALVE_IN_STATE] = th.cos() as f32;
            s[VALVE_IN_STATE + 1] = th.sin() as f32;
        }
        let e = LoggedEpisode::from_states(&states, &[[0.0; JOINTS]; 3]).unwrap();
        let want = [
            3.0,
            3.1,
            2.0 * core::f64::consts::PI - 3.1,
            2.0 * core::f64::consts::PI - 3.0,
        ];
        for (v, w) in e.valve.iter().zip(want) {
            assert!((v - w).abs() < 1e-5, "{:?}", e.valve);
        }
        assert!(LoggedEpisode::from_states(&states, &[[0.0; JOINTS]; 4]).is_none());
        assert!(LoggedEpisode::from_states(&states[..1], &[]).is_none());
    }

    #[test]
    fn the_true_plant_replays_its_own_episodes_exactly() {
        let truth = PlantCentre {
            kp: 1.2,
            valve_damping: 0.2,
            valve_friction: 0.03,
            delay: 0.0,
        };
        let eps = episodes_of(truth, 6, 1);
        let own = replay_error(&eps, &truth);
        // The encoders' quantisation (0.0015 rad a tick) is all that is left.
        assert!(own.joint_rms < 2e-3 && own.valve_rms < 2e-3, "{own:?}");
        let nominal = replay_error(&eps, &PlantCentre::default());
        assert!(nominal.joint_rms > 5.0 * own.joint_rms, "{nominal:?} vs {own:?}");
    }

    /// The fit recovers a plant it was not started at, from episodes of that plant, and a
    /// held-out set of the same plant replays as well as the set it was fitted on.
    #[test]
    fn the_fit_recovers_an_off_nominal_plant_and_holds_out() {
        let truth = PlantCentre {
            kp: 1.2,
            valve_damping: 0.25,
            valve_friction: 0.03,
            delay: 0.0,
        };
        let train = episodes_of(truth, 12, 2);
        let mut calls = Vec::new();
        let fit = fit_plant(&train, PlantCentre::default(), &mut |done, total| {
            calls.push((done, total))
        });
        // A prompt claw: three gain searches (0, 25 and 50 ms) before the dead time is chosen.
        assert_eq!(fit.replays, 2 + 3 * SEARCH_REPLAYS + AFTER_DELAY_REPLAYS);
        assert_eq!(calls.len(), fit.replays);
        assert!(calls
            .iter()
            .all(|&(done, total)| done <= total && total <= MAX_FIT_REPLAYS));
        assert_eq!(calls.last(), Some(&(fit.replays, fit.replays)), "the total ends exact");
        let p = fit.plant;
        assert!((p.kp - truth.kp).abs() < 0.05 * truth.kp, "{fit:?}");
        assert!(
            (p.valve_damping - truth.valve_damping).abs() < 0.25 * truth.valve_damping,
            "{fit:?}"
        );
        assert!((p.valve_friction - truth.valve_friction).abs() < 0.01, "{fit:?}");
        assert_eq!(p.delay, 0.0, "a prompt servo is found prompt: {fit:?}");
        assert!(fit.after.joint_rms < 0.2 * fit.before.joint_rms, "{fit:?}");
        let held = episodes_of(truth, 6, 3);
        let (nominal, fitted) = (replay_error(&held, &PlantCentre::default()), replay_error(&held, &p));
        assert!(fitted.joint_rms < 0.2 * nominal.joint_rms, "{nominal:?} → {fitted:?}");
        assert!(fitted.valve_rms < nominal.valve_rms, "{nominal:?} → {fitted:?}");
    }

    /// A claw whose servos act late by more than a tick (a bus adapter's buffering on top of
    /// a slow loop): the fit finds the dead time, and the gain behind it, which a fit without
    /// the dead time would put too low.
    #[test]
    fn the_fit_finds_a_dead_time() {
        let truth = PlantCentre {
            kp: 1.2,
            delay: 7.0 * DELAY_STEP_S,
            ..PlantCentre::default()
        };
        let train = episodes_of(truth, 8, 4);
        let fit = fit_plant(&train, PlantCentre::default(), &mut |_, _| {});
        let p = fit.plant;
        assert!((p.delay - truth.delay).abs() < 1e-9, "{fit:?}");
        assert!(fit.replays < MAX_FIT_REPLAYS, "stops past the best: {fit:?}");
        assert!((p.kp - truth.kp).abs() < 0.05 * truth.kp, "{fit:?}");
        let prompt = replay_error(&train, &PlantCentre { delay: 0.0, ..p });
        assert!(
            fit.after.joint_rms < 0.5 * prompt.joint_rms,
            "{fit:?} against {prompt:?}"
        );
    }

    /// Episodes of a claw whose calibration is `offsets` off (reading = true + offset), as
    /// its runtime logs them: readings and commands through the same wrong calibration.
    fn miscalibrated_episodes_of(
        plant: PlantCentre,
        offsets: [f64; JOINTS],
        n: usize,
        seed: u64,
    ) -> Vec<LoggedEpisode> {
        let env = EnvConfig::new(Task::TurnUniform);
        let transform = ActionTransform::dclaw();
        let period = (CONTROL_PERIOD_S / env.dt).round() as usize;
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        (0..n)
            .map(|k| {
                let start = Env::new(EnvConfig { plant, ..env }).reset(seed * 1000 + k as u64).state;
                let mut sim = Sim::new(DClawModel::robel(), plant.params(), env.dt);
                let valve0 = (start[VALVE_IN_STATE + 1] as f64).atan2(start[VALVE_IN_STATE] as f64);
                sim.reset(core::array::from_fn(|i| start[i] as f64), valve0);
                let read = |sim: &Sim| -> [f64; JOINTS] {
                    let q = sim.joints();
                    core::array::from_fn(|i| q[i] + offsets[i])
                };
                let (mut joints, mut valve, mut actions) = (vec![read(&sim)], vec![sim.valve()], Vec::new());
                let mut a = [0f32; JOINTS];
                for t in 0..40 {
                    for x in a.iter_mut() {
                        *x = (0.7 * *x + 0.6 * rng.random_range(-1.0f32..1.0)).clamp(-1.0, 1.0);
                    }
                    let target = transform.apply(&a, &joints[t]).unwrap();
                    sim.set_ctrl(core::array::from_fn(|i| target[i] - offsets[i]));
                    for _ in 0..period {
                        sim.step();
                    }
                    joints.push(read(&sim));
                    valve.push(sim.valve());
                    actions.push(a);
                }
                LoggedEpisode {
                    joints,
                    valve,
                    actions,
                    held_s: vec![CONTROL_PERIOD_S; 40],
                }
            })
            .collect()
    }

    /// A claw assembled off its calibration: the offsets replay its own episodes exactly, the
    /// fit finds them from the valve's replays, and they replay episodes it never saw better
    /// than none; a claw calibrated right is left near zero.
    #[test]
    fn the_offset_fit_finds_a_calibration_error_from_the_valve() {
        let plant = PlantCentre::default();
        let truth = [-0.05, 0.04, -0.03, 0.05, -0.04, 0.03, -0.05, 0.05, 0.0];
        let train = miscalibrated_episodes_of(plant, truth, 8, 5);
        let own = replay_error_with_offsets(&train, &plant, &truth);
        assert!(own.joint_rms < 2e-3 && own.valve_rms < 2e-3, "{own:?}");
        let mut calls = 0;
        let fit = fit_offsets(&train, &plant, &mut |done, total| {
            calls += 1;
            assert_eq!((done, total), (calls, OFFSET_FIT_REPLAYS));
        });
        assert_eq!(fit.replays, OFFSET_FIT_REPLAYS);

        let rms = |o: &[f64; JOINTS]| (o.iter().map(|x| x * x).sum::<f64>() / JOINTS as f64).sqrt();
        let miss: [f64; JOINTS] = core::array::from_fn(|i| fit.offsets[i] - truth[i]);
        // Most joints come out within 15 mrad (ten encoder ticks); a finger that touched the
        // valve little can keep its joints traded along the ridge where its tip stays put.
        assert!(miss.iter().filter(|m| m.abs() < 0.015).count() >= 6, "{fit:?}");
        assert!(rms(&miss) < 0.5 * rms(&truth), "{fit:?}");
        assert!(fit.after.valve_rms < 0.1 * fit.before.valve_rms, "{fit:?}");
        let held = miscalibrated_episodes_of(plant, truth, 4, 6);
        let (none, fitted) = (
            replay_error(&held, &plant),
            replay_error_with_offsets(&held, &plant, &fit.offsets),
        );
        assert!(
            generalises(&none, &fitted) && fitted.valve_rms < 0.5 * none.valve_rms,
            "{none:?} → {fitted:?}"
        );
        let right = fit_offsets(
            &miscalibrated_episodes_of(plant, [0.0; JOINTS], 4, 7),
            &plant,
            &mut |_, _| {},
        );
        assert!(rms(&right.offsets) < 0.005, "{right:?}");
    }

    #[test]
    fn search_finds_the_minimum_of_a_bowl_on_either_scale() {
        let (x, v) = search((0.1, 10.0), Scale::Log, &mut |x| (x.ln() - 0.7f64.ln()).powi(2));
        assert!((x - 0.7).abs() < 0.01 && v < 1e-4, "{x} {v}");
        let (x, _) = search((0.0, 0.2), Scale::Linear, &mut |x| (x - 0.0).abs());
        assert!(x < 1e-9, "{x}: the range's end is a grid point");
    }
}
