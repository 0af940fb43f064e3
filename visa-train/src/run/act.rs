//! A run's deterministic policy served one request a line, so that a peer in another language
//! can act with it: `scripts/fetch_policy_mujoco.py` runs a Fetch policy trained in our plant
//! in gymnasium-robotics' MuJoCo scene, the check that a learner has not learnt something
//! only our plant allows.
//!
//! The protocol is text, so that any language reads and writes it without a library: a request
//! is the state's numbers and then the goal's, separated by white space (`Dims::state` +
//! `Dims::goal` of them, in the trainer's layout: for Fetch, gymnasium's 25-d `observation`
//! and the 3-d `desired_goal`); the reply is one line of `Dims::action` numbers, the policy's
//! mean action tanh(μ(s, g)) in [−1, 1], before any action transform. Blank lines are
//! skipped. A malformed request ends the session with an error naming its line, so that a
//! peer's bug is never answered with an action.

use std::io::{BufRead, Write};

use crate::env::Dims;
use crate::learners::Agent;

/// Why one request line cannot be answered.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RequestError {
    /// The line holds the wrong number of fields.
    #[error("expected {expected} numbers ({state} of the state, then {goal} of the goal), got {got}")]
    Count {
        /// Fields the policy needs.
        expected: usize,
        /// Fields the line held.
        got: usize,
        /// The state's width.
        state: usize,
        /// The goal's width.
        goal: usize,
    },
    /// A field is not a number (shown cut to 40 characters).
    #[error("field {index} (`{text}`) is not a number")]
    NotANumber {
        /// The field's place on the line, from 1.
        index: usize,
        /// The field.
        text: String,
    },
    /// A field is NaN or infinite.
    #[error("field {index} is {value}: the policy takes finite numbers only")]
    NotFinite {
        /// The field's place on the line, from 1.
        index: usize,
        /// Its value.
        value: f32,
    },
}

/// Why a serving session ended early.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// Reading a request or writing a reply failed.
    #[error("policy server I/O: {0}")]
    Io(#[from] std::io::Error),
    /// A request was malformed.
    #[error("request on line {line}: {reason}")]
    Request {
        /// The request's line, from 1.
        line: usize,
        /// What is wrong with it.
        reason: RequestError,
    },
}

/// One request: the state and the goal, each in the trainer's layout.
#[derive(Debug, Clone, PartialEq)]
pub struct Request {
    /// `Dims::state` numbers.
    pub state: Vec<f32>,
    /// `Dims::goal` numbers.
    pub goal: Vec<f32>,
}

/// Parses one request line for a policy of widths `dims`.
pub fn parse_request(line: &str, dims: Dims) -> Result<Request, RequestError> {
    let fields: Vec<&str> = line.split_whitespace().collect();
    let expected = dims.state + dims.goal;
    if fields.len() != expected {
        return Err(RequestError::Count {
            expected,
            got: fields.len(),
            state: dims.state,
            goal: dims.goal,
        });
    }
    let mut values = Vec::with_capacity(expected);
    for (i, f) in fields.iter().enumerate() {
        let v: f32 = f.parse().map_err(|_| RequestError::NotANumber {
            index: i + 1,
            text: f.chars().take(40).collect(),
        })?;
        if !v.is_finite() {
            return Err(RequestError::NotFinite { index: i + 1, value: v });
        }
        values.push(v);
    }
    let goal = values.split_off(dims.state);
    Ok(Request { state: values, goal })
}

/// The reply line (without its newline) for an action: each number in Rust's shortest form
/// that reads back to the same `f32`.
pub fn format_action(action: &[f32]) -> String {
    let parts: Vec<String> = action.iter().map(|a| a.to_string()).collect();
    parts.join(" ")
}

