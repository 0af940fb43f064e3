//! `visa-runtime` against `hil serve` over a pseudo-terminal, with real serial I/O: runs at
//! 10 and 100 Hz, every fault the harness can inject, signals, and the MCAP log read back.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Duration;

use visa_e2e::{binary, random_policy, temp, Hil};
use visa_runtime::model::DType;

fn model(name: &str) -> PathBuf {
    let p = temp(&format!("{name}.visa"));
    random_policy(&p, 1, DType::F32);
    p
}

fn runtime(hil: &Hil, model: &Path, args: &[&str]) -> Output {
    // At 10 Hz a 20 ms reply margin still leaves most of the tick; CI machines are loaded.
    let margin: &[&str] = if args.contains(&"--margin-ms") {
        &[]
    } else {
        &["--margin-ms", "20"]
    };
    Command::new(binary("visa-runtime", "visa-runtime"))
        .arg("--port")
        .arg(&hil.link)
        .arg("--model")
        .arg(model)
        .args(margin)
        .args(args)
        .output()
        .expect("run visa-runtime")
}

fn text(o: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// Reads an MCAP log back: (topic → message count, metadata).
fn read_log(path: &Path) -> (std::collections::BTreeMap<String, usize>, Vec<serde_json::Value>) {
    let bytes = std::fs::read(path).unwrap();
    let mut counts = std::collections::BTreeMap::new();
    let mut episodes = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        *counts.entry(m.channel.topic.clone()).or_insert(0) += 1;
        if m.channel.topic == "/dclaw/episode" {
            episodes.push(serde_json::from_slice(&m.data).unwrap());
        }
    }
    (counts, episodes)
}

fn only_log(dir: &Path) -> PathBuf {
    let logs: Vec<PathBuf> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(logs.len(), 1, "{logs:?}");
    logs.into_iter().next().unwrap()
}

#[test]
fn ten_hertz_episodes_with_a_log() {
    let hil = Hil::dclaw("10hz", &["--pace"]);
    let m = model("10hz");
    let dir = temp("10hz-logs");
    let o = runtime(
        &hil,
        &m,
        &[
            "--episodes",
            "2",
            "--goal",
            "random",
            "--explore",
            "0.3",
            "--log",
            dir.to_str().unwrap(),
        ],
    );
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}\n{err}");
    assert!(out.contains("2 episode(s): success"), "{out}");
    assert!(out.contains("80 ticks"), "{out}");
    let log = only_log(&dir);
    let (counts, episodes) = read_log(&log);
    assert_eq!(counts["/dclaw/state"], 80);
    assert_eq!(counts["/dclaw/policy"], 80);
    assert_eq!(counts["/dclaw/timing"], 80);
    assert_eq!(episodes.len(), 4, "a start and an end per episode");
    assert_eq!(episodes[1]["event"], "end");
    // The same file through the `mcap` Python package, an independent reader (CI installs it).
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/read_mcap.py");
    let py = Command::new("python3")
        .arg(script)
        .arg(&log)
        .output()
        .expect("run python3");
    let (py_out, py_err) = text(&py);
    assert!(
        !py_err.contains("ModuleNotFoundError"),
        "the mcap or jsonschema Python package is missing: pip install mcap jsonschema\n{py_err}"
    );
    assert!(py.status.success(), "{py_err}");
    let v: serde_json::Value = serde_json::from_str(py_out.trim()).unwrap();
    assert_eq!(v["counts"]["/dclaw/state"], 80);
    assert_eq!(v["counts"]["/dclaw/episode"], 4);
    assert!(v["metadata"].as_array().unwrap().iter().any(|k| k == "model_hash"));
    assert!(v["valve"].as_f64().unwrap().is_finite());
    // Every message validates against its channel's schema, generated from the message types.
    assert_eq!(v["invalid"], serde_json::json!([]), "{v}");
    // The runtime's own reader (what `finetune` uses): episodes rebuilt, metadata present.
    let bytes = std::fs::read(&log).unwrap();
    let contents = visa_runtime::controller::log::read(&bytes).unwrap();
    assert!(contents.warnings.is_empty(), "{:?}", contents.warnings);
    assert_eq!(contents.episodes.len(), 2);
    for e in &contents.episodes {
        assert!(e.complete && e.success.is_some());
        assert_eq!((e.states.len(), e.actions.len(), e.joints.len()), (40, 40, 40));
        assert!(e.actions.iter().flatten().all(|a| a.abs() <= 1.0));
    }
    assert_eq!(
        contents.metadata["observation_layout"],
        visa_runtime::model::OBSERVATION_LAYOUT
    );
    assert_eq!(contents.metadata["model_hash"].len(), 64);
    // The run's metadata.
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("a finished log has a summary");
    assert!(!summary.metadata_indexes.is_empty());
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn hundred_hertz_run() {
    let hil = Hil::dclaw("100hz", &["--pace"]);
    let m = model("100hz");
    let o = runtime(
        &hil,
        &m,
        &["--rate", "100", "--episodes", "1", "--goal", "1.0", "--margin-ms", "5"],
    );
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}\n{err}");
    let ticks = count(&out, " ticks");
    let failed = count(&out, " failed reads");
    let overruns = count(&out, " overruns");
    // Every period of the 4 s episode is either a tick or a failed read; on a loaded machine the
    // odd read can miss its deadline (the HIL server shares the two cores), and the controller
    // rides it out rather than aborting, so those are counted, not forbidden.
    assert_eq!(ticks + failed, 400, "{out}");
    assert!(failed <= 10, "{out}");
    // Overruns are counted, not forbidden: the parallel fault tests share the two cores.
    assert!(overruns <= 20, "{out}");
}

