//! gymnasium-robotics' Fetch episodes as `scripts/fetch_traces.py` records them (MuJoCo's
//! response to seeded action sequences): what a Fetch plant of ours must reproduce.
//!
//! Three sets ship in `traces/`, each with 20 episodes of every task and action source
//! (`random`, `push`, `knock`, `pick`): `mujoco-fetch.csv` (reset seeds 0–19) and
//! `mujoco-fetch-heldout.csv` (seeds 10000–10019), which the plant's development looked at,
//! and `mujoco-fetch-validation.csv` (seeds 20000–20019), recorded after the plant's rules were
//! written and first read to measure them: the out-of-sample figure.
//!
//! Two more sets hold the `press` source alone (`fetch_traces.py --sources press`): the grip
//! pressed on the table and wandering over it and past its edges, as the learned policies
//! drive it and no script does. `mujoco-fetch-press.csv` (seeds 50000–50019) is the one to
//! develop against, `mujoco-fetch-press-heldout.csv` (seeds 60000–60019) the one to report.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Deserialize;

use crate::task::{Scene, ACTION_DIM, HORIZON};

/// The trace set tuned against.
pub const SHIPPED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/traces/mujoco-fetch.csv");
/// The held-out trace set.
pub const HELD_OUT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/traces/mujoco-fetch-heldout.csv");
/// The validation set, first read after the plant was written.
pub const VALIDATION: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/traces/mujoco-fetch-validation.csv");
/// All three, in the order above.
pub const ALL_SETS: [&str; 3] = [SHIPPED, HELD_OUT, VALIDATION];
/// The `press` episodes to develop against.
pub const PRESS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/traces/mujoco-fetch-press.csv");
/// The `press` episodes held out.
pub const PRESS_HELD_OUT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/traces/mujoco-fetch-press-heldout.csv");
/// Both `press` sets, in the order above.
pub const PRESS_SETS: [&str; 2] = [PRESS, PRESS_HELD_OUT];
/// Outcomes only (each episode's last row, `fetch_traces.py --outcomes-only`) of 100 more
/// episodes per task and source, reset seeds 40000–40099: success rates with smaller errors.
pub const OUTCOMES: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/traces/mujoco-fetch-outcomes-seed40000.csv"
);

/// How one recorded episode ended.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    /// Its scene.
    pub scene: Scene,
    /// Its action source.
    pub source: String,
    /// Its reset seed.
    pub seed: u64,
    /// gymnasium's `is_success` after the 50th action.
    pub success: bool,
}

/// Reads a file of last rows (an outcomes file, or a whole trace file, whose last rows it
/// keeps): one outcome per episode.
pub fn read_outcomes(path: impl AsRef<Path>) -> Result<Vec<Outcome>, TraceError> {
    let (file, name) = open(path.as_ref())?;
    let mut out = Vec::new();
    for (i, row) in csv::Reader::from_reader(file).deserialize::<Row>().enumerate() {
        let bad = |why: String| TraceError::Row {
            path: name.clone(),
            line: i as u64 + 2,
            why,
        };
        let r = row.map_err(|e| bad(e.to_string()))?;
        let scene = scene_of(&r.task).ok_or_else(|| bad(format!("unknown task `{}`", r.task)))?;
        if r.t == HORIZON {
            out.push(Outcome {
                scene,
                source: r.source,
                seed: r.seed,
                success: r.success != 0,
            });
        }
    }
    Ok(out)
}

/// A trace file that cannot be read as one.
#[derive(Debug, thiserror::Error)]
pub enum TraceError {
    /// The file could not be opened or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// A row is not a trace row.
    #[error("{path}, line {line}: {why}")]
    Row {
        /// The file.
        path: String,
        /// Its line (1 is the header).
        line: u64,
        /// What is wrong.
        why: String,
    },
    /// An episode's rows are not steps 0..=50 in order.
    #[error("{path}: episode {episode} of {task}/{source_name}: {why}")]
    Episode {
        /// The file.
        path: String,
        /// The episode's task.
        task: String,
        /// Its action source.
        source_name: String,
        /// Its number.
        episode: u32,
        /// What is wrong.
        why: String,
    },
}

