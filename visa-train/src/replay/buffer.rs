//! The episode replay buffer of CRL and ViSA: whole episodes, one row per episode in a
//! minibatch, the positive a geometric future truncated at the episode end and the augmented
//! state drawn by one of [`super::sampling`]'s laws (`../shared/docs/algorithm.md`).

use std::collections::VecDeque;

use rand::Rng;
use serde::{Deserialize, Serialize};
use visa_runtime::contract::{GOAL_DIM, JOINTS, STATE_DIM};

use super::sampling::{strong_unbias, truncated_geometric, Augmentation};
use super::symmetry::ClawTurn;

/// One stored episode: `T + 1` states (and their achieved goals) around `T` actions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    /// States s_0 … s_T.
    pub states: Vec<[f32; STATE_DIM]>,
    /// Achieved goals goal(s_0) … goal(s_T).
    pub achieved: Vec<[f32; GOAL_DIM]>,
    /// Actions a_0 … a_{T−1}.
    pub actions: Vec<[f32; JOINTS]>,
}

impl Episode {
    /// Transitions in the episode.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    /// Whether it has no transition.
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }
}

/// One minibatch row.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    /// Anchor state s_t.
    pub state: [f32; STATE_DIM],
    /// Anchor action a_t.
    pub action: [f32; JOINTS],
    /// The next state s_{t+1} (C-learning's bootstrap).
    pub next_state: [f32; STATE_DIM],
    /// goal(s_{t+1}) (C-learning's positive).
    pub next_goal: [f32; GOAL_DIM],
    /// goal(s_v) of the positive future state.
    pub future_goal: [f32; GOAL_DIM],
    /// goal(s_a) of the augmented state.
    pub augmented_goal: [f32; GOAL_DIM],
    /// goal(s_a′), a second augmented state of the same episode and positive (the
    /// conditional CLUB's negative, [`ReplayBuffer::redraw_augmented`]); `augmented_goal`
    /// until redrawn.
    pub alt_augmented_goal: [f32; GOAL_DIM],
    /// (episode, t, v, a) indices, for coverage statistics.
    pub indices: (usize, usize, usize, usize),
}

impl Row {
    /// The same transition with the whole scene turned by `sym` (one of the claw's three
    /// symmetric poses, [`ClawTurn`]): states, action and goals move together, so the row stays
    /// a transition the claw could have made and its positive stays its positive.
    pub fn turned(&self, sym: ClawTurn) -> Row {
        Row {
            state: sym.state(&self.state),
            action: sym.joints(&self.action),
            next_state: sym.state(&self.next_state),
            next_goal: sym.goal(&self.next_goal),
            future_goal: sym.goal(&self.future_goal),
            augmented_goal: sym.goal(&self.augmented_goal),
            alt_augmented_goal: sym.goal(&self.alt_augmented_goal),
            indices: self.indices,
        }
    }
}

/// Why a batch cannot be drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SampleError {
    /// Each row needs its own episode.
    #[error("a batch of {batch} rows needs {batch} episodes with a transition; the buffer holds {episodes}")]
    TooFewEpisodes {
        /// Rows asked for.
        batch: usize,
        /// Usable episodes.
        episodes: usize,
    },
}

/// Whole episodes, first in first out, up to a number of transitions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReplayBuffer {
    episodes: VecDeque<Episode>,
    capacity: usize,
    transitions: usize,
}

impl ReplayBuffer {
    /// A buffer holding up to `capacity` transitions.
    pub fn new(capacity: usize) -> ReplayBuffer {
        ReplayBuffer {
            episodes: VecDeque::new(),
            capacity,
            transitions: 0,
        }
    }

    /// Transitions stored.
    pub fn transitions(&self) -> usize {
        self.transitions
    }

    /// Episodes stored.
    pub fn episodes(&self) -> usize {
        self.episodes.len()
    }