/// The number just before `label` in the runtime's summary line.
fn count(summary: &str, label: &str) -> u64 {
    let before = summary
        .split(label)
        .next()
        .unwrap_or_else(|| panic!("no `{label}` in {summary}"));
    before
        .rsplit(' ')
        .next()
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no count before `{label}` in {summary}"))
}

/// (fault spec, extra runtime args, expected exit code, text the one-line error must contain)
const FAULTS: &[(&str, &[&str], i32, &str)] = &[
    ("drop=0.03", &[], 0, ""),
    ("noise=0.2", &[], 0, ""),
    ("crc=0.03", &[], 0, ""),
    ("truncate=0.03", &[], 0, ""),
    ("delay=1@0.05", &[], 0, ""),
    // A servo that no longer answers cannot confirm its torque is off: exit 7 says so.
    ("unplug=31@10s", &[], 7, "torque is not confirmed off on servo(s) [31]"),
    (
        "disconnect@10s",
        &[],
        7,
        "torque is not confirmed off on servo(s) [10, 11",
    ),
    ("hangup@10s", &[], 7, "torque is not confirmed off"),
    ("hw=12:overheat@10s", &[], 4, "servo 12: hardware error: overheating"),
    ("hw=21:overload@10s", &[], 4, "servo 21: hardware error: overload"),
    ("heat=11:2000", &["--max-temperature", "35"], 5, "servo 11: temperature"),
    ("", &["--min-voltage", "13"], 5, "below the 13.0 V limit"),
];

#[test]
fn every_fault_has_its_documented_outcome() {
    let m = model("faults");
    // Four at a time: each is a real-time HIL server and a real-time controller.
    for (batch, group) in FAULTS.chunks(4).enumerate() {
        std::thread::scope(|s| {
            for (j, (spec, args, code, needle)) in group.iter().enumerate() {
                let i = batch * 4 + j;
                let m = &m;
                s.spawn(move || {
                    let mut hil_args = vec!["--seed", "3"];
                    if !spec.is_empty() {
                        hil_args.extend(["--faults", spec]);
                    }
                    let hil = Hil::dclaw(&format!("fault{i}"), &hil_args);
                    let mut a = vec!["--episodes", "4", "--goal", "0.5"];
                    a.extend_from_slice(args);
                    let o = runtime(&hil, m, &a);
                    let (out, err) = text(&o);
                    assert_eq!(o.status.code(), Some(*code), "{spec}: {out}\n{err}");
                    if !needle.is_empty() {
                        let last = err.trim().lines().last().unwrap_or("");
                        let verdict = if *code == 7 { "cut its power" } else { "torque off" };
                        assert!(last.contains(needle) && last.contains(verdict), "{spec}: {err}");
                    }
                });
            }
        });
    }
}