/// One recorded step: the state after `t` actions and the action taken next.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceStep {
    /// The action taken after this state (none on the last step).
    pub action: Option<[f64; ACTION_DIM]>,
    /// Where the mocap body (which the gripper is welded to) was put by the last action, m.
    pub mocap: [f64; 3],
    /// The grip site, m.
    pub grip: [f64; 3],
    /// The finger slide joints (left, right), m.
    pub fingers: [f64; 2],
    /// The block's centre, m.
    pub block: [f64; 3],
    /// The block's orientation (w, x, y, z).
    pub block_quat: [f64; 4],
    /// The goal, m.
    pub goal: [f64; 3],
    /// Each finger (left, right) touches the block.
    pub touch: [bool; 2],
    /// The block touches the table.
    pub block_on_table: bool,
    /// gymnasium's `is_success` for this state (false at the reset, where it is not computed).
    pub success: bool,
}

/// One recorded episode.
#[derive(Debug, Clone, PartialEq)]
pub struct TraceEpisode {
    /// Its scene.
    pub scene: Scene,
    /// Its action source: `random`, `push`, `knock`, `pick` or `press`.
    pub source: String,
    /// Its number within the task and source.
    pub episode: u32,
    /// The reset seed.
    pub seed: u64,
    /// Steps 0..=50.
    pub steps: Vec<TraceStep>,
}

impl TraceEpisode {
    /// Whether the gripper held the block off the table: both fingers on it, and the block
    /// 2 cm or more above its start, at one step at least.
    pub fn lifted_in_grasp(&self) -> bool {
        let z0 = self.steps[0].block[2];
        self.steps
            .iter()
            .any(|s| s.touch[0] && s.touch[1] && s.block[2] >= z0 + 0.02)
    }
}

#[derive(Deserialize)]
struct Row {
    task: String,
    source: String,
    episode: u32,
    seed: u64,
    t: usize,
    a0: Option<f64>,
    a1: Option<f64>,
    a2: Option<f64>,
    a3: Option<f64>,
    mocap_x: f64,
    mocap_y: f64,
    mocap_z: f64,
    grip_x: f64,
    grip_y: f64,
    grip_z: f64,
    finger_l: f64,
    finger_r: f64,
    block_x: f64,
    block_y: f64,
    block_z: f64,
    block_qw: f64,
    block_qx: f64,
    block_qy: f64,
    block_qz: f64,
    goal_x: f64,
    goal_y: f64,
    goal_z: f64,
    touch_l: u8,
    touch_r: u8,
    block_table: u8,
    success: u8,
}

fn scene_of(task: &str) -> Option<Scene> {
    match task {
        "push" => Some(Scene::Push),
        "pick-place" => Some(Scene::PickAndPlace),
        _ => None,
    }
}

/// Opens a trace or outcomes file; its name, for errors.
fn open(path: &Path) -> Result<(std::fs::File, String), TraceError> {
    let name = path.display().to_string();
    let file = std::fs::File::open(path).map_err(|source| TraceError::Io {
        path: name.clone(),
        source,
    })?;
    Ok((file, name))
}

/// Reads a trace file: every episode, in file order, each checked to be steps 0..=50.
pub fn read(path: impl AsRef<Path>) -> Result<Vec<TraceEpisode>, TraceError> {
    let (file, name) = open(path.as_ref())?;
    parse(file, &name)
}