    /// Adds an episode, dropping the oldest ones to stay within capacity. Empty episodes and
    /// malformed ones (state count ≠ actions + 1) are refused.
    pub fn push(&mut self, e: Episode) -> bool {
        if e.is_empty() || e.states.len() != e.actions.len() + 1 || e.achieved.len() != e.states.len() {
            return false;
        }
        self.transitions += e.len();
        self.episodes.push_back(e);
        while self.transitions > self.capacity && self.episodes.len() > 1 {
            let old = self.episodes.pop_front().expect("non-empty");
            self.transitions -= old.len();
        }
        true
    }

    /// Up to `n` stored (state, desired goal) pairs, spread over the buffer, with the goal of
    /// each taken from its episode's final achieved goal (inputs for measuring a policy).
    pub fn sample_inputs(&self, n: usize, seed: u64) -> Vec<([f32; STATE_DIM], [f32; GOAL_DIM])> {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        if self.episodes.is_empty() {
            return Vec::new();
        }
        (0..n)
            .map(|_| {
                let e = &self.episodes[rng.random_range(0..self.episodes.len())];
                let t = rng.random_range(0..e.states.len());
                (e.states[t], *e.achieved.last().expect("non-empty episode"))
            })
            .collect()
    }

    /// Draws `batch` rows, each from a different episode: anchor t uniform, positive
    /// v = t + k with k truncated-geometric(γ), augmented a by `aug`.
    pub fn sample(
        &self,
        rng: &mut impl Rng,
        batch: usize,
        gamma: f64,
        aug: Augmentation,
    ) -> Result<Vec<Row>, SampleError> {
        let n = self.episodes.len();
        if n < batch {
            return Err(SampleError::TooFewEpisodes { batch, episodes: n });
        }
        let picks = rand::seq::index::sample(rng, n, batch);
        Ok(picks
            .iter()
            .map(|ei| {
                let (t, v) = self.anchor(ei, rng, gamma);
                self.row(ei, t, v, rng, gamma, aug)
            })
            .collect())
    }

    /// Anchor t uniform in episode `ei` and its positive v = t + truncated-geometric(γ).
    fn anchor(&self, ei: usize, rng: &mut impl Rng, gamma: f64) -> (usize, usize) {
        let big_t = self.episodes[ei].len();
        let t = rng.random_range(0..big_t);
        (t, t + truncated_geometric(rng, gamma, big_t - t))
    }

    /// Draws each row's `alt_augmented_goal` afresh from p(s_a | s_v): the same episode and
    /// positive, by `aug` (for `--safe conditional`). Call it on rows just drawn from this
    /// buffer, before any symmetry maps them.
    pub fn redraw_augmented(&self, rows: &mut [Row], rng: &mut impl Rng, gamma: f64, aug: Augmentation) {
        for r in rows {
            let (ei, _, v, _) = r.indices;
            r.alt_augmented_goal = self.augmented(ei, v, rng, gamma, aug).1;
        }
    }

    /// The augmented state's index (`usize::MAX` for another episode's) and goal for the
    /// positive v of episode `ei`.
    fn augmented(
        &self,
        ei: usize,
        v: usize,
        rng: &mut impl Rng,
        gamma: f64,
        aug: Augmentation,
    ) -> (usize, [f32; GOAL_DIM]) {
        let n = self.episodes.len();
        let e = &self.episodes[ei];
        let big_t = e.len();
        // Future-based distributions draw after v; with v the last index, s_a = s_v.
        let a = match aug {
            Augmentation::RandomTime => rng.random_range(0..=big_t),
            Augmentation::RandomGoal => usize::MAX,
            _ if v == big_t => v,
            Augmentation::Strong | Augmentation::OnlyAugment => v + strong_unbias(rng, gamma, big_t - v),
            Augmentation::Weak => v + truncated_geometric(rng, gamma, big_t - v),
            Augmentation::Middle => v + truncated_geometric(rng, 0.995, big_t - v),
        };
        let goal = if a == usize::MAX {
            // Another episode's random state (the same one when it is the only episode).
            let other = if n > 1 { (ei + rng.random_range(1..n)) % n } else { ei };
            let o = &self.episodes[other];
            o.achieved[rng.random_range(0..o.achieved.len())]
        } else {
            e.achieved[a]
        };
        (a, goal)
    }

