//! The simulator tools through the real `visa-train` binary.

use std::path::PathBuf;
use std::process::Command;

fn traces() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/reference/mujoco-dclaw-traces.csv")
}

fn run(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_visa-train"))
        .args(args)
        .output()
        .unwrap()
}

/// The training loop at toy scale (few environments, a short warm-up, small evaluations).
const TOY_LOOP: [&str; 8] = [
    "--envs",
    "4",
    "--warmup",
    "320",
    "--eval-every",
    "320",
    "--eval-episodes",
    "2",
];

/// Toy networks for the Fetch runs (two layers of 16, an 8-d representation, batches of 8).
const TOY_FETCH_NETS: [&str; 6] = ["--hidden", "16,16", "--repr", "8", "--batch", "8"];

fn tmp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("visa-train-test-{}-{name}", std::process::id()))
}

#[test]
fn sim_check_on_the_shipped_traces() {
    let written = tmp("ours.csv");
    let out = run(&[
        "sim-check",
        "--traces",
        traces().to_str().unwrap(),
        "--json",
        "--write",
        written.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["episodes"], 200);
    // The reference itself lags its targets by 0.063 rad RMS (docs/dclaw.md).
    let lag = v["perfect_tracker_rms_error"].as_f64().unwrap();
    assert!((lag - 0.063).abs() < 0.001, "{lag}");
    // The figures `dclaw-sim/PERF.md` claims on this set, guarded at what is claimed, not at a
    // loose target: joint RMS 1.9e-4 rad and valve RMS 2.4e-4 rad, which is the floor set by the
    // file's six-decimal actions (MuJoCo itself replays them at 2e-4 rad), valve statistics
    // within 0.02 %.
    let rms = v["joint_rms_error"].as_f64().unwrap();
    assert!(rms > 0.0 && rms <= 2.5e-4, "joint RMS {rms} (1.9e-4 measured)");
    let valve_rms = v["valve_rms_error"].as_f64().unwrap();
    assert!(valve_rms <= 3.0e-4, "valve RMS {valve_rms} (2.4e-4 measured)");
    assert_eq!(v["per_episode"].as_array().unwrap().len(), 200);
    let kinds = v["valve"].as_array().unwrap();
    assert_eq!(kinds.len(), 2);
    for k in kinds {
        assert!(
            (k["mujoco"]["mean_abs_displacement"].as_f64().unwrap()
                - if k["kind"] == "uniform" { 0.491 } else { 0.457 })
            .abs()
                < 1e-3
        );
        for e in k["relative_error"].as_array().unwrap() {
            assert!(e.as_f64().unwrap().abs() <= 0.001, "{k}");
        }
    }
    // --write: our trajectories in the input's columns, which parse back.
    let text = std::fs::read_to_string(&written).unwrap();
    let reference = std::fs::read_to_string(traces()).unwrap();
    assert_eq!(text.lines().next(), reference.lines().next(), "same header");
    let ours = dclaw_sim::traces::parse(&text).unwrap();
    assert_eq!(ours.len(), 200);
    std::fs::remove_file(written).unwrap();
}

/// The held-out sets of `dclaw-sim/PERF.md`: `scripts/mujoco_traces.py generate --seed 2026`
/// and `--seed 4711` (MuJoCo 4.0.1, its own action generator). Episode 103 of the first was
/// studied side by side with MuJoCo to find the contact differences, so that set is no longer
/// quite out of sample; the second was generated after the first fix, and
/// `scripts/sim_fidelity.sh` checks fresh seeds that nothing was tuned on. Measured on both:
/// 2.9e-7 rad joint and valve RMS, the rounding of the files' six decimals, worst final valve
/// error 2.0e-6 rad, valve statistics within 3e-7; guarded at 1e-6 rad RMS (about 3x: the
/// rounding floor is fixed, so what moves these figures is a real change of the simulator).
#[test]
fn sim_check_on_the_held_out_traces() {
    for name in ["mujoco-heldout-seed2026.csv", "mujoco-heldout-seed4711.csv"] {
        let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../dclaw-sim/data")
            .join(name);
        let out = run(&["sim-check", "--traces", path.to_str().unwrap(), "--json"]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(v["episodes"], 200);
        let figure = |key: &str| v[key].as_f64().unwrap();
        let rms = figure("joint_rms_error");
        assert!(rms > 0.0 && rms <= 1e-6, "{name}: joint RMS {rms}");
        let valve_rms = figure("valve_rms_error");
        assert!(valve_rms <= 1e-6, "{name}: valve RMS {valve_rms}");
        assert!(figure("worst_final_valve_error") <= 1e-5, "{name}: {v}");
        let rest = figure("joint_rms_error_without_worst");
        assert!(
            rest > 0.0 && rest <= rms * 1.01,
            "{name}: without the worst episode {rest}"
        );
        // Per episode: the squares of the episodes' RMS errors make the set's (equal lengths).
        let eps = v["per_episode"].as_array().unwrap();
        let mean_sq = |key: &str| eps.iter().map(|e| e[key].as_f64().unwrap().powi(2)).sum::<f64>() / eps.len() as f64;
        assert!((mean_sq("joint_rms_error").sqrt() - rms).abs() < 1e-12, "{rms}");
        assert!(
            (mean_sq("valve_rms_error").sqrt() - valve_rms).abs() < 1e-12,
            "{valve_rms}"
        );
        for k in v["valve"].as_array().unwrap() {
            for e in k["relative_error"].as_array().unwrap() {
                assert!(e.as_f64().unwrap().abs() <= 1e-5, "{name}: {k}");
            }
        }
    }
}

#[test]
fn sim_check_rejects_bad_files() {
    let bad = tmp("bad.csv");
    std::fs::write(&bad, "episode,step,kind\n0,0,uniform\n").unwrap();
    let out = run(&["sim-check", "--traces", bad.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no `theta0` column"), "{err}");
    let out = run(&["sim-check", "--traces", "/nonexistent.csv"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("read /nonexistent.csv"));
    std::fs::remove_file(bad).unwrap();
}

#[test]
fn bench_sim_prints_both_figures_as_json() {
    let out = run(&[
        "bench-sim",
        "--task",
        "dclaw-screw-random",
        "--seconds",
        "0.3",
        "--threads",
        "2",
        "--json",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let v: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    // Figures, not a speed test: positive and finite however loaded the machine is.
    for key in ["env_steps_per_s_one_core", "env_steps_per_s_all_cores"] {
        let x = v[key].as_f64().unwrap();
        assert!(x > 0.0 && x.is_finite(), "{key}: {x}");
    }
    let out = run(&["bench-sim", "--task", "dclaw-spin"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown task `dclaw-spin`"));
}

/// The Fetch plant through `sim-check --task`: the shipped sets by default, every source of
/// the task's scene, and the push figure `fetch-sim/PERF.md` claims (≤ 10 mm on each set).
#[test]
fn sim_check_replays_the_fetch_traces() {
    let out = run(&["sim-check", "--task", "fetch-push", "--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["scene"], "Push");
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 3 * 4 + 2, "three sets of four sources, two of `press`");
    for r in rows.iter().filter(|r| r["source"] == "push") {
        let rms = r["block_rms_m"].as_f64().unwrap();
        assert!(rms > 0.0 && rms <= 0.010, "{r}");
    }
    // One named file; a claw option refused; a file with no such scene refused by name.
    let one = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../fetch-sim/traces/mujoco-fetch-validation.csv");
    let out = run(&[
        "sim-check",
        "--task",
        "fetch-pick-place",
        "--traces",
        one.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let table = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        table
            .lines()
            .filter(|l| l.starts_with("mujoco-fetch-validation.csv"))
            .count(),
        4,
        "{table}"
    );
    let out = run(&["sim-check", "--task", "fetch-push", "--write", "/tmp/x.csv"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("--write is for the claw"));
    let bad = tmp("fetch-bad.csv");
    std::fs::write(&bad, "task,source\npush,random\n").unwrap();
    let out = run(&["sim-check", "--task", "fetch-push", "--traces", bad.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("fetch-bad.csv"));
    std::fs::remove_file(bad).unwrap();
    // The claw still needs its traces named.
    let out = run(&["sim-check"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("--traces FILE is needed"));
}

#[test]
fn bench_sim_steps_a_fetch_task() {
    let out = run(&[
        "bench-sim",
        "--task",
        "fetch-pick-place-hard",
        "--seconds",
        "0.2",
        "--threads",
        "2",
        "--json",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let v: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    assert_eq!(v["task"], "fetch-pick-place-hard");
    assert!(v["env_steps_per_s_one_core"].as_f64().unwrap() > 0.0);
    let out = run(&["bench-sim", "--task", "fetch-push", "--random-dynamics"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("--random-dynamics is the claw's"));
}

#[test]
fn render_draws_a_fetch_episode() {
    let png = tmp("fetch.png");
    let out = run(&[
        "render",
        "--task",
        "fetch-pick-place",
        "--actions",
        "pick",
        "--seed",
        "4",
        "--out",
        png.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("a success"),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    let img = image::open(&png).unwrap().to_rgb8();
    assert_eq!((img.width(), img.height()), (960, 480));
    // The block (blue) and the goal's zone (green) are drawn.
    assert!(img.pixels().any(|p| p.0 == [40, 90, 200]));
    assert!(img.pixels().any(|p| p.0 == [30, 160, 60]));
    let gif = tmp("fetch.gif");
    let out = run(&[
        "render",
        "--task",
        "fetch-push-hard",
        "--actions",
        "push",
        "--out",
        gif.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(std::fs::metadata(&gif).unwrap().len() > 1000);
    for (flag, value, says) in [
        ("--actions", "fly", "unknown --actions `fly` for a Fetch task"),
        ("--policy", "no-such-run", "--policy no-such-run"),
    ] {
        let out = run(&[
            "render",
            "--task",
            "fetch-push",
            flag,
            value,
            "--out",
            png.to_str().unwrap(),
        ]);
        assert!(!out.status.success());
        assert!(
            String::from_utf8_lossy(&out.stderr).contains(says),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    std::fs::remove_file(png).unwrap();
    std::fs::remove_file(gif).unwrap();
}

/// A Fetch task through every command that takes one: `train` (Fetch's widths, no angle
/// octaves, no symmetry, no model file), `--resume`, `eval` (per-bin figures in metres, its
/// CSV, another Fetch task), `render --policy` of the run; and the refusals: the claw's
/// flags, another family's task, `export`.
#[test]
fn a_fetch_task_trains_evaluates_and_renders_through_the_binary() {
    let dir = tmp("fetch-run");
    let _ = std::fs::remove_dir_all(&dir);
    let d = dir.to_str().unwrap();
    let mut args = vec![
        "train",
        "--task",
        "fetch-push",
        "--algo",
        "crl-cpc",
        "--env-steps",
        "640",
        "--seed",
        "3",
        "--out",
        d,
    ];
    args.extend(TOY_FETCH_NETS);
    args.extend(TOY_LOOP);
    let out = run(&args);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains(" m over 2 episodes"), "{stdout}");
    assert!(
        !stdout.contains("unit circle"),
        "the claw's success test on a Fetch run: {stdout}"
    );
    let config: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap();
    let learner = &config["learner"];
    assert_eq!(learner["dims"]["state"], 25);
    assert_eq!(learner["dims"]["goal"], 3);
    assert_eq!(learner["dims"]["action"], 4);
    assert_eq!(learner["networks"]["angle_octaves"], 0);
    assert_eq!(learner["sampling"]["symmetry"], false);
    assert!(!dir.join("policy.visa").exists(), "a Fetch run exports no claw model");
    let out = run(&["train", "--resume", d, "--env-steps", "960"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));

    let csv = tmp("fetch-episodes.csv");
    let out = run(&[
        "eval",
        d,
        "--episodes",
        "12",
        "--json",
        "--episodes-csv",
        csv.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["task"], "fetch-push");
    let binned: u64 = ["near", "middle", "far"]
        .iter()
        .map(|b| v["by_distance"][b]["episodes"].as_u64().unwrap())
        .sum();
    assert_eq!(binned, 12);
    let text = std::fs::read_to_string(&csv).unwrap();
    assert!(text.starts_with("seed,block_start_x,"), "{text}");
    assert_eq!(text.lines().count(), 13);
    let out = run(&["eval", d, "--episodes", "4", "--task", "fetch-pick-place-hard"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("fetch-pick-place-hard: success"), "{text}");
    // Fetch's errors are metres from the block to the goal, with no unit-circle reading.
    assert!(
        text.contains("block-to-goal distance") && text.contains(" m over 4 episodes"),
        "{text}"
    );
    assert!(!text.contains("unit circle") && !text.contains("rad"), "{text}");

    // Baselines: zero actions leave the block where it is (their episodes go to MuJoCo below).
    let zero_csv = tmp("fetch-zero-episodes.csv");
    let out = run(&[
        "eval",
        "--baseline",
        "zero",
        "--task",
        "fetch-push",
        "--episodes",
        "40",
        "--json",
        "--episodes-csv",
        zero_csv.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let zero: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for bin in ["middle", "far"] {
        assert_eq!(
            zero["by_distance"][bin]["success"], 0.0,
            "{bin}: a block that never moves"
        );
    }
    let out = run(&["eval", "--baseline", "random"]);
    assert!(!out.status.success(), "--baseline needs --task");
    let out = run(&["eval", d, "--episodes", "1", "--reset-pose"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("--reset-pose are the claw's"),
        "{err}"
    );
    let out = run(&["eval", d, "--baseline", "random", "--task", "fetch-push"]);
    assert!(!out.status.success(), "a run or a baseline, not both");

    let png = tmp("fetch-policy.png");
    let out = run(&[
        "render",
        "--task",
        "fetch-push",
        "--policy",
        d,
        "--out",
        png.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    image::open(&png).unwrap();

    // `act` serves the same policy line by line (what scripts/fetch_policy_mujoco.py drives):
    // one reply of four numbers in [−1, 1] a request, the same reply to the same request, and
    // a malformed line ends it with an error that names the line.
    let request = (0..28)
        .map(|i| format!("{}", 0.4 + 0.03 * i as f32))
        .collect::<Vec<_>>()
        .join(" ");
    let serve = |input: String| {
        use std::io::Write;
        let mut child = Command::new(env!("CARGO_BIN_EXE_visa-train"))
            .args(["act", d])
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        child.stdin.take().unwrap().write_all(input.as_bytes()).unwrap();
        child.wait_with_output().unwrap()
    };
    let out = serve(format!("{request}\n\n{request}\n"));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let replies: Vec<Vec<f32>> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| l.split(' ').map(|x| x.parse().unwrap()).collect())
        .collect();
    assert_eq!(replies.len(), 2);
    assert_eq!(replies[0], replies[1]);
    assert!(
        replies[0].len() == 4 && replies[0].iter().all(|a| (-1.0..=1.0).contains(a)),
        "{replies:?}"
    );
    let out = serve(format!("{request}\n{request} 1.0\n"));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("line 2") && err.contains("got 29"),
        "{err}"
    );
    assert_eq!(String::from_utf8_lossy(&out.stdout).lines().count(), 1);

    // The same policy in gymnasium-robotics' MuJoCo scene (scripts/fetch_policy_mujoco.py,
    // which drives `act`), each episode from the start and goal of one of the 12 above.
    let mujoco = |args: &[&str], json: &std::path::Path| -> serde_json::Value {
        let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scripts/fetch_policy_mujoco.py");
        let out = Command::new("python3")
            .arg(script)
            .args(args)
            .args([
                "--bin",
                env!("CARGO_BIN_EXE_visa-train"),
                "--json",
                json.to_str().unwrap(),
            ])
            .output()
            .expect("run python3");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !err.contains("ModuleNotFoundError"),
            "MuJoCo's peer is missing: pip install mujoco==3.3.7 gymnasium-robotics==1.4.2 (.ci/run does)\n{err}"
        );
        assert!(out.status.success(), "{err}");
        serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap()
    };
    let paths = tmp("fetch-mujoco-paths.csv");
    let traces = tmp("fetch-mujoco-traces.csv");
    let m = mujoco(
        &[
            d,
            "--starts",
            csv.to_str().unwrap(),
            "--paths",
            paths.to_str().unwrap(),
            "--traces",
            traces.to_str().unwrap(),
        ],
        &tmp("fetch-mujoco.json"),
    );
    assert_eq!(m["episodes"], 12);
    // The policy's MuJoCo episodes as traces: `sim-check` replays them in our plant, sorted
    // by how the two simulators judged each episode closed loop.
    let out = run(&[
        "sim-check",
        "--task",
        "fetch-push",
        "--traces",
        traces.to_str().unwrap(),
        "--json",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let check: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let rows = check["rows"].as_array().unwrap();
    assert_eq!(
        rows.iter().map(|r| r["episodes"].as_u64().unwrap()).sum::<u64>(),
        12,
        "{check}"
    );
    assert!(
        rows.iter()
            .all(|r| r["source"].as_str().unwrap().starts_with("policy-")),
        "{check}"
    );
    // MuJoCo's block paths judged by fetch-sim's rules (`eval --paths`): the plain rule gives
    // MuJoCo's own `is_success`, the Hard rule never more.
    let judged = |task: &str| -> serde_json::Value {
        let out = run(&["eval", "--paths", paths.to_str().unwrap(), "--task", task, "--json"]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let plain = judged("fetch-push");
    assert_eq!(
        (&plain["episodes"], &plain["success"]),
        (&m["episodes"], &m["success"]),
        "{plain}\n{m}"
    );
    let hard = judged("fetch-push-hard");
    assert!(
        hard["success"].as_f64().unwrap() <= plain["success"].as_f64().unwrap(),
        "{hard}"
    );
    let text = std::fs::read_to_string(&paths).unwrap();
    let truncated = tmp("fetch-mujoco-paths-cut.csv");
    std::fs::write(&truncated, &text[..text.len() - 40]).unwrap();
    for (args, says) in [
        (
            vec![
                "eval",
                "--paths",
                truncated.to_str().unwrap(),
                "--task",
                "fetch-push-hard",
            ],
            "fetch-mujoco-paths-cut.csv",
        ),
        (
            vec!["eval", "--paths", paths.to_str().unwrap(), "--task", "dclaw-turn-fixed"],
            "the claw's",
        ),
        (vec!["eval", "--paths", paths.to_str().unwrap()], "--task"),
        (
            vec![
                "eval",
                "--paths",
                paths.to_str().unwrap(),
                "--task",
                "fetch-push",
                "--episodes",
                "3",
            ],
            "--episodes",
        ),
        (
            vec![
                "eval",
                "--paths",
                paths.to_str().unwrap(),
                "--task",
                "fetch-push",
                "--random-dynamics",
            ],
            "--random-dynamics",
        ),
    ] {
        let out = run(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(says), "{args:?}: {err}");
    }
    assert!(m["simulator"].as_str().unwrap().starts_with("MuJoCo 3.3.7"), "{m}");
    let p = &m["paired"];
    let paired: u64 = ["both", "mujoco_only", "ours_only", "neither"]
        .iter()
        .map(|k| p[k].as_u64().unwrap())
        .sum();
    assert_eq!(paired, 12);
    for bin in ["near", "middle", "far"] {
        assert_eq!(
            m["by_distance"][bin]["episodes"], v["by_distance"][bin]["episodes"],
            "{bin}: the same starts"
        );
    }
    // Zero actions: the block stays put in both simulators, so they agree on every episode.
    let z = mujoco(
        &[
            "--baseline",
            "zero",
            "--task",
            "fetch-push",
            "--starts",
            zero_csv.to_str().unwrap(),
        ],
        &tmp("fetch-mujoco-zero.json"),
    );
    assert_eq!(
        (z["paired"]["mujoco_only"].as_u64(), z["paired"]["ours_only"].as_u64()),
        (Some(0), Some(0)),
        "{z}"
    );
    assert!(
        z["paired"]["both"].as_u64().unwrap() > 0,
        "some of 40 goals start met: {z}"
    );

    for (args, says) in [
        (vec!["eval", d, "--task", "dclaw-turn-fixed"], "another task family"),
        (vec!["eval", d, "--random-dynamics"], "the claw's"),
        (vec!["export", d, "--out", "/tmp/never.visa"], "has no model file"),
        (
            vec![
                "train",
                "--task",
                "fetch-push",
                "--random-dynamics",
                "--out",
                "/tmp/never",
            ],
            "the claw's",
        ),
        (
            vec![
                "train",
                "--task",
                "fetch-push",
                "--angle-octaves",
                "2",
                "--out",
                "/tmp/never",
            ],
            "needs a goal that is an angle",
        ),
        (
            vec!["train", "--task", "fetch-pull", "--out", "/tmp/never"],
            "fetch-push-hard",
        ),
    ] {
        let out = run(&args);
        assert!(!out.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(says), "{args:?}: {err}");
    }
    std::fs::remove_dir_all(dir).unwrap();
    std::fs::remove_file(csv).unwrap();
    std::fs::remove_file(png).unwrap();
}

#[test]
fn render_writes_pictures() {
    let png = tmp("ep.png");
    let out = run(&["render", "--task", "dclaw-turn-random", "--out", png.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let img = image::open(&png).unwrap();
    assert_eq!((img.width(), img.height()), (960, 480));
    // Not blank: the goal line is drawn in green somewhere.
    let rgb = img.to_rgb8();
    assert!(rgb.pixels().any(|p| p.0 == [30, 160, 60]));
    let gif = tmp("ep.gif");
    let out = run(&[
        "render",
        "--task",
        "dclaw-screw-fixed",
        "--actions",
        "zero",
        "--out",
        gif.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let decoder =
        image::codecs::gif::GifDecoder::new(std::io::BufReader::new(std::fs::File::open(&gif).unwrap())).unwrap();
    use image::AnimationDecoder;
    assert_eq!(decoder.into_frames().count(), 81, "one frame per step plus the start");
    let out = run(&["render", "--out", tmp("ep.bmp").to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("must end in .png or .gif"));
    for f in [png, gif] {
        std::fs::remove_file(f).unwrap();
    }
}

#[test]
fn render_runs_an_exported_policy() {
    use visa_runtime::export::{write_model, DenseF32, ExportMeta};
    use visa_runtime::model::{Activation, DType};
    let dense = |i: usize, o: usize, activation| DenseF32 {
        inputs: i,
        outputs: o,
        weights: (0..i * o)
            .map(|k| ((k * 7919 % 1000) as f32 / 1000.0 - 0.5) * 0.1)
            .collect(),
        bias: vec![0.0; o],
        activation,
    };
    let meta = ExportMeta {
        task: "dclaw-turn-fixed".into(),
        control_rate_hz: 10.0,
        episode_len: 40,
        input_mean: vec![0.0; 22],
        input_std: vec![1.0; 22],
        action: visa_runtime::contract::ActionTransform::dclaw(),
    };
    let layers = [dense(22, 64, Activation::Relu), dense(64, 18, Activation::Linear)];
    let model = tmp("policy.visa");
    std::fs::write(&model, write_model(&meta, &layers, DType::F16).unwrap()).unwrap();
    let png = tmp("policy.png");
    let out = run(&[
        "render",
        "--policy",
        model.to_str().unwrap(),
        "--out",
        png.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(image::open(&png).is_ok());
    // A corrupted model is refused with the reason.
    let mut bytes = std::fs::read(&model).unwrap();
    bytes[40] ^= 0xFF;
    std::fs::write(&model, bytes).unwrap();
    let out = run(&[
        "render",
        "--policy",
        model.to_str().unwrap(),
        "--out",
        png.to_str().unwrap(),
    ]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("content hash mismatch"));
    for f in [model, png] {
        std::fs::remove_file(f).unwrap();
    }
}

#[test]
fn bench_update_ends_with_a_json_figure() {
    let out = run(&[
        "bench-update",
        "--algo",
        "crl-cpc",
        "--batch",
        "32",
        "--seconds",
        "0.3",
        "--json",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    let last: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    assert!(last["updates_per_s"].as_f64().unwrap() > 0.0, "{text}");
    assert_eq!(last["algo"], "crl-cpc");
    // ViSA's reading reaches the bench, and its extra products the FLOP count.
    let flops = |safe: &str| {
        let out = run(&[
            "bench-update",
            "--algo",
            "visa",
            "--batch",
            "16",
            "--seconds",
            "0.2",
            "--safe",
            safe,
            "--json",
        ]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let text = String::from_utf8_lossy(&out.stdout).to_string();
        let last: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
        assert_eq!(last["safe"], safe, "{text}");
        let line = text
            .lines()
            .find(|l| l.contains("MFLOP per update"))
            .expect("a FLOP line")
            .to_string();
        line.split_whitespace().nth(3).unwrap().parse::<f64>().unwrap()
    };
    let (boosted, factorcl, conditional) = (flops("boosted"), flops("factorcl"), flops("conditional"));
    assert!(
        factorcl > conditional && conditional > boosted,
        "{boosted} {factorcl} {conditional}"
    );
}

/// `train` and `bench-update` build the same learner from the library's defaults: the main
/// job's networks unless told otherwise, and `bench-update` takes the network flags.
#[test]
fn train_and_bench_update_share_the_library_defaults() {
    let out = run(&["train", "--print-config"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let printed: visa_train::run::TrainConfig = serde_json::from_slice(&out.stdout).unwrap();
    let main = visa_train::run::TrainConfig::main_job();
    assert_eq!(printed, main);
    // The defaults `--help` quotes in words are the library's.
    let help = String::from_utf8_lossy(&run(&["train", "--help"]).stdout).replace('\n', " ");
    let says = |flag: &str, value: String| {
        let at = help
            .find(&format!("{flag} <"))
            .unwrap_or_else(|| panic!("{flag} in --help"));
        let text = &help[at..(at + 300).min(help.len())];
        assert!(text.contains(&value), "{flag}: `{value}` not in `{text}`");
    };
    says("--envs", format!("({})", main.envs));
    says("--utd", format!("({})", main.utd));
    says("--eval-episodes", format!("({})", main.eval_episodes));
    says("--repr", format!("({})", main.learner.networks.repr));
    says("--seed", format!("({})", main.seed));
    let out = run(&[
        "train",
        "--algo",
        "crl-cpc",
        "--hidden",
        "32,32",
        "--no-symmetry",
        "--print-config",
    ]);
    let printed: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(printed["learner"]["networks"]["hidden"], serde_json::json!([32, 32]));
    assert_eq!(printed["learner"]["sampling"]["batch"], 256, "the paper's CRL batch");
    assert_eq!(printed["learner"]["sampling"]["symmetry"], false);
    // The FLOP count follows --hidden: the main job's three layers cost more than two.
    let mflop = |hidden: Option<&str>| {
        let mut args = vec!["bench-update", "--algo", "crl-cpc", "--batch", "16", "--seconds", "0.2"];
        if let Some(h) = hidden {
            args.extend(["--hidden", h]);
        }
        let out = run(&args);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let text = String::from_utf8_lossy(&out.stdout).to_string();
        let line = text
            .lines()
            .find(|l| l.contains("MFLOP per update"))
            .expect("a FLOP line")
            .to_string();
        line.split_whitespace().nth(3).unwrap().parse::<f64>().unwrap()
    };
    let (deep, paper) = (mflop(None), mflop(Some("256,256")));
    assert!(deep > 1.3 * paper, "{deep} vs {paper}");
}

#[test]
fn bad_learner_input_gets_clear_errors() {
    // Each bad `train` flag set, and what its error must name.
    let cases: [(&[&str], &[&str]); 15] = [
        (&["--algo", "sac"], &["sac", "visa"]),
        (&["--task", "dclaw-spin"], &["dclaw-spin"]),
        (&["--aug", "sideways"], &["strong"]),
        (&["--gamma", "1.5"], &["--gamma"]),
        (
            &["--algo", "gcbc", "--angle-octaves", "2"],
            &["--angle-octaves", "gcbc"],
        ),
        (&["--precision", "fp8"], &["fp8", "bf16"]),
        // The options measured as not helping are gone (results/main-job/summary.md).
        (&["--mirror"], &["--mirror"]),
        (&["--spokes"], &["--spokes"]),
        (&["--greedy-envs", "2"], &["--greedy-envs"]),
        (&["--near-negatives", "0.2"], &["--near-negatives"]),
        (&["--energy", "l2"], &["--energy"]),
        (&["--critic-layer-norm"], &["--critic-layer-norm"]),
        (&["--train-horizon", "80"], &["--train-horizon"]),
        (&["--angle-harmonics", "4"], &["--angle-harmonics"]),
        (&["--actor-input", "relative"], &["--actor-input"]),
    ];
    let out_dir = tmp("bad");
    for (flags, named) in cases {
        let mut args = vec!["train", "--out", out_dir.to_str().unwrap()];
        args.extend(flags);
        let out = run(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{flags:?} was accepted");
        assert!(named.iter().all(|n| err.contains(n)), "{flags:?}: {err}");
    }
    // bench-update checks the same learner settings.
    let out = run(&["bench-update", "--algo", "gcbc", "--safe", "ours", "--seconds", "1"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("--safe") && err.contains("gcbc"),
        "{err}"
    );
    // A checkpoint of an older format is named as such, not as a damaged file.
    let old = tmp("old-format");
    std::fs::create_dir_all(&old).unwrap();
    let mut bytes = postcard::to_allocvec("visa-train-checkpoint-v11").unwrap();
    bytes.extend([7u8; 64]);
    std::fs::write(old.join("checkpoint.bin"), bytes).unwrap();
    let out = run(&["eval", old.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success()
            && err.contains("visa-train-checkpoint-v11")
            && err.contains(visa_train::run::CHECKPOINT_FORMAT)
            && err.contains("the last commit that reads it is 88b1caf"),
        "{err}"
    );
    std::fs::remove_dir_all(&old).unwrap();
    let missing = tmp("no-such-run");
    for cmd in ["eval", "export"] {
        let mut args = vec![cmd, missing.to_str().unwrap()];
        if cmd == "export" {
            args.extend(["--out", "/dev/null"]);
        }
        let out = run(&args);
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("checkpoint") && err.contains("no-such-run"),
            "{cmd}: {err}"
        );
    }
}

/// train → eval → export (f32 and int8) → curves → resume, at toy scale through the binary.
#[test]
fn train_eval_export_and_curves_through_the_binary() {
    let dir = tmp("cli-run");
    let _ = std::fs::remove_dir_all(&dir);
    let d = dir.to_str().unwrap();
    // The loop's toy scale, which a warm start below takes too; then the learner's.
    let small = TOY_LOOP;
    let toy = [
        "--task",
        "dclaw-turn-fixed",
        "--algo",
        "crl-nce",
        "--hidden",
        "16,16",
        "--critic-hidden",
        "16,16,16",
        "--repr",
        "8",
        "--batch",
        "8",
        "--utd",
        "0.25",
    ];
    let mut args = vec!["train", "--env-steps", "480", "--out", d];
    args.extend(small);
    args.extend(toy);
    let out = run(&args);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("final: success"));
    for f in [
        "config.json",
        "metrics.csv",
        "curve.png",
        "checkpoint.bin",
        "learner.bin",
        "policy.visa",
    ] {
        assert!(dir.join(f).exists(), "{f}");
    }
    // The CLI's defaults for a contrastive learner (the library's main job): the claw's
    // symmetry, three octaves and the paper's γ.
    let config: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap();
    assert_eq!(config["learner"]["sampling"]["symmetry"], true, "{config}");
    assert_eq!(config["learner"]["networks"]["angle_octaves"], 3, "{config}");
    assert_eq!(config["learner"]["sampling"]["gamma"], 0.99, "{config}");
    // The critics' own widths reach the learner; the actor keeps --hidden's.
    assert_eq!(
        config["learner"]["networks"]["hidden"],
        serde_json::json!([16, 16]),
        "{config}"
    );
    assert_eq!(
        config["learner"]["networks"]["critic_hidden"],
        serde_json::json!([16, 16, 16]),
        "{config}"
    );
    let csv = dir.join("episodes.csv");
    let out = run(&[
        "eval",
        d,
        "--episodes",
        "3",
        "--json",
        "--episodes-csv",
        csv.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["episodes"], 3);
    assert!((0.0..=1.0).contains(&v["success"].as_f64().unwrap()));
    // Turn Fixed's goal is half a turn from the valve: every episode is a far one.
    assert_eq!(v["by_distance"]["far"]["episodes"], 3, "{v}");
    assert_eq!(v["by_distance"]["far"]["success"], v["success"], "{v}");
    for bin in ["near", "middle"] {
        assert_eq!(v["by_distance"][bin]["episodes"], 0, "{v}");
    }
    // The printout: the claw's success with its unit-circle reading, errors in radians, a
    // line per goal-distance bin.
    let out = run(&["eval", d, "--episodes", "3"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let printed = String::from_utf8_lossy(&out.stdout);
    for want in [
        "dclaw-turn-fixed: success",
        "(unit circle",
        "mean final error",
        " rad over 3 episodes",
        "near   goal [0, π/3)",
    ] {
        assert!(printed.contains(want), "{want:?} in {printed}");
    }
    // The per-episode rows are the episodes behind the summary: same count, same means; on
    // Turn Fixed every episode starts at 0 with the target at π.
    let text = std::fs::read_to_string(&csv).unwrap();
    assert!(text.lines().next().unwrap().ends_with(",distance_bin"), "{text}");
    assert!(text.lines().skip(1).all(|l| l.ends_with(",far")), "{text}");
    let rows: Vec<Vec<f64>> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').take(10).map(|x| x.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 3, "{text}");
    let mean = |col: usize| rows.iter().map(|r| r[col]).sum::<f64>() / 3.0;
    assert!((mean(6) - v["success"].as_f64().unwrap()).abs() < 1e-9, "{text}");
    assert!((mean(5) - v["final_error"].as_f64().unwrap()).abs() < 1e-4, "{text}");
    assert!(
        rows.iter()
            .all(|r| r[1].abs() < 1e-4 && (r[4] - std::f64::consts::PI).abs() < 1e-4),
        "{text}"
    );
    // The final valve angle is the one the final error was measured at.
    for r in rows.iter().filter(|r| r[8] == 0.0) {
        let miss = visa_runtime::contract::wrap_angle(r[3] - r[9]).abs();
        assert!((miss - r[5]).abs() < 1e-4, "{text}");
    }
    // `--reset-pose` starts the fingers where the robot's runtime does. Turn Fixed starts
    // there already, so nothing changes; on Turn Uniform (fingers drawn) the episodes keep
    // their valve starts and goals, pairing the two evaluations episode for episode.
    let out = run(&["eval", d, "--episodes", "3", "--json", "--reset-pose"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let same: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(same, v, "Turn Fixed already starts at the reset pose");
    let starts = |extra: &[&str]| {
        let f = dir.join("uniform-episodes.csv");
        let mut args = vec!["eval", d, "--episodes", "4", "--task", "dclaw-turn-uniform"];
        args.extend(["--episodes-csv", f.to_str().unwrap()]);
        args.extend(extra);
        let out = run(&args);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let rows: Vec<String> = std::fs::read_to_string(&f)
            .unwrap()
            .lines()
            .skip(1)
            .map(|l| l.split(',').take(3).collect::<Vec<_>>().join(","))
            .collect();
        rows
    };
    let (drawn, reset) = (starts(&[]), starts(&["--reset-pose"]));
    assert_eq!(drawn.len(), 4);
    assert_eq!(drawn, reset, "seed, valve start and goal of each episode");
    let model = dir.join("int8.visa");
    let out = run(&["export", d, "--out", model.to_str().unwrap(), "--dtype", "int8"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(
        text.contains("f16 weights") && text.contains("int8 weights") && text.contains("action error"),
        "{text}"
    );
    assert!(std::fs::metadata(&model).unwrap().len() < std::fs::metadata(dir.join("policy.visa")).unwrap().len());
    let png = dir.join("overlay.png");
    let out = run(&["curves", d, d, "--out", png.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(image::open(&png).is_ok());
    // --resume refuses a setting it would ignore, naming it, and changes nothing.
    let out = run(&[
        "train",
        "--resume",
        d,
        "--env-steps",
        "640",
        "--hidden",
        "8",
        "--utd",
        "1",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success()
            && err.contains("--hidden")
            && err.contains("--utd")
            && err.contains("only --env-steps and --precision"),
        "{err}"
    );
    // It takes a new precision (a run moving to a machine without AMX) and says so in config.json.
    let out = run(&["train", "--resume", d, "--env-steps", "640", "--precision", "f32"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stderr).contains("resuming"));
    let config: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap();
    assert_eq!(config["learner"]["precision"], "F32", "{config}");
    let rows = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    assert!(rows.lines().last().unwrap().starts_with("640,"), "{rows}");
    // config.json follows the run's new end.
    let config: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap();
    assert_eq!(config["env_steps"], 640, "{config}");
    // --init-from keeps the run's learner: a learner flag is refused by name, and a warm
    // start under another plant writes a run of its own steps that names its source.
    let warm = tmp("cli-warm");
    let _ = std::fs::remove_dir_all(&warm);
    let w = warm.to_str().unwrap();
    let mut args = vec![
        "train",
        "--init-from",
        d,
        "--out",
        w,
        "--env-steps",
        "320",
        "--hidden",
        "8",
    ];
    args.extend(small);
    let out = run(&args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("--hidden") && !warm.exists(),
        "{err}"
    );
    let mut args = vec![
        "train",
        "--init-from",
        d,
        "--out",
        w,
        "--env-steps",
        "320",
        "--gaps",
        "valve-damping",
    ];
    args.extend(small);
    let out = run(&args);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let config: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(warm.join("config.json")).unwrap()).unwrap();
    assert_eq!(config["env_steps"], 320, "{config}");
    assert_eq!(config["learner"]["algo"], "CrlNce", "{config}");
    let origin: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(warm.join("init-from.json")).unwrap()).unwrap();
    assert_eq!(origin["from"], d, "{origin}");
    assert_eq!(origin["from_env_steps"], 640, "{origin}");

    // `slim` writes learner.bin for a run that lacks it (one trained before it existed) and
    // drops the checkpoint; the run still evaluates the same.
    let before = run(&["eval", d, "--episodes", "3", "--json"]);
    assert!(before.status.success(), "{}", String::from_utf8_lossy(&before.stderr));
    std::fs::remove_file(dir.join("learner.bin")).unwrap();
    let out = run(&["slim", d, "--drop-checkpoint"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("deleted"));
    assert!(dir.join("learner.bin").exists() && !dir.join("checkpoint.bin").exists());
    let after = run(&["eval", d, "--episodes", "3", "--json"]);
    assert_eq!(before.stdout, after.stdout, "the same policy from learner.bin");
    let out = run(&["slim", d]);
    assert!(!out.status.success(), "nothing left to slim");
    assert!(String::from_utf8_lossy(&out.stderr).contains("keeps only its learner"));
}

#[test]
fn train_plant_centres_the_simulator_on_an_identified_plant() {
    let calib_text = calib::Calibration::dclaw_default().to_toml();
    let plain = tmp("plain.toml");
    std::fs::write(&plain, &calib_text).unwrap();
    let dir = tmp("plant-run");
    let _ = std::fs::remove_dir_all(&dir);
    let toy = [
        "--task",
        "dclaw-turn-fixed",
        "--algo",
        "gcbc",
        "--hidden",
        "8,8",
        "--batch",
        "4",
        "--envs",
        "4",
        "--warmup",
        "160",
        "--env-steps",
        "160",
        "--eval-every",
        "160",
        "--eval-episodes",
        "1",
    ];
    let train_with = |plant: &PathBuf| {
        let mut args = vec![
            "train",
            "--out",
            dir.to_str().unwrap(),
            "--plant",
            plant.to_str().unwrap(),
        ];
        args.extend(toy);
        run(&args)
    };
    let out = train_with(&plain);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("[plant]"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let identified = tmp("identified.toml");
    std::fs::write(
        &identified,
        format!("{calib_text}\n[plant]\nkp = 1.25\nvalve_damping = 0.2\n"),
    )
    .unwrap();
    let out = train_with(&identified);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap();
    assert_eq!(cfg["plant"]["kp"], 1.25);
    assert_eq!(cfg["plant"]["valve_damping"], 0.2);
    assert_eq!(cfg["plant"]["valve_friction"], 0.0);
}

/// `--safe` names ViSA's five readings in `train --help`, takes `--safe-sign` as its old name,
/// and is refused for a learner that has no SaFE objective or for a name it does not know.
#[test]
fn the_safe_objectives_are_listed_and_checked() {
    let out = run(&["train", "--help"]);
    let help = String::from_utf8_lossy(&out.stdout);
    for name in ["boosted", "factorcl", "conditional", "ours", "literal"] {
        assert!(help.contains(&format!("`{name}`")), "{name} in\n{help}");
    }
    // The options measured as not helping are no longer offered.
    for gone in [
        "--mirror",
        "--spokes",
        "--greedy-envs",
        "--near-negatives",
        "--energy",
        "--critic-layer-norm",
        "--train-horizon",
        "--angle-harmonics",
        "--actor-input",
    ] {
        assert!(!help.contains(gone), "{gone} in\n{help}");
    }
    for flag in ["--safe", "--safe-sign"] {
        let out = run(&["train", "--algo", "crl-cpc", flag, "literal", "--out", "/nonexistent/x"]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains("chooses ViSA's objective"),
            "{flag}: {err}"
        );
    }
    let out = run(&["train", "--safe", "club", "--out", "/nonexistent/x"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("expected one of ours, literal, boosted, factorcl, conditional"),
        "{err}"
    );
}

#[test]
fn robust_training_and_evaluation_across_the_gaps() {
    let config = |extra: &[&str]| -> serde_json::Value {
        let mut args = vec!["train", "--print-config"];
        args.extend(extra);
        let out = run(&args);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        serde_json::from_slice(&out.stdout).unwrap()
    };
    // None by default; --robust turns every gap on at its preset; --gaps picks some.
    let none = config(&[]);
    assert!(none["gaps"].as_object().unwrap().values().all(|v| v == 0.0), "{none}");
    let robust = config(&["--robust"]);
    assert_eq!(robust["gaps"]["servo_gain"], 0.5, "{robust}");
    assert_eq!(robust["gaps"]["calibration_offset"], 0.05, "{robust}");
    assert_eq!(robust["gaps"]["latency"], 1.0, "{robust}");
    assert!(
        robust["gaps"].as_object().unwrap().values().all(|v| v != 0.0),
        "{robust}"
    );
    let some = config(&["--gaps", "latency,jitter"]);
    let on: Vec<&String> = some["gaps"]
        .as_object()
        .unwrap()
        .iter()
        .filter(|(_, v)| **v != 0.0)
        .map(|(k, _)| k)
        .collect();
    assert_eq!(on, ["jitter", "latency"], "{some}");
    let out = run(&["train", "--gaps", "latency,backlash", "--print-config"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("`backlash`") && err.contains("encoder-noise"),
        "{err}"
    );
    let out = run(&["train", "--robust", "--gaps", "latency", "--print-config"]);
    assert!(!out.status.success(), "--robust and --gaps together were accepted");
    // --reset-pose: the fingers start where the robot's runtime starts them; the claw's only.
    assert_eq!(none["reset_pose"], false, "{none}");
    assert_eq!(config(&["--reset-pose"])["reset_pose"], true);
    let out = run(&["train", "--task", "fetch-push", "--reset-pose", "--print-config"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("--reset-pose are the claw's"),
        "{err}"
    );
    // finetune's simulated stage starts at the reset pose by default; --task-start draws
    // the fingers as the task does. Both need the stage, and they exclude each other.
    for flag in ["--reset-pose", "--task-start"] {
        let out = run(&["finetune", "--from", "x", "--out", "y", flag, "z.mcap"]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains("--plant-from-logs"),
            "{flag}: {err}"
        );
    }
    let out = run(&[
        "finetune",
        "--from",
        "x",
        "--out",
        "y",
        "--plant-from-logs",
        "--reset-pose",
        "--task-start",
        "z.mcap",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("cannot be used with"), "{err}");

    // A tiny robust run, evaluated from its checkpoint and from its exported model on the
    // same episodes: the runtime's inference gives the trainer's actions.
    let dir = tmp("robust-run");
    let _ = std::fs::remove_dir_all(&dir);
    let d = dir.to_str().unwrap();
    let out = run(&[
        "train",
        "--robust",
        "--reset-pose",
        "--task",
        "dclaw-turn-uniform",
        "--algo",
        "crl-nce",
        "--hidden",
        "16,16",
        "--repr",
        "8",
        "--batch",
        "8",
        "--env-steps",
        "480",
        "--out",
        d,
    ]
    .into_iter()
    .chain(TOY_LOOP)
    .collect::<Vec<_>>());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let saved: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap();
    assert_eq!(saved["gaps"], robust["gaps"], "{saved}");
    assert_eq!(saved["reset_pose"], true, "{saved}");
    // Its evaluation draws the fingers unless told, and says so.
    let note = |extra: &[&str]| {
        let mut args = vec!["eval", d, "--episodes", "1"];
        args.extend(extra);
        let out = run(&args);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stderr).contains("trained from the reset pose")
    };
    assert!(note(&[]) && !note(&["--reset-pose"]));
    let eval = |what: &str, extra: &[&str]| -> serde_json::Value {
        let mut args = vec!["eval", what, "--episodes", "6", "--json"];
        args.extend(extra);
        let out = run(&args);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let model = dir.join("policy.visa");
    let m = model.to_str().unwrap();
    for gaps in [&[][..], &["--gaps", "all"][..]] {
        let a = eval(d, gaps);
        let b = eval(m, gaps);
        assert_eq!(a["task"], b["task"]);
        let (ea, eb) = (a["final_error"].as_f64().unwrap(), b["final_error"].as_f64().unwrap());
        assert!((ea - eb).abs() < 0.02, "checkpoint {a} against model {b}");
    }
    // The gaps change the episodes; the exact simulator is the default.
    assert_ne!(eval(m, &[])["final_error"], eval(m, &["--robust"])["final_error"]);
    // Not a model: refused, naming the file.
    let junk = dir.join("junk.visa");
    std::fs::write(&junk, b"not a model").unwrap();
    let out = run(&["eval", junk.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("junk.visa"), "{err}");
    // --resume keeps the run's own gaps.
    let out = run(&["train", "--resume", d, "--env-steps", "640", "--gaps", "none"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("--gaps"), "{err}");
}

/// A Hard variant differs from its plain task only in how an episode is judged (fetch-sim's
/// `task` docs): nothing ends early and the learners are reward-free, so a run on
/// `fetch-push-hard` must learn exactly what a run on `fetch-push` learns with the same seed.
/// `results/robot-tasks/fetch-push-1m` relies on this: its Push Hard figures are the Push
/// runs evaluated under the Hard rule, not separate trainings. If the Hard rules ever shape
/// training (an early end, a reward), this fails and those figures need their own runs.
#[test]
fn training_on_a_hard_fetch_variant_is_training_on_its_plain_task() {
    let train = |task: &str| {
        let dir = tmp(&format!("hard-vs-plain-{task}"));
        let _ = std::fs::remove_dir_all(&dir);
        let d = dir.to_str().unwrap().to_string();
        let mut args = vec![
            "train",
            "--task",
            task,
            "--algo",
            "visa",
            "--env-steps",
            "960",
            "--seed",
            "5",
            "--out",
            &d,
        ];
        args.extend(TOY_FETCH_NETS);
        args.extend(TOY_LOOP);
        let out = run(&args);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        // Every learning column of the log (not the clock's).
        let metrics = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
        let header: Vec<&str> = metrics.lines().next().unwrap().split(',').collect();
        let learned: Vec<Vec<(String, String)>> = metrics
            .lines()
            .skip(1)
            .map(|l| {
                l.split(',')
                    .zip(&header)
                    .filter(|(_, h)| !matches!(**h, "wall_s" | "updates_per_s" | "success" | "success_unit_circle"))
                    .map(|(v, h)| (h.to_string(), v.to_string()))
                    .collect()
            })
            .collect();
        // The policy's behaviour on the same plain-Push episodes.
        let csv = tmp(&format!("hard-vs-plain-{task}.csv"));
        let out = run(&[
            "eval",
            &d,
            "--task",
            "fetch-push",
            "--episodes",
            "8",
            "--seed",
            "99",
            "--episodes-csv",
            csv.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        (learned, std::fs::read_to_string(&csv).unwrap())
    };
    let (plain_log, plain_episodes) = train("fetch-push");
    let (hard_log, hard_episodes) = train("fetch-push-hard");
    let last = |log: &[Vec<(String, String)>], column: &str| -> f64 {
        let row = log.last().unwrap();
        row.iter().find(|(h, _)| h == column).unwrap().1.parse().unwrap()
    };
    assert!(
        last(&plain_log, "updates") > 0.0 && last(&plain_log, "critic_loss") != 0.0,
        "it learned something"
    );
    assert_eq!(plain_log, hard_log, "the Hard rule changed what was learned");
    assert_eq!(plain_episodes, hard_episodes, "the Hard run's policy acts differently");
}