/// Reads trace rows from `reader` (named `name` in errors).
pub fn parse(reader: impl std::io::Read, name: &str) -> Result<Vec<TraceEpisode>, TraceError> {
    let mut order: Vec<(String, String, u32)> = Vec::new();
    let mut episodes: BTreeMap<(String, String, u32), TraceEpisode> = BTreeMap::new();
    let mut csv = csv::Reader::from_reader(reader);
    for (i, row) in csv.deserialize::<Row>().enumerate() {
        let line = i as u64 + 2;
        let bad = |why: String| TraceError::Row {
            path: name.to_string(),
            line,
            why,
        };
        let r = row.map_err(|e| bad(e.to_string()))?;
        let scene = scene_of(&r.task).ok_or_else(|| bad(format!("unknown task `{}`", r.task)))?;
        let action = match (r.a0, r.a1, r.a2, r.a3) {
            (Some(a), Some(b), Some(c), Some(d)) => Some([a, b, c, d]),
            (None, None, None, None) => None,
            _ => return Err(bad("an action with some components missing".into())),
        };
        let step = TraceStep {
            action,
            mocap: [r.mocap_x, r.mocap_y, r.mocap_z],
            grip: [r.grip_x, r.grip_y, r.grip_z],
            fingers: [r.finger_l, r.finger_r],
            block: [r.block_x, r.block_y, r.block_z],
            block_quat: [r.block_qw, r.block_qx, r.block_qy, r.block_qz],
            goal: [r.goal_x, r.goal_y, r.goal_z],
            touch: [r.touch_l != 0, r.touch_r != 0],
            block_on_table: r.block_table != 0,
            success: r.success != 0,
        };
        let key = (r.task.clone(), r.source.clone(), r.episode);
        let e = episodes.entry(key.clone()).or_insert_with(|| {
            order.push(key.clone());
            TraceEpisode {
                scene,
                source: r.source.clone(),
                episode: r.episode,
                seed: r.seed,
                steps: Vec::with_capacity(HORIZON + 1),
            }
        });
        if r.t != e.steps.len() {
            return Err(bad(format!("step {} where step {} was due", r.t, e.steps.len())));
        }
        e.steps.push(step);
    }
    order
        .into_iter()
        .map(|key| {
            let e = episodes.remove(&key).expect("every key was inserted");
            let why = if e.steps.len() != HORIZON + 1 {
                Some(format!("{} steps, not {}", e.steps.len(), HORIZON + 1))
            } else if e.steps[..HORIZON].iter().any(|s| s.action.is_none()) || e.steps[HORIZON].action.is_some() {
                Some("an action missing before the last step, or one after it".to_string())
            } else {
                None
            };
            match why {
                Some(why) => Err(TraceError::Episode {
                    path: name.to_string(),
                    task: key.0,
                    source_name: key.1,
                    episode: key.2,
                    why,
                }),
                None => Ok(e),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::task::{FetchTask, MAX_AIR_HEIGHT, MIN_BLOCK_GRIP_DISTANCE, RANGE};

    fn both() -> Vec<TraceEpisode> {
        ALL_SETS.iter().flat_map(|p| read(p).unwrap()).collect()
    }

    /// Our success rule, on the positions MuJoCo recorded, is gymnasium's `is_success` at every
    /// step of every episode.
    #[test]
    fn our_success_rule_is_gymnasiums_on_its_own_episodes() {
        let eps = both();
        assert_eq!(eps.len(), 3 * 2 * 4 * 20);
        let (mut rows, mut successes) = (0, 0);
        for e in &eps {
            let task = match e.scene {
                Scene::Push => FetchTask::Push,
                Scene::PickAndPlace => FetchTask::PickPlace,
            };
            let judge = task.judge(e.steps[0].block, e.steps[0].goal);
            for (t, s) in e.steps.iter().enumerate().skip(1) {
                assert_eq!(
                    judge.at_goal(s.block),
                    s.success,
                    "{} {} {} step {t}",
                    e.source,
                    e.episode,
                    e.seed
                );
                rows += 1;
                successes += s.success as usize;
            }
        }
        assert!(
            rows > 10_000 && successes > 500,
            "{rows} {successes}: both outcomes are exercised"
        );
    }

    /// gymnasium's resets lie in the ranges the task module draws from, the grip starts where
    /// the scene says, and the goal's height is the block's rest (or above it, in Pick & Place).
    #[test]
    fn gymnasiums_resets_lie_in_our_ranges() {
        for e in both() {
            let s0 = &e.steps[0];
            let g = e.scene.initial_grip();
            // The reset's grip is the set-up's to 0.03 mm (the reset restores a state saved a
            // step apart from where gymnasium reads the set-up's grip, which its draws use).
            for k in 0..3 {
                assert!((s0.grip[k] - g[k]).abs() < 1e-4, "{:?} vs {g:?}", s0.grip);
            }
            let d = (s0.block[0] - g[0]).hypot(s0.block[1] - g[1]);
            assert!(d >= MIN_BLOCK_GRIP_DISTANCE - 1e-6 && (s0.block[0] - g[0]).abs() <= RANGE + 1e-6);
            assert!((s0.goal[0] - g[0]).abs() <= RANGE + 1e-6 && (s0.goal[1] - g[1]).abs() <= RANGE + 1e-6);
            let h = s0.goal[2] - e.scene.block_height();
            match e.scene {
                Scene::Push => assert!(h.abs() < 1e-6, "{h}"),
                Scene::PickAndPlace => assert!((-1e-6..MAX_AIR_HEIGHT).contains(&h), "{h}"),
            }
            assert!(
                (s0.block[2] - e.scene.block_height()).abs() < 1e-3,
                "the block rests on the table"
            );
        }
    }

    /// Every Pick & Place episode that ends at a goal in the air was a grasp and a lift, as the
    /// detector sees it (the detector is what a plant's grasp figure will be judged by).
    #[test]
    fn goals_in_the_air_are_reached_only_by_lifting() {
        let eps = both();
        let mut aloft = 0;
        for e in eps.iter().filter(|e| e.scene == Scene::PickAndPlace) {
            let last = e.steps[HORIZON];
            if last.success && last.goal[2] > e.scene.block_height() + 0.05 {
                assert!(e.lifted_in_grasp(), "{} {}", e.source, e.seed);
                aloft += 1;
            }
        }
        assert!(aloft >= 5, "{aloft} such episodes");
    }

    #[test]
    fn malformed_files_are_refused_naming_the_line() {
        let header = "task,source,episode,seed,t,a0,a1,a2,a3,mocap_x,mocap_y,mocap_z,grip_x,grip_y,grip_z,finger_l,finger_r,block_x,block_y,block_z,block_qw,block_qx,block_qy,block_qz,goal_x,goal_y,goal_z,touch_l,touch_r,block_table,success\n";
        let row = |t: usize| format!("push,random,0,0,{t},0,0,0,0,1,1,1,1,1,1,0,0,1,1,1,1,0,0,0,1,1,1,0,0,1,0\n");
        let e = parse(format!("{header}{}{}", row(0), row(2)).as_bytes(), "x.csv").unwrap_err();
        assert!(
            e.to_string().contains("x.csv, line 3: step 2 where step 1 was due"),
            "{e}"
        );
        let e = parse(
            format!("{header}{}", row(0).replace("push,", "slide,")).as_bytes(),
            "x.csv",
        )
        .unwrap_err();
        assert!(e.to_string().contains("unknown task `slide`"), "{e}");
        let e = parse(
            format!("{header}{}", row(0).replace(",0,0,0,0,1,1,1", ",0,0,,0,1,1,1")).as_bytes(),
            "x.csv",
        )
        .unwrap_err();
        assert!(e.to_string().contains("some components missing"), "{e}");
        let e = parse(format!("{header}{}{}", row(0), row(1)).as_bytes(), "x.csv").unwrap_err();
        assert!(e.to_string().contains("2 steps, not 51"), "{e}");
        let e = read("/nonexistent/traces.csv").unwrap_err();
        assert!(e.to_string().contains("/nonexistent/traces.csv"), "{e}");
    }
}
