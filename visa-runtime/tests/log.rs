//! The run log's reader keeps a tick's state and policy together by (episode, step), marks
//! what is missing as gaps, and the logger reports the records it had to drop.

use std::collections::BTreeMap;

use serde_json::json;
use visa_runtime::controller::log::{self, EpisodeEvent, Logger, TickRecord, EPISODE_TOPIC, POLICY_TOPIC, STATE_TOPIC};

fn temp(name: &str) -> std::path::PathBuf {
    std::env::temp_dir().join(format!("visa-runtime-log-{}-{name}", std::process::id()))
}

/// An MCAP file with the given (topic, message) pairs in this order, on JSON channels.
fn mcap_of(messages: &[(&str, serde_json::Value)]) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    {
        let mut w = mcap::Writer::new(&mut out).unwrap();
        let mut channels = BTreeMap::new();
        for (seq, (topic, v)) in messages.iter().enumerate() {
            let ch = match channels.get(topic) {
                Some(&c) => c,
                None => {
                    let s = w.add_schema(topic, "jsonschema", b"{}").unwrap();
                    let c = w.add_channel(s, topic, "json", &BTreeMap::new()).unwrap();
                    channels.insert(*topic, c);
                    c
                }
            };
            let header = mcap::records::MessageHeader {
                channel_id: ch,
                sequence: seq as u32,
                log_time: 1_000 + seq as u64,
                publish_time: 1_000 + seq as u64,
            };
            w.write_to_known_channel(&header, &serde_json::to_vec(v).unwrap())
                .unwrap();
        }
        w.finish().unwrap();
    }
    out.into_inner()
}

fn state(step: u32) -> serde_json::Value {
    let (q, zero) = ([step as f32; 9], [0.0f32; 9]);
    json!({"episode": 0, "step": step, "joints": q, "velocities": zero,
           "currents_ma": zero, "valve": step as f32, "valve_velocity": 0.0})
}

fn policy(step: u32) -> serde_json::Value {
    let mut s = [0.0f32; 20];
    s[0] = step as f32;
    let zero = [0.0f32; 9];
    json!({"episode": 0, "step": step, "state": s.to_vec(), "action": zero,
           "targets": zero, "goal": 0.0, "desired_goal": [1.0, 0.0], "achieved_goal": [1.0, 0.0]})
}

#[test]
fn state_and_policy_are_joined_by_step_not_by_position() {
    // Step 2's policy message is lost; step 4's arrives before its state.
    let mut m = vec![(
        EPISODE_TOPIC,
        json!({"event": "start", "episode": 0, "goal": 0.0, "valve": 0.0}),
    )];
    for step in 0..4 {
        m.push((STATE_TOPIC, state(step)));
        if step != 2 {
            m.push((POLICY_TOPIC, policy(step)));
        }
    }
    m.push((POLICY_TOPIC, policy(4)));
    m.push((STATE_TOPIC, state(4)));
    m.push((EPISODE_TOPIC, json!({"event": "gap", "episode": 0, "step": 5})));
    m.push((STATE_TOPIC, state(6)));
    m.push((POLICY_TOPIC, policy(6)));
    m.push((
        EPISODE_TOPIC,
        json!({"event": "end", "episode": 0, "angle_error": 0.1, "success": false}),
    ));
    let contents = log::read(&mcap_of(&m)).unwrap();
    assert_eq!(contents.episodes.len(), 1);
    let e = &contents.episodes[0];
    assert_eq!(e.steps, vec![0, 1, 3, 4, 6]);
    assert_eq!(e.gaps, vec![2, 5]);
    // Each kept tick's state is its own step's (a positional join would pair state 3 with policy 4).
    for (k, &step) in e.steps.iter().enumerate() {
        assert_eq!(e.states[k][0], step as f32);
        assert_eq!(e.joints[k][0], step as f32);
    }
    assert_eq!(e.segments(), vec![0..2, 2..4, 4..5]);
    assert!(!e.contiguous() && e.complete);
    assert!(
        contents
            .warnings
            .iter()
            .any(|w| w.contains("step 2: only one of its state and policy")),
        "{:?}",
        contents.warnings
    );
}

#[test]
fn dropped_records_are_counted_in_the_log_and_read_back() {
    let path = temp("drops.mcap");
    let (logger, mut sender) = Logger::start(&path, BTreeMap::new()).unwrap();
    let rec = TickRecord::default();
    sender.episode(
        0,
        EpisodeEvent::Start {
            episode: 0,
            goal: 0.0,
            valve: 0.0,
        },
    );
    // Far faster than the logger turns records into JSON: the 4096-slot queue overflows.
    for step in 0..20_000 {
        sender.tick(&TickRecord { step, ..rec });
    }
    let dropped = sender.dropped();
    assert!(dropped > 0, "the queue never filled");
    // Once the logger has caught up (a 4,096-record queue drains in well under 100 ms; two
    // seconds leave room for a loaded machine), one more tick: the dropped ones lie before it.
    std::thread::sleep(std::time::Duration::from_secs(2));
    assert!(sender.tick(&TickRecord { step: 20_000, ..rec }));
    sender.episode(
        1,
        EpisodeEvent::Gap {
            episode: 0,
            step: 20_001,
        },
    );
    sender.episode(
        2,
        EpisodeEvent::End {
            episode: 0,
            angle_error: 0.5,
            success: false,
        },
    );
    drop(sender);
    let stats = logger.finish().unwrap();
    assert_eq!(stats.dropped, dropped);
    let contents = log::read(&std::fs::read(&path).unwrap()).unwrap();
    // Every kind of message (state, policy, timing, and the start, gap, dropped and end
    // events) validates against its channel's generated schema, checked by the `jsonschema`
    // Python package (CI installs it with `mcap`).
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/tests/read_mcap.py");
    let py = std::process::Command::new("python3")
        .arg(script)
        .arg(&path)
        .output()
        .expect("run python3");
    let py_err = String::from_utf8_lossy(&py.stderr);
    assert!(py.status.success(), "pip install mcap jsonschema\n{py_err}");
    let v: serde_json::Value = serde_json::from_slice(&py.stdout).unwrap();
    assert_eq!(v["invalid"], json!([]), "{v}");
    assert!(v["counts"]["/dclaw/episode"].as_u64().unwrap() >= 4, "{v}");
    let _ = std::fs::remove_file(path);
    assert_eq!(contents.dropped, dropped);
    assert!(
        contents.warnings.iter().any(|w| w.contains("dropped")),
        "{:?}",
        contents.warnings
    );
    let e = &contents.episodes[0];
    assert_eq!(e.steps.len() as u64 + dropped, 20_001);
    assert!(e.segments().len() > 1, "the holes show as gaps in the steps");
}
