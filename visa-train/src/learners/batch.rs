//! One minibatch of replay rows, packed column block by column block.

use rand::Rng;
use visa_runtime::contract::{GOAL_DIM, JOINTS, STATE_DIM};

use crate::replay::Row;

/// One minibatch, column blocks row-major.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Batch {
    /// Rows.
    pub rows: usize,
    /// s_t, `rows × 20`.
    pub state: Vec<f32>,
    /// a_t, `rows × 9`.
    pub action: Vec<f32>,
    /// goal(s_v), `rows × 2`.
    pub future_goal: Vec<f32>,
    /// goal(s_a), `rows × 2`.
    pub augmented_goal: Vec<f32>,
    /// goal(s_a′), a second draw from p(s_a | s_v) (`--safe conditional`'s negative), `rows × 2`.
    pub alt_augmented_goal: Vec<f32>,
    /// s_{t+1}, `rows × 20`.
    pub next_state: Vec<f32>,
    /// goal(s_{t+1}), `rows × 2`.
    pub next_goal: Vec<f32>,
}

impl Batch {
    /// Packs replay rows.
    pub fn from_rows(rows: &[Row]) -> Batch {
        Batch {
            rows: rows.len(),
            state: rows.iter().flat_map(|r| r.state).collect(),
            action: rows.iter().flat_map(|r| r.action).collect(),
            future_goal: rows.iter().flat_map(|r| r.future_goal).collect(),
            augmented_goal: rows.iter().flat_map(|r| r.augmented_goal).collect(),
            alt_augmented_goal: rows.iter().flat_map(|r| r.alt_augmented_goal).collect(),
            next_state: rows.iter().flat_map(|r| r.next_state).collect(),
            next_goal: rows.iter().flat_map(|r| r.next_goal).collect(),
        }
    }

    /// A batch of random values in the standard shapes (benchmarks and tests).
    pub fn random(rows: usize, rng: &mut impl Rng) -> Batch {
        let mut v = |w: usize, lo: f32, hi: f32| (0..rows * w).map(|_| rng.random_range(lo..hi)).collect();
        Batch {
            rows,
            state: v(STATE_DIM, -1.0, 1.0),
            action: v(JOINTS, -1.0, 1.0),
            future_goal: v(GOAL_DIM, -1.0, 1.0),
            augmented_goal: v(GOAL_DIM, -1.0, 1.0),
            next_state: v(STATE_DIM, -1.0, 1.0),
            next_goal: v(GOAL_DIM, -1.0, 1.0),
            alt_augmented_goal: v(GOAL_DIM, -1.0, 1.0),
        }
    }

    /// Row of the goal the actor is trained toward: its own future goal, or (for the last
    /// `frac` of the rows) the next row's, i.e. another episode's.
    pub(crate) fn actor_goal_row(&self, i: usize, frac: f64) -> usize {
        let own = self.rows - (self.rows as f64 * frac).round() as usize;
        if i < own {
            i
        } else {
            (i + 1) % self.rows
        }
    }
}
