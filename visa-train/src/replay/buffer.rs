//! The episode replay buffer of CRL and ViSA: whole episodes, one row per episode in a
//! minibatch, the positive a geometric future truncated at the episode end and the augmented
//! state drawn by one of [`super::sampling`]'s laws (`../shared/docs/algorithm.md`).

use std::collections::VecDeque;

use rand::Rng;
use serde::{Deserialize, Serialize};
use visa_runtime::contract::{GOAL_DIM, JOINTS, STATE_DIM};

use super::sampling::{strong_unbias, truncated_geometric, Augmentation};
use super::symmetry::ClawTurn;
use crate::env::Dims;

/// One stored episode: `T + 1` states (and their achieved goals) around `T` actions, each
/// kind flat, row after row, in its [`Dims`] width.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    dims: Dims,
    /// States s_0 … s_T.
    states: Vec<f32>,
    /// Achieved goals goal(s_0) … goal(s_T).
    achieved: Vec<f32>,
    /// Actions a_0 … a_{T−1}.
    actions: Vec<f32>,
}

/// An episode's parts disagree with its widths or with each other.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("an episode of {states} states, {achieved} achieved goals and {actions} actions, of widths {dims:?}, is not T + 1 states and goals around T actions")]
pub struct MalformedEpisode {
    /// States given.
    pub states: usize,
    /// Achieved goals given.
    pub achieved: usize,
    /// Actions given.
    pub actions: usize,
    /// The widths.
    pub dims: Dims,
}

impl Episode {
    /// An episode at its first state s_0 with goal(s_0). Panics on rows of other widths
    /// than `dims` (a caller's bug, not data).
    pub fn start(dims: Dims, state: &[f32], achieved: &[f32]) -> Episode {
        assert_eq!(
            (state.len(), achieved.len()),
            (dims.state, dims.goal),
            "rows of {dims:?}"
        );
        Episode {
            dims,
            states: state.to_vec(),
            achieved: achieved.to_vec(),
            actions: Vec::new(),
        }
    }

    /// Appends action a_t and the state s_{t+1} (with its goal) it led to. Panics on rows
    /// of other widths.
    pub fn step(&mut self, action: &[f32], state: &[f32], achieved: &[f32]) {
        let d = self.dims;
        assert_eq!(
            (action.len(), state.len(), achieved.len()),
            (d.action, d.state, d.goal),
            "rows of {d:?}"
        );
        self.actions.extend_from_slice(action);
        self.states.extend_from_slice(state);
        self.achieved.extend_from_slice(achieved);
    }

    /// An episode from its rows (the states, their goals and the actions between them).
    pub fn from_rows<S: AsRef<[f32]>, G: AsRef<[f32]>, A: AsRef<[f32]>>(
        dims: Dims,
        states: &[S],
        achieved: &[G],
        actions: &[A],
    ) -> Result<Episode, MalformedEpisode> {
        let malformed = MalformedEpisode {
            states: states.len(),
            achieved: achieved.len(),
            actions: actions.len(),
            dims,
        };
        let widths_ok = states.iter().all(|r| r.as_ref().len() == dims.state)
            && achieved.iter().all(|r| r.as_ref().len() == dims.goal)
            && actions.iter().all(|r| r.as_ref().len() == dims.action);
        if states.len() != actions.len() + 1 || achieved.len() != states.len() || !widths_ok {
            return Err(malformed);
        }
        let flat = |rows: &[&[f32]]| rows.concat();
        Ok(Episode {
            dims,
            states: flat(&states.iter().map(AsRef::as_ref).collect::<Vec<_>>()),
            achieved: flat(&achieved.iter().map(AsRef::as_ref).collect::<Vec<_>>()),
            actions: flat(&actions.iter().map(AsRef::as_ref).collect::<Vec<_>>()),
        })
    }

    /// Its widths.
    pub fn dims(&self) -> Dims {
        self.dims
    }

    /// Transitions in the episode.
    pub fn len(&self) -> usize {
        self.actions.len() / self.dims.action
    }