    /// The row of episode `ei` at anchor t and positive v, with its augmented state.
    fn row(&self, ei: usize, t: usize, v: usize, rng: &mut impl Rng, gamma: f64, aug: Augmentation) -> Row {
        let e = &self.episodes[ei];
        let (a, augmented_goal) = self.augmented(ei, v, rng, gamma, aug);
        Row {
            state: e.states[t],
            action: e.actions[t],
            next_state: e.states[t + 1],
            next_goal: e.achieved[t + 1],
            future_goal: e.achieved[v],
            augmented_goal,
            alt_augmented_goal: augmented_goal,
            indices: (ei, t, v, if a == usize::MAX { 0 } else { a }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::SeedableRng;

    fn episode(id: f32, len: usize) -> Episode {
        Episode {
            states: (0..=len).map(|t| [id * 1000.0 + t as f32; STATE_DIM]).collect(),
            achieved: (0..=len).map(|t| [id, t as f32]).collect(),
            actions: (0..len).map(|t| [t as f32; JOINTS]).collect(),
        }
    }

    #[test]
    fn rows_come_from_distinct_episodes_and_respect_the_end() {
        let mut buf = ReplayBuffer::new(10_000);
        for i in 0..50 {
            assert!(buf.push(episode(i as f32, 40)));
        }
        let mut rng = StdRng::seed_from_u64(3);
        for aug in Augmentation::ALL {
            for _ in 0..50 {
                let rows = buf.sample(&mut rng, 32, 0.99, aug).unwrap();
                let mut eps: Vec<usize> = rows.iter().map(|r| r.indices.0).collect();
                eps.sort_unstable();
                eps.dedup();
                assert_eq!(eps.len(), 32, "one row per episode");
                for r in &rows {
                    let (e, t, v, a) = r.indices;
                    assert!(t < 40 && v > t && v <= 40, "{aug:?}: t={t} v={v}");
                    assert_eq!(r.future_goal, [e as f32, v as f32]);
                    assert_eq!(r.state[0], e as f32 * 1000.0 + t as f32);
                    match aug {
                        Augmentation::RandomTime => assert!(a <= 40),
                        Augmentation::RandomGoal => assert_ne!(r.augmented_goal[0], e as f32, "from another episode"),
                        _ => {
                            assert!(a >= v && a <= 40);
                            assert!(a > v || v == 40, "strictly later unless v is the last index");
                            assert_eq!(r.augmented_goal, [e as f32, a as f32]);
                        }
                    }
                }
            }
        }
        assert_eq!(
            buf.sample(&mut rng, 64, 0.99, Augmentation::Strong).unwrap_err(),
            SampleError::TooFewEpisodes {
                batch: 64,
                episodes: 50
            }
        );
    }

    #[test]
    fn capacity_drops_the_oldest_episodes() {
        let mut buf = ReplayBuffer::new(100);
        for i in 0..5 {
            buf.push(episode(i as f32, 40));
        }
        assert_eq!((buf.episodes(), buf.transitions()), (2, 80));
        assert!(!buf.push(episode(9.0, 0)), "empty episodes are refused");
        let mut bad = episode(9.0, 3);
        bad.states.pop();
        assert!(!buf.push(bad), "malformed episodes are refused");
        assert_eq!(Augmentation::from_name("random-goal"), Some(Augmentation::RandomGoal));
        assert!(Augmentation::NAMES.iter().all(|n| Augmentation::from_name(n).is_some()));
    }
}