#[test]
fn sigint_turns_torque_off_and_finishes_the_log() {
    let hil = Hil::dclaw("sigint", &[]);
    let m = model("sigint");
    let dir = temp("sigint-logs");
    let child = Command::new(binary("visa-runtime", "visa-runtime"))
        .arg("--port")
        .arg(&hil.link)
        .arg("--model")
        .arg(&m)
        .args(["--episodes", "100", "--log", dir.to_str().unwrap()])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(5));
    // Twice, as an impatient user does: the second cannot skip the torque-off.
    for _ in 0..2 {
        Command::new("kill")
            .arg("-INT")
            .arg(child.id().to_string())
            .status()
            .unwrap();
        std::thread::sleep(Duration::from_millis(5));
    }
    let o = child.wait_with_output().unwrap();
    let (out, err) = text(&o);
    assert_eq!(o.status.code(), Some(0), "{out}\n{err}");
    assert!(out.contains("interrupted"), "{out}");
    assert_torque_off(&hil);
    let log = only_log(&dir);
    let bytes = std::fs::read(&log).unwrap();
    assert!(mcap::Summary::read(&bytes).unwrap().is_some(), "the log was finished");
    std::fs::remove_dir_all(dir).unwrap();
}

/// Reads Torque Enable and Bus Watchdog back from every servo of the claw.
fn assert_torque_off(hil: &Hil) {
    let mut bus = hil.patient_bus();
    for id in calib::Calibration::dclaw_default().ids() {
        let (t, _) = bus.read_register(id, &dynamixel::table::TORQUE_ENABLE).unwrap();
        let (w, _) = bus.read_register(id, &dynamixel::table::BUS_WATCHDOG).unwrap();
        assert_eq!((t, w), (0, 0), "servo {id}: torque enable, bus watchdog");
    }
}

#[test]
fn a_nan_action_stops_the_run_with_its_own_exit_code() {
    use visa_runtime::export::{write_model, DenseF32};
    use visa_runtime::model::Activation;
    // Finite weights whose products overflow: h = 3e38, then +10·h + (−10·h) = inf − inf = NaN.
    let layers = vec![
        DenseF32 {
            inputs: 22,
            outputs: 2,
            weights: vec![0.0; 44],
            bias: vec![3.0e38; 2],
            activation: Activation::Relu,
        },
        DenseF32 {
            inputs: 2,
            outputs: 18,
            weights: (0..36).map(|k| if k % 2 == 0 { 10.0 } else { -10.0 }).collect(),
            bias: vec![0.0; 18],
            activation: Activation::Linear,
        },
    ];
    let m = temp("nan.visa");
    std::fs::write(&m, write_model(&visa_e2e::turn_meta(), &layers, DType::F32).unwrap()).unwrap();
    let hil = Hil::dclaw("nan", &[]);
    let o = runtime(&hil, &m, &["--goal", "0.5"]);
    let (out, err) = text(&o);
    assert_eq!(o.status.code(), Some(6), "{out}\n{err}");
    assert!(err.contains("bad action: action component 0 is not finite"), "{err}");
    assert_torque_off(&hil);
}