    /// Whether it has no transition.
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    /// State s_t, t = 0 … T.
    pub fn state(&self, t: usize) -> &[f32] {
        &self.states[t * self.dims.state..(t + 1) * self.dims.state]
    }

    /// goal(s_t), t = 0 … T.
    pub fn achieved(&self, t: usize) -> &[f32] {
        &self.achieved[t * self.dims.goal..(t + 1) * self.dims.goal]
    }

    /// Action a_t, t = 0 … T − 1.
    pub fn action(&self, t: usize) -> &[f32] {
        &self.actions[t * self.dims.action..(t + 1) * self.dims.action]
    }

    /// The last state, s_T.
    pub fn last_state(&self) -> &[f32] {
        self.state(self.len())
    }

    /// The states s_0 … s_T.
    pub fn states(&self) -> impl ExactSizeIterator<Item = &[f32]> {
        self.states.chunks_exact(self.dims.state)
    }

    /// The actions a_0 … a_{T−1}.
    pub fn actions(&self) -> impl ExactSizeIterator<Item = &[f32]> {
        self.actions.chunks_exact(self.dims.action)
    }

    fn well_formed(&self) -> bool {
        let d = self.dims;
        let t = self.len();
        self.actions.len() == t * d.action
            && self.states.len() == (t + 1) * d.state
            && self.achieved.len() == (t + 1) * d.goal
    }
}

/// One minibatch row.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// Anchor state s_t.
    pub state: Vec<f32>,
    /// Anchor action a_t.
    pub action: Vec<f32>,
    /// The next state s_{t+1} (C-learning's bootstrap).
    pub next_state: Vec<f32>,
    /// goal(s_{t+1}) (C-learning's positive).
    pub next_goal: Vec<f32>,
    /// goal(s_v) of the positive future state.
    pub future_goal: Vec<f32>,
    /// goal(s_a) of the augmented state.
    pub augmented_goal: Vec<f32>,
    /// goal(s_a′), a second augmented state of the same episode and positive (the
    /// conditional CLUB's negative, [`ReplayBuffer::redraw_augmented`]); `augmented_goal`
    /// until redrawn.
    pub alt_augmented_goal: Vec<f32>,
    /// (episode, t, v, a) indices, for coverage statistics.
    pub indices: (usize, usize, usize, usize),
}

impl Row {
    /// Turns the row in place into the same transition with the whole scene turned by `sym`
    /// (one of the claw's three symmetric poses, [`ClawTurn`]): states, action and goals move
    /// together, so the row stays a transition the claw could have made and its positive
    /// stays its positive. In place, since it runs on every row of the claw's minibatches.
    /// Panics on a row that is not the claw's.
    pub fn turn(&mut self, sym: ClawTurn) {
        fn claw<const N: usize>(v: &[f32]) -> [f32; N] {
            v.try_into().expect("a claw row")
        }
        for s in [&mut self.state, &mut self.next_state] {
            let turned = sym.state(&claw::<STATE_DIM>(s));
            s.copy_from_slice(&turned);
        }
        let action = sym.joints(&claw::<JOINTS>(&self.action));
        self.action.copy_from_slice(&action);
        for g in [
            &mut self.next_goal,
            &mut self.future_goal,
            &mut self.augmented_goal,
            &mut self.alt_augmented_goal,
        ] {
            let turned = sym.goal(&claw::<GOAL_DIM>(g));
            g.copy_from_slice(&turned);
        }
    }
}

/// [`ReplayBuffer`] as checkpoints before v16 hold it: the claw's episodes in fixed-width
/// rows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct ReplayBufferV15 {
    episodes: VecDeque<EpisodeV15>,
    capacity: usize,
    transitions: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct EpisodeV15 {
    states: Vec<[f32; STATE_DIM]>,
    achieved: Vec<[f32; GOAL_DIM]>,
    actions: Vec<[f32; JOINTS]>,
}

impl TryFrom<ReplayBufferV15> for ReplayBuffer {
    type Error = MalformedEpisode;

