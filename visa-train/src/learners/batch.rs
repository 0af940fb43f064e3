//! One minibatch of replay rows, packed column block by column block.

use rand::Rng;

use crate::env::Dims;
use crate::replay::Row;

/// One minibatch, column blocks row-major.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Batch {
    /// Rows.
    pub rows: usize,
    /// The widths of its states, goals and actions.
    pub dims: Dims,
    /// s_t, `rows × 20` for the claw.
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
    /// Packs replay rows of `dims`' widths (panics on a row of other widths: the buffer
    /// and the learner disagree).
    pub fn from_rows(rows: &[Row], dims: Dims) -> Batch {
        let pack = |field: fn(&Row) -> &[f32], width: usize| -> Vec<f32> {
            let mut out = Vec::with_capacity(rows.len() * width);
            for r in rows {
                let v = field(r);
                assert_eq!(
                    v.len(),
                    width,
                    "a replay row of other widths than the learner's {dims:?}"
                );
                out.extend_from_slice(v);
            }
            out
        };
        Batch {
            rows: rows.len(),
            dims,
            state: pack(|r| &r.state, dims.state),
            action: pack(|r| &r.action, dims.action),
            future_goal: pack(|r| &r.future_goal, dims.goal),
            augmented_goal: pack(|r| &r.augmented_goal, dims.goal),
            alt_augmented_goal: pack(|r| &r.alt_augmented_goal, dims.goal),
            next_state: pack(|r| &r.next_state, dims.state),
            next_goal: pack(|r| &r.next_goal, dims.goal),
        }
    }

    /// A batch of random values in `dims`' shapes (benchmarks and tests).
    pub fn random(rows: usize, dims: Dims, rng: &mut impl Rng) -> Batch {
        let mut v = |w: usize, lo: f32, hi: f32| (0..rows * w).map(|_| rng.random_range(lo..hi)).collect();
        Batch {
            rows,
            dims,
            state: v(dims.state, -1.0, 1.0),
            action: v(dims.action, -1.0, 1.0),
            future_goal: v(dims.goal, -1.0, 1.0),
            augmented_goal: v(dims.goal, -1.0, 1.0),
            next_state: v(dims.state, -1.0, 1.0),
            next_goal: v(dims.goal, -1.0, 1.0),
            alt_augmented_goal: v(dims.goal, -1.0, 1.0),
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