/// Without `--task`, a run follows the model's own task and episode length.
#[test]
fn a_run_follows_the_models_task_and_episode_length() {
    let layers_of = |path: &Path| std::fs::read(path).unwrap();
    let turn = model("own-task");
    let bytes = layers_of(&turn);
    let mut storage = vec![0f32; bytes.len() + 1024];
    let p = visa_runtime::model::Policy::load(&bytes, &mut storage).unwrap();
    assert_eq!(p.task.as_str(), "dclaw-turn-uniform");
    // The same weights, exported as a 12-step Screw policy.
    let body_bytes = &bytes[..bytes.len() - 32];
    let mut body: visa_runtime::model::ModelBody<'_> = postcard::from_bytes(body_bytes).unwrap();
    body.meta.task = "dclaw-screw-random";
    body.meta.episode_len = 12;
    let mut screw = postcard::to_allocvec(&body).unwrap();
    let h = visa_runtime::model::content_hash(&screw);
    screw.extend_from_slice(&h);
    let m = temp("own-task-screw.visa");
    std::fs::write(&m, screw).unwrap();
    let hil = Hil::dclaw("own-task", &["--pace"]);
    let dir = temp("own-task-logs");
    let o = runtime(&hil, &m, &["--goal", "0.5", "--log", dir.to_str().unwrap()]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}\n{err}");
    assert!(out.contains("12 ticks"), "the model's 12 steps: {out}");
    let contents = visa_runtime::controller::log::read(&std::fs::read(only_log(&dir)).unwrap()).unwrap();
    assert_eq!(contents.metadata["task"], "screw");
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn startup_refuses_what_it_cannot_run() {
    let hil = Hil::dclaw("startup", &["--faults", "unplug=22@0"]);
    let m = model("startup");
    let o = runtime(&hil, &m, &[]);
    let (out, err) = text(&o);
    assert_eq!(o.status.code(), Some(2), "{out}\n{err}");
    assert!(err.trim().lines().last().unwrap().contains("servo 22"), "{err}");
    // A corrupted model is refused before the bus is touched.
    let bad = temp("bad.visa");
    let mut bytes = std::fs::read(&m).unwrap();
    bytes[100] ^= 1;
    std::fs::write(&bad, bytes).unwrap();
    let o = runtime(&hil, &bad, &[]);
    assert_eq!(o.status.code(), Some(1));
    assert!(text(&o).1.contains("content hash mismatch"));
}

#[test]
fn a_killed_run_loses_at_most_a_second_of_log() {
    let hil = Hil::dclaw("sigkill", &[]);
    let m = model("sigkill");
    let dir = temp("sigkill-logs");
    // One 8 s Screw episode: the kill lands mid-episode, while ticks are being logged.
    let mut child = Command::new(binary("visa-runtime", "visa-runtime"))
        .arg("--port")
        .arg(&hil.link)
        .arg("--model")
        .arg(&m)
        .args([
            "--task",
            "screw",
            "--goal",
            "0.0",
            "--episodes",
            "1",
            "--log",
            dir.to_str().unwrap(),
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(6000));
    child.kill().unwrap(); // SIGKILL: no chance to finish the file
    let killed_at = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap();
    child.wait().unwrap();
    let bytes = std::fs::read(only_log(&dir)).unwrap();
    assert!(
        mcap::Summary::read(&bytes).map(|s| s.is_none()).unwrap_or(true),
        "a killed run has no summary"
    );
    // Read what is there, as `finetune` must: message by message until the torn tail.
    let mut last_state_ns = 0u64;
    let mut states = 0;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let Ok(m) = m else { break };
        if m.channel.topic == "/dclaw/state" {
            states += 1;
            last_state_ns = m.log_time;
        }
    }
    assert!(states > 10, "{states} state messages survived");
    let contents = visa_runtime::controller::log::read(&bytes).unwrap();
    assert_eq!(contents.episodes.len(), 1);
    assert!(!contents.episodes[0].complete, "the killed episode has no end event");
    assert_eq!(contents.episodes[0].states.len(), states);
    // Log times are Unix nanoseconds: what is missing is the span from the last message to the kill.
    let lost = killed_at.as_secs_f64() - last_state_ns as f64 / 1e9;
    assert!((0.0..1.2).contains(&lost), "lost {lost:.2} s of log");
    std::fs::remove_dir_all(dir).unwrap();
}