    fn try_from(old: ReplayBufferV15) -> Result<ReplayBuffer, MalformedEpisode> {
        let mut b = ReplayBuffer::new(old.capacity);
        for e in old.episodes {
            b.episodes
                .push_back(Episode::from_rows(Dims::CLAW, &e.states, &e.achieved, &e.actions)?);
        }
        b.transitions = old.transitions;
        Ok(b)
    }
}

#[cfg(test)]
impl From<ReplayBuffer> for ReplayBufferV15 {
    fn from(b: ReplayBuffer) -> ReplayBufferV15 {
        fn rows<const N: usize>(v: &[f32]) -> Vec<[f32; N]> {
            v.chunks_exact(N).map(|r| r.try_into().expect("N wide")).collect()
        }
        ReplayBufferV15 {
            episodes: b
                .episodes
                .iter()
                .map(|e| EpisodeV15 {
                    states: rows(&e.states),
                    achieved: rows(&e.achieved),
                    actions: rows(&e.actions),
                })
                .collect(),
            capacity: b.capacity,
            transitions: b.transitions,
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
        if e.is_empty() || !e.well_formed() {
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
    pub fn sample_inputs(&self, n: usize, seed: u64) -> Vec<(Vec<f32>, Vec<f32>)> {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        if self.episodes.is_empty() {
            return Vec::new();
        }
        (0..n)
            .map(|_| {
                let e = &self.episodes[rng.random_range(0..self.episodes.len())];
                let t = rng.random_range(0..e.len() + 1);
                (e.state(t).to_vec(), e.achieved(e.len()).to_vec())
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
    fn augmented(&self, ei: usize, v: usize, rng: &mut impl Rng, gamma: f64, aug: Augmentation) -> (usize, Vec<f32>) {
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
            o.achieved(rng.random_range(0..o.len() + 1)).to_vec()
        } else {
            e.achieved(a).to_vec()
        };
        (a, goal)
    }

    /// The row of episode `ei` at anchor t and positive v, with its augmented state.
    fn row(&self, ei: usize, t: usize, v: usize, rng: &mut impl Rng, gamma: f64, aug: Augmentation) -> Row {
        let e = &self.episodes[ei];
        let (a, augmented_goal) = self.augmented(ei, v, rng, gamma, aug);
        Row {
            state: e.state(t).to_vec(),
            action: e.action(t).to_vec(),
            next_state: e.state(t + 1).to_vec(),
            next_goal: e.achieved(t + 1).to_vec(),
            future_goal: e.achieved(v).to_vec(),
            alt_augmented_goal: augmented_goal.clone(),
            augmented_goal,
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
        let states: Vec<[f32; STATE_DIM]> = (0..=len).map(|t| [id * 1000.0 + t as f32; STATE_DIM]).collect();
        let achieved: Vec<[f32; GOAL_DIM]> = (0..=len).map(|t| [id, t as f32]).collect();
        let actions: Vec<[f32; JOINTS]> = (0..len).map(|t| [t as f32; JOINTS]).collect();
        Episode::from_rows(Dims::CLAW, &states, &achieved, &actions).unwrap()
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
        bad.states.truncate(bad.states.len() - STATE_DIM);
        assert!(!buf.push(bad), "malformed episodes are refused");
        let short = Episode::from_rows(
            Dims::CLAW,
            &[[0.0f32; STATE_DIM]],
            &[[0.0f32; GOAL_DIM]],
            &[[0.0f32; JOINTS]],
        );
        assert_eq!(short.unwrap_err().states, 1, "T + 1 states around T actions");
        let narrow = Episode::from_rows(
            Dims::CLAW,
            &[[0.0f32; 3]; 2],
            &[[0.0f32; GOAL_DIM]; 2],
            &[[0.0f32; JOINTS]],
        );
        assert!(narrow.is_err(), "rows of other widths are refused");
        assert_eq!(Augmentation::from_name("random-goal"), Some(Augmentation::RandomGoal));
        assert!(Augmentation::NAMES.iter().all(|n| Augmentation::from_name(n).is_some()));
    }
}
