//! A servo dead time: each target the controller sends takes over a fixed number of physics
//! steps later, however many control periods that spans. One definition for the environment
//! (a plant's dead time, a drawn latency) and for the replays that fit a plant to logs.

use std::collections::VecDeque;

use visa_runtime::contract::JOINTS;

/// The targets in flight between the controller and the servos.
#[derive(Debug, Clone, PartialEq)]
pub struct DeadTime {
    /// Physics steps from sending a target to the servos acting on it.
    steps: u64,
    /// Targets sent and not yet superseded, each with the physics step it was sent at; the
    /// front one is in force.
    sent: VecDeque<(u64, [f64; JOINTS])>,
    /// Physics steps taken.
    now: u64,
}

impl DeadTime {
    /// Servos `steps` physics steps late, holding `holding` until the first target takes over.
    pub fn new(steps: usize, holding: [f64; JOINTS]) -> DeadTime {
        DeadTime {
            steps: steps as u64,
            sent: VecDeque::from([(0, holding)]),
            now: 0,
        }
    }

    /// Sends `target` now, before the next physics step.
    pub fn send(&mut self, target: [f64; JOINTS]) {
        self.sent.push_back((self.now, target));
    }

    /// The target the servos act on during the next physics step; advances the clock a step.
    pub fn step(&mut self) -> [f64; JOINTS] {
        while self.sent.len() > 1 && self.sent[1].0 + self.steps <= self.now {
            self.sent.pop_front();
        }
        self.now += 1;
        self.sent[0].1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(x: f64) -> [f64; JOINTS] {
        [x; JOINTS]
    }

    #[test]
    fn a_prompt_servo_acts_on_each_target_at_once() {
        let mut d = DeadTime::new(0, pose(0.0));
        assert_eq!(d.step(), pose(0.0));
        d.send(pose(1.0));
        assert_eq!(d.step(), pose(1.0));
        d.send(pose(2.0));
        d.send(pose(3.0));
        assert_eq!(d.step(), pose(3.0), "the newest target sent wins");
    }

    /// Three steps late, with targets sent every two steps: two are in flight at once, and each
    /// acts exactly three steps after it was sent.
    #[test]
    fn a_late_servo_acts_on_each_target_its_dead_time_later() {
        let mut d = DeadTime::new(3, pose(0.0));
        let mut seen = Vec::new();
        for t in 0..10 {
            if t % 2 == 0 {
                d.send(pose(t as f64 + 1.0));
            }
            seen.push(d.step()[0]);
        }
        // Sent at 0, 2, 4, 6, 8 (values 1, 3, 5, 7, 9): each in force from 3 steps on.
        assert_eq!(seen, vec![0.0, 0.0, 0.0, 1.0, 1.0, 3.0, 3.0, 5.0, 5.0, 7.0]);
    }
}
