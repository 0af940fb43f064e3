//! Every experiment at smoke scale through the binary: data, plots and summary written; a
//! second invocation resumes (trains nothing more) and regenerates the same summary.

use std::path::PathBuf;
use std::process::Command;

fn run(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_visa-train"))
        .args(args)
        .output()
        .unwrap()
}

fn tmp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("visa-train-exp-{}-{name}", std::process::id()))
}

#[test]
fn each_experiment_writes_data_plots_and_a_summary() {
    for (name, files) in [
        ("robot-tasks", &["robot-tasks.csv", "robot-tasks.png"][..]),
        (
            "gamma-sweep",
            &["gamma-sweep.csv", "gamma-sweep.png", "gamma-sweep-distributions.png"][..],
        ),
        (
            "augmentation",
            &["augmentation.csv", "augmentation.png", "augmentation-distributions.png"][..],
        ),
        ("sign", &["sign.csv", "sign.png"][..]),
        ("embedding", &["embedding.png"][..]),
        ("mi-estimation", &["mi-estimation.csv", "mi-estimation.png"][..]),
    ] {
        let out = tmp(name);
        let _ = std::fs::remove_dir_all(&out);
        let smoke = || {
            run(&[
                "experiment",
                name,
                "--seeds",
                "1",
                "--env-steps",
                "480",
                "--tiny",
                "--out",
                out.to_str().unwrap(),
            ])
        };
        let o = smoke();
        assert!(o.status.success(), "{name}: {}", String::from_utf8_lossy(&o.stderr));
        for f in files.iter().chain(&["summary.md"]) {
            assert!(out.join(f).exists(), "{name}: {f}");
        }
        for f in files.iter().filter(|f| f.ends_with(".png")) {
            image::open(out.join(f)).unwrap_or_else(|e| panic!("{name}: {f}: {e}"));
        }
        let summary = std::fs::read_to_string(out.join("summary.md")).unwrap();
        assert!(summary.contains(&format!("visa-train experiment {name}")), "{summary}");
        if name == "robot-tasks" {
            for label in ["ViSA", "CRL (NCE)", "CRL (CPC)", "C-Learning", "GCBC"] {
                assert!(summary.contains(&format!("| {label} |")), "{summary}");
            }
            for task in [
                "dclaw-turn-uniform",
                "dclaw-screw-random",
                "fetch-push",
                "fetch-push-hard",
                "fetch-pick-place",
                "fetch-pick-place-hard",
            ] {
                assert!(summary.contains(&format!("### {task}")), "{task}: {summary}");
            }
        }
        if name == "gamma-sweep" {
            for label in ["CRL g=0.99", "CRL g=0.9999", "ViSA g=0.99", "ViSA g=0.9999"] {
                assert!(summary.contains(&format!("| {label} |")), "{summary}");
            }
        }
        if name == "sign" {
            // Resuming a finished experiment trains nothing and reproduces the summary, also
            // where the runs' checkpoints were deleted and only their learner.bin is left.
            let mut deleted = 0;
            for task in std::fs::read_dir(out.join("runs")).unwrap() {
                for label in std::fs::read_dir(task.unwrap().path()).unwrap() {
                    for seed in std::fs::read_dir(label.unwrap().path()).unwrap() {
                        let ck = seed.unwrap().path().join("checkpoint.bin");
                        std::fs::remove_file(&ck).unwrap();
                        deleted += 1;
                    }
                }
            }
            assert_eq!(deleted, 5, "the five readings' runs");
            let o = smoke();
            assert!(o.status.success());
            assert!(
                !String::from_utf8_lossy(&o.stderr).contains("run "),
                "nothing retrained"
            );
            assert_eq!(std::fs::read_to_string(out.join("summary.md")).unwrap(), summary);
        }
    }
    let o = run(&["experiment", "fetch-push", "--out", tmp("x").to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("robot-tasks"));
}
