//! Block paths recorded in another simulator, judged by fetch-sim's task rules
//! (`visa-train eval --paths`). The Hard variants' rules are about the whole path and have one
//! definition, `fetch_sim::task`; so MuJoCo's episodes (written by
//! `scripts/fetch_policy_mujoco.py --paths`) come here to be judged rather than having the
//! rules written a second time in Python.
//!
//! The file is CSV with the header [`PATHS_HEADER`]: one row per block position, the reset's
//! (step 0) and then one after each of the episode's [`HORIZON`] actions, an episode's rows
//! together and in order, its goal on every row. Anything else (a missing or repeated step, a
//! goal that changes within an episode, a number that is not finite, a truncated last
//! episode) is refused with the line it was found on: a path judged from part of an episode
//! would be a wrong verdict, not a missing one.

use fetch_sim::task::{FetchTask, HORIZON};

use super::eval::{DistanceBin, EpisodeOutcome};
use crate::env::Sim;

/// The header of a paths file.
pub const PATHS_HEADER: [&str; 8] = [
    "seed", "step", "block_x", "block_y", "block_z", "goal_x", "goal_y", "goal_z",
];

/// One episode's recorded block positions, m.
#[derive(Debug, Clone, PartialEq)]
pub struct BlockPath {
    /// The episode's reset seed (the other simulator's, or ours where the episode is paired).
    pub seed: u64,
    /// The goal.
    pub goal: [f64; 3],
    /// The block at the reset, then after each action: `HORIZON + 1` positions.
    pub blocks: Vec<[f64; 3]>,
}

/// Why a paths file cannot be judged.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PathsError {
    /// The first line is not [`PATHS_HEADER`].
    #[error("line 1: the header is `{found}`, expected `{}`", PATHS_HEADER.join(","))]
    Header {
        /// What the first line held.
        found: String,
    },
    /// A row that breaks the format.
    #[error("line {line}: {reason}")]
    Row {
        /// The line, from 1 (the header's).
        line: u64,
        /// What is wrong with it.
        reason: String,
    },
    /// The file holds no episode.
    #[error("no episodes after the header")]
    Empty,
}

fn row_error(line: u64, reason: impl Into<String>) -> PathsError {
    PathsError::Row {
        line,
        reason: reason.into(),
    }
}

/// Reads a paths file's text.
pub fn parse_paths(text: &str) -> Result<Vec<BlockPath>, PathsError> {
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .flexible(true)
        .from_reader(text.as_bytes());
    let header = reader.headers().map_err(|e| row_error(1, e.to_string()))?;
    if header.iter().ne(PATHS_HEADER) {
        return Err(PathsError::Header {
            found: header.iter().collect::<Vec<_>>().join(","),
        });
    }
    let mut paths: Vec<BlockPath> = Vec::new();
    let mut last_line = 1;
    for record in reader.records() {
        let record = record.map_err(|e| {
            let line = e.position().map_or(last_line + 1, |p| p.line());
            row_error(line, e.to_string())
        })?;
        let line = record.position().map_or(last_line + 1, |p| p.line());
        last_line = line;
        if record.len() != PATHS_HEADER.len() {
            return Err(row_error(
                line,
                format!("{} fields, expected {}", record.len(), PATHS_HEADER.len()),
            ));
        }
        let int = |k: usize| {
            record[k].trim().parse::<u64>().map_err(|_| {
                row_error(
                    line,
                    format!("{} `{}` is not a whole number", PATHS_HEADER[k], cut(&record[k])),
                )
            })
        };
        let num = |k: usize| match record[k].trim().parse::<f64>() {
            Ok(x) if x.is_finite() => Ok(x),
            _ => Err(row_error(
                line,
                format!("{} `{}` is not a finite number", PATHS_HEADER[k], cut(&record[k])),
            )),
        };
        let (seed, step) = (int(0)?, int(1)?);
        let block = [num(2)?, num(3)?, num(4)?];
        let goal = [num(5)?, num(6)?, num(7)?];
        match paths.last_mut() {
            Some(p) if p.blocks.len() <= HORIZON => {
                if seed != p.seed {
                    return Err(row_error(
                        line,
                        format!(
                            "episode {} ends after step {} of {HORIZON} (seed {seed} begins)",
                            p.seed,
                            p.blocks.len() - 1
                        ),
                    ));
                }
                if step != p.blocks.len() as u64 {
                    return Err(row_error(line, format!("step {step}, expected {}", p.blocks.len())));
                }
                if goal != p.goal {
                    return Err(row_error(
                        line,
                        format!("the goal of episode {seed} changes at step {step}"),
                    ));
                }
                p.blocks.push(block);
            }
            _ => {
                if step != 0 {
                    return Err(row_error(line, format!("episode {seed} starts at step {step}, not 0")));
                }
                paths.push(BlockPath {
                    seed,
                    goal,
                    blocks: vec![block],
                });
            }
        }
    }
    match paths.last() {
        None => Err(PathsError::Empty),
        Some(p) if p.blocks.len() <= HORIZON => Err(row_error(
            last_line,
            format!(
                "the file ends in episode {} after step {} of {HORIZON} (truncated?)",
                p.seed,
                p.blocks.len() - 1
            ),
        )),
        Some(_) => Ok(paths),
    }
}