/// Answers every request of `input` with `agent`'s mean action on `output`, flushing each
/// reply (the peer waits for it before its next step). Returns the number of requests answered.
pub fn serve(agent: &Agent, input: impl BufRead, mut output: impl Write) -> Result<usize, ServeError> {
    let dims = agent.config.dims;
    let mut answered = 0;
    for (i, line) in input.lines().enumerate() {
        let line = line?;
        if line.trim().is_empty() {
            continue;
        }
        let req = parse_request(&line, dims).map_err(|reason| ServeError::Request { line: i + 1, reason })?;
        writeln!(output, "{}", format_action(&agent.mean_action(&req.state, &req.goal)))?;
        output.flush()?;
        answered += 1;
    }
    Ok(answered)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learners::{Algo, LearnerConfig};
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    fn line_of(values: &[f32]) -> String {
        format_action(values)
    }

    #[test]
    fn a_request_splits_into_state_and_goal() {
        let values: Vec<f32> = (0..28).map(|i| i as f32 * 0.5 - 3.0).collect();
        let r = parse_request(&line_of(&values), Dims::FETCH).unwrap();
        assert_eq!(r.state, values[..25]);
        assert_eq!(r.goal, values[25..]);
        // Tabs, repeated spaces and a trailing newline's white space are all separators.
        let loose = values.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(" \t ") + " \r";
        assert_eq!(parse_request(&loose, Dims::FETCH).unwrap(), r);
    }

    #[test]
    fn malformed_requests_are_refused_with_the_reason() {
        let ok: Vec<String> = (0..22).map(|i| format!("{i}.5")).collect();
        let e = parse_request(&ok[..21].join(" "), Dims::CLAW).unwrap_err();
        assert_eq!(
            e,
            RequestError::Count {
                expected: 22,
                got: 21,
                state: 20,
                goal: 2
            }
        );
        assert!(e.to_string().contains("20 of the state, then 2 of the goal"), "{e}");
        let mut bad = ok.clone();
        bad[4] = "1.0,".into();
        assert_eq!(
            parse_request(&bad.join(" "), Dims::CLAW).unwrap_err(),
            RequestError::NotANumber {
                index: 5,
                text: "1.0,".into()
            }
        );
        for (text, value) in [("NaN", f32::NAN), ("inf", f32::INFINITY), ("-inf", f32::NEG_INFINITY)] {
            let mut bad = ok.clone();
            bad[21] = text.into();
            match parse_request(&bad.join(" "), Dims::CLAW).unwrap_err() {
                RequestError::NotFinite { index: 22, value: v } => {
                    assert!(v.is_nan() == value.is_nan() && (v.is_nan() || v == value))
                }
                other => panic!("{other:?}"),
            }
        }
        // A field too long to show is cut.
        let mut long = ok.clone();
        long[0] = "x".repeat(500);
        match parse_request(&long.join(" "), Dims::CLAW).unwrap_err() {
            RequestError::NotANumber { index: 1, text } => assert_eq!(text.len(), 40),
            other => panic!("{other:?}"),
        }
    }

    /// Property test (fixed seed, so a failure reproduces): any finite numbers written with
    /// `format_action` read back exactly, and random lines (text of the alphabet numbers are
    /// made of, and any characters at all) never panic the parser: they parse or are refused.
    #[test]
    fn requests_round_trip_and_random_lines_never_panic() {
        let mut rng = StdRng::seed_from_u64(27);
        for _ in 0..20_000 {
            let v: Vec<f32> = (0..28)
                .map(|_| match rng.random_range(0..4) {
                    0 => rng.random_range(-1.0..1.0),
                    1 => f32::from_bits(rng.random::<u32>() & 0x7f7f_ffff) * if rng.random() { 1.0 } else { -1.0 },
                    2 => 0.0,
                    _ => rng.random_range(-1e6..1e6),
                })
                .collect();
            let r = parse_request(&line_of(&v), Dims::FETCH).unwrap();
            assert_eq!([r.state, r.goal].concat(), v);
        }
        let alphabet: Vec<char> = "0123456789.-+eE \tinfNaN,x\u{00e9}".chars().collect();
        let (mut parsed, mut refused) = (0, 0);
        for _ in 0..50_000 {
            let n = rng.random_range(0..120);
            let line: String = (0..n)
                .map(|_| {
                    if rng.random_bool(0.9) {
                        alphabet[rng.random_range(0..alphabet.len())]
                    } else {
                        char::from_u32(rng.random_range(0..0x11_0000)).unwrap_or('?')
                    }
                })
                .collect();
            match parse_request(&line, Dims::CLAW) {
                Ok(r) => {
                    assert_eq!((r.state.len(), r.goal.len()), (20, 2));
                    assert!(r.state.iter().chain(&r.goal).all(|x| x.is_finite()));
                    parsed += 1;
                }
                Err(_) => refused += 1,
            }
        }
        assert!(refused > 0 && parsed + refused == 50_000);
    }

    #[test]
    fn the_server_answers_each_request_with_the_mean_action_and_stops_at_a_bad_one() {
        let agent = Agent::new(LearnerConfig::main_job_on(Algo::CrlCpc, Dims::FETCH), 3);
        let (s, g) = (vec![0.1f32; 25], vec![1.3f32, 0.7, 0.42]);
        let req = format!(
            "{}\n\n{}\n",
            line_of(&[s.clone(), g.clone()].concat()),
            line_of(&[g.clone(), s.clone()].concat())
        );
        let mut out = Vec::new();
        assert_eq!(serve(&agent, req.as_bytes(), &mut out).unwrap(), 2);
        let text = String::from_utf8(out).unwrap();
        let replies: Vec<Vec<f32>> = text
            .lines()
            .map(|l| l.split(' ').map(|x| x.parse().unwrap()).collect())
            .collect();
        assert_eq!(replies.len(), 2);
        assert_eq!(replies[0], agent.mean_action(&s, &g));
        assert!(replies
            .iter()
            .all(|a| a.len() == 4 && a.iter().all(|x| (-1.0..=1.0).contains(x))));

        let bad = format!(
            "{}\n1 2 3\n{}\n",
            line_of(&[s.clone(), g.clone()].concat()),
            line_of(&[s, g].concat())
        );
        let mut out = Vec::new();
        match serve(&agent, bad.as_bytes(), &mut out) {
            Err(ServeError::Request {
                line: 2,
                reason: RequestError::Count { got: 3, .. },
            }) => {}
            other => panic!("{other:?}"),
        }
        assert_eq!(
            String::from_utf8(out).unwrap().lines().count(),
            1,
            "the request before the bad one is answered"
        );
    }
}
