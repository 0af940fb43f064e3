//! `visa-train robot-learn` against a HIL claw, through the real binaries: rounds of
//! evaluate → collect → fine-tune → export, its learning curve, resuming, refusing changed
//! settings, stopping when the runtime fails, and a policy learnt from scratch.

use std::path::Path;
use std::process::{Command, Output};

use visa_e2e::{binary, one_at_a_time, temp, Hil};

fn visa_train(args: &[&str]) -> Output {
    // The runtime beside visa-train is the one robot-learn runs.
    binary("visa-runtime", "visa-runtime");
    Command::new(binary("visa-train", "visa-train"))
        .args(args)
        .output()
        .expect("run visa-train")
}

fn text(o: &Output) -> String {
    format!(
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn rows(dir: &Path) -> Vec<String> {
    std::fs::read_to_string(dir.join("rounds.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(str::to_string)
        .collect()
}

fn files(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn rounds_on_a_claw_resume_and_stop_when_the_runtime_fails() {
    let _serial = one_at_a_time();
    let root = temp("robot-learn");
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(&root).unwrap();
    let run = root.join("sim");
    let r = run.to_str().unwrap();
    let o = visa_train(&[
        "train",
        "--task",
        "dclaw-turn-uniform",
        "--hidden",
        "16,16",
        "--repr",
        "8",
        "--batch",
        "8",
        "--envs",
        "4",
        "--warmup",
        "320",
        "--eval-every",
        "320",
        "--eval-episodes",
        "2",
        "--env-steps",
        "480",
        "--out",
        r,
    ]);
    assert!(o.status.success(), "{}", text(&o));

    let hil = Hil::dclaw("robot-learn", &["--pace"]);
    let port = hil.link.to_str().unwrap().to_string();
    let out = root.join("learn");
    let d = out.to_str().unwrap().to_string();
    let learn = |rounds: &str, episodes: &str| -> Output {
        visa_train(&[
            "robot-learn",
            "--port",
            &port,
            "--from",
            r,
            "--rounds",
            rounds,
            "--episodes",
            episodes,
            "--eval-episodes",
            "2",
            "--updates",
            "10",
            "--sim-episodes",
            "4",
            "--margin-ms",
            "20",
            "--out",
            &d,
        ])
    };
    let o = learn("1", "2");
    assert!(o.status.success(), "{}", text(&o));
    let first = rows(&out);
    assert_eq!(first.len(), 2, "round 0 and round 1: {first:?}");
    // Round 0 logged 2 evaluation and 2 collection episodes; round 1's evaluation adds 2.
    assert!(first[0].starts_with("0,2,") && first[0].ends_with(",4"), "{first:?}");
    assert!(first[1].starts_with("1,2,") && first[1].ends_with(",6"), "{first:?}");
    assert!(std::fs::read(out.join("curve.png")).unwrap().starts_with(b"\x89PNG"));
    assert_ne!(
        std::fs::read(out.join("round0/policy.visa")).unwrap(),
        std::fs::read(out.join("round1/policy.visa")).unwrap(),
        "fine-tuning changed the policy"
    );
    let round0_logs = files(&out.join("round0/eval"));

    // Another round: resumed, nothing before it redone.
    let o = learn("2", "2");
    assert!(o.status.success() && text(&o).contains("resuming"), "{}", text(&o));
    assert_eq!(rows(&out).len(), 3);
    // Round 1 has collected since (its logged count grew); its measurements are read back.
    let measured =
        |rows: &[String]| -> Vec<String> { rows.iter().map(|l| l.rsplit_once(',').unwrap().0.to_string()).collect() };
    assert_eq!(
        measured(&rows(&out)[..2]),
        measured(&first),
        "earlier rounds are not re-run"
    );
    assert_eq!(files(&out.join("round0/eval")), round0_logs);
    // Other settings on the same directory are refused, naming them.
    let o = learn("2", "5");
    assert!(
        !o.status.success() && text(&o).contains("episodes (run: 2, given: 5)"),
        "{}",
        text(&o)
    );
    drop(hil);

    // A claw whose servo 12 fails 4 s in: the runtime aborts (torque off), robot-learn stops
    // naming the step and what the runtime reported, and promotes nothing.
    let faulty = Hil::dclaw("robot-learn-faulty", &["--pace", "--faults", "hw=12:overload@4s"]);
    let out2 = root.join("faulty");
    let o = visa_train(&[
        "robot-learn",
        "--port",
        faulty.link.to_str().unwrap(),
        "--from",
        r,
        "--rounds",
        "1",
        "--episodes",
        "2",
        "--eval-episodes",
        "3",
        "--updates",
        "10",
        "--sim-episodes",
        "4",
        "--margin-ms",
        "20",
        "--out",
        out2.to_str().unwrap(),
    ]);
    let t = text(&o);
    assert!(!o.status.success(), "{t}");
    assert!(
        t.contains("visa-runtime stopped during round 0's evaluation") && t.contains("hardware error"),
        "{t}"
    );
    let left = files(&out2.join("round0"));
    assert!(!left.contains(&"eval".to_string()), "{left:?}");
    assert!(left.iter().any(|f| f.starts_with("eval.failed-")), "{left:?}");
    drop(faulty);

    // From scratch: a fresh policy, fine-tuned on its own logs only.
    let hil = Hil::dclaw("robot-learn-scratch", &["--pace"]);
    let out3 = root.join("scratch");
    // One short round on this claw, with `extra` flags.
    let one_round = |extra: &[&str]| -> Output {
        let mut args = vec!["robot-learn", "--port", hil.link.to_str().unwrap()];
        args.extend([
            "--rounds",
            "1",
            "--episodes",
            "2",
            "--eval-episodes",
            "1",
            "--updates",
            "5",
        ]);
        args.extend(["--sim-episodes", "2", "--margin-ms", "20"]);
        args.extend(extra);
        visa_train(&args)
    };
    let o = one_round(&["--task", "dclaw-turn-uniform", "--out", out3.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(rows(&out3).len(), 2);
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out3.join("round1/finetune.json")).unwrap()).unwrap();
    assert_eq!(report["rows_sim"], 0, "no simulated replay from scratch: {report}");

    // Each round fitting the plant to the logs so far and training in it first.
    let out4 = root.join("fitted");
    let o = one_round(&[
        "--from",
        r,
        "--plant-from-logs",
        "--sim-steps",
        "320",
        "--out",
        out4.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        // "fitted plant: …" or, when the held-out logs refuse it, "fitted plant refused: …".
        text(&o).contains("robot-learn: fitted plant"),
        "{}",
        text(&o)
    );
    assert_eq!(rows(&out4).len(), 2);
    let read = |f: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(out4.join("round1").join(f)).unwrap()).unwrap()
    };
    let report = read("finetune.json");
    assert_eq!(report["plant_fit"]["sim_steps"], 320, "{report}");
    assert_eq!(read("config.json")["plant"], report["plant_fit"]["plant"]);
    assert_eq!(
        read("config.json")["reset_pose"],
        true,
        "the stage starts where the claw's episodes do"
    );
    // --sim-steps alone is refused: it belongs to --plant-from-logs.
    let o = visa_train(&[
        "robot-learn",
        "--port",
        "x",
        "--from",
        r,
        "--sim-steps",
        "5",
        "--out",
        "y",
    ]);
    assert!(
        !o.status.success() && text(&o).contains("--plant-from-logs"),
        "{}",
        text(&o)
    );
    let _ = std::fs::remove_dir_all(&root);
}