/// A field shown in an error, cut to 40 characters.
fn cut(s: &str) -> String {
    s.chars().take(40).collect()
}

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    a.iter().zip(&b).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt()
}

/// Each path's outcome under `task`'s rules, as `eval` reports its own episodes: success (at
/// the goal at the end, no Hard rule broken), the final block-to-goal distance, and the
/// goal-distance bin of the start. A path with no positions has no outcome (
/// [`parse_paths`] never makes one).
pub fn judge_paths(task: FetchTask, paths: &[BlockPath]) -> Vec<EpisodeOutcome> {
    let edges = Sim::Fetch(task).distance_edges();
    let f32s = |p: [f64; 3]| p.iter().map(|&x| x as f32).collect::<Vec<f32>>();
    paths
        .iter()
        .filter_map(|p| {
            let judge = task.judge_path(p.goal, &p.blocks)?;
            let (start, end) = (p.blocks[0], *p.blocks.last()?);
            let goal_distance = distance(start, p.goal);
            let success = judge.success(end);
            Some(EpisodeOutcome {
                seed: p.seed,
                achieved_start: f32s(start),
                goal_start: f32s(p.goal),
                goal_final: f32s(p.goal),
                achieved_final: f32s(end),
                goal_distance,
                distance_bin: DistanceBin::of(goal_distance, edges),
                final_error: distance(end, p.goal),
                success,
                success_unit_circle: success,
                diverged: false,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    use super::*;

    fn write(paths: &[BlockPath]) -> String {
        let mut s = PATHS_HEADER.join(",") + "\n";
        for p in paths {
            for (step, b) in p.blocks.iter().enumerate() {
                s += &format!(
                    "{},{step},{},{},{},{},{},{}\n",
                    p.seed, b[0], b[1], b[2], p.goal[0], p.goal[1], p.goal[2]
                );
            }
        }
        s
    }

    fn straight(seed: u64, from: [f64; 3], to: [f64; 3], detour: f64) -> BlockPath {
        let blocks = (0..=HORIZON)
            .map(|t| {
                let s = t as f64 / HORIZON as f64;
                let bump = detour * (std::f64::consts::PI * s).sin();
                [
                    from[0] + s * (to[0] - from[0]),
                    from[1] + s * (to[1] - from[1]) + bump,
                    from[2],
                ]
            })
            .collect();
        BlockPath { seed, goal: to, blocks }
    }

    #[test]
    fn the_hard_rule_fails_a_detour_that_the_plain_rule_lets_through() {
        let (a, b) = ([1.2, 0.7, 0.4247], [1.4, 0.8, 0.4247]);
        let paths = [
            straight(1, a, b, 0.0),
            straight(2, a, b, 0.12),
            straight(3, a, [1.6, 0.8, 0.4247], 0.0),
        ];
        let text = write(&paths);
        let read = parse_paths(&text).unwrap();
        assert_eq!(read, paths);
        let plain = judge_paths(FetchTask::Push, &read);
        let hard = judge_paths(FetchTask::PushHard, &read);
        assert_eq!(plain.iter().map(|o| o.success).collect::<Vec<_>>(), [true, true, true]);
        assert_eq!(hard.iter().map(|o| o.success).collect::<Vec<_>>(), [true, false, true]);
        assert_eq!(plain[0].distance_bin, DistanceBin::Far, "0.22 m from the goal");
    }

    #[test]
    fn broken_files_are_refused_with_their_line() {
        let (a, b) = ([1.2, 0.7, 0.4247], [1.4, 0.8, 0.4247]);
        let good = write(&[straight(7, a, b, 0.0), straight(8, a, b, 0.0)]);
        let lines: Vec<&str> = good.lines().collect();
        let join = |ls: &[&str]| ls.join("\n") + "\n";
        // Truncated in the last episode.
        let e = parse_paths(&join(&lines[..lines.len() - 1])).unwrap_err().to_string();
        assert!(e.contains("truncated") && e.contains("episode 8"), "{e}");
        // A step missing in the first.
        let mut gap = lines.clone();
        gap.remove(10);
        let e = parse_paths(&join(&gap)).unwrap_err().to_string();
        assert!(e.starts_with("line 11: step 10, expected 9"), "{e}");
        // The first episode cut short by the second.
        let mut short = lines.clone();
        short.remove(HORIZON + 1);
        let e = parse_paths(&join(&short)).unwrap_err().to_string();
        assert!(e.contains("episode 7 ends after step 49"), "{e}");
        // A goal that moves, a NaN, a wrong header, nothing.
        let moved = good.replacen(",1.4,0.8,0.4247\n", ",1.5,0.8,0.4247\n", 1);
        assert!(parse_paths(&moved)
            .unwrap_err()
            .to_string()
            .contains("changes at step 1"));
        let nan = good.replacen("1.2,0.7", "NaN,0.7", 1);
        let e = parse_paths(&nan).unwrap_err().to_string();
        assert!(e.starts_with("line 2: block_x `NaN`"), "{e}");
        assert!(matches!(parse_paths("seed,step\n"), Err(PathsError::Header { .. })));
        assert_eq!(parse_paths(&(PATHS_HEADER.join(",") + "\n")), Err(PathsError::Empty));
        assert!(parse_paths("").is_err());
    }

    /// Seeded property test: well-formed files round-trip; mangled ones (lines dropped,
    /// swapped or garbled, fields cut) are refused or read, never a panic.
    #[test]
    fn paths_round_trip_and_mangled_files_never_panic() {
        let mut rng = StdRng::seed_from_u64(31);
        for _ in 0..300 {
            let n = rng.random_range(1..4);
            let paths: Vec<BlockPath> = (0..n)
                .map(|k| BlockPath {
                    seed: rng.random_range(0..u64::MAX / 2) + k,
                    goal: [rng.random_range(1.0..1.6), rng.random_range(0.4..1.1), 0.4247],
                    blocks: (0..=HORIZON)
                        .map(|_| {
                            [
                                rng.random_range(-2.0..2.0),
                                rng.random_range(-2.0..2.0),
                                rng.random_range(-1.0..1.0),
                            ]
                        })
                        .collect(),
                })
                .collect();
            let text = write(&paths);
            assert_eq!(parse_paths(&text).unwrap(), paths);
            let mut lines: Vec<String> = text.lines().map(String::from).collect();
            for _ in 0..rng.random_range(1..4) {
                let i = rng.random_range(0..lines.len());
                match rng.random_range(0..4) {
                    0 => {
                        lines.remove(i);
                    }
                    1 => {
                        let j = rng.random_range(0..lines.len());
                        lines.swap(i, j);
                    }
                    2 => {
                        let cut = rng.random_range(0..=lines[i].len());
                        lines[i].truncate(cut);
                    }
                    _ => {
                        let bytes: Vec<u8> = (0..rng.random_range(0..30))
                            .map(|_| rng.random_range(32..127u8))
                            .collect();
                        lines[i] = String::from_utf8(bytes).unwrap();
                    }
                }
                if lines.is_empty() {
                    break;
                }
            }
            let _ = parse_paths(&(lines.join("\n") + "\n"));
        }
    }
}
