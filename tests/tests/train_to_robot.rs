//! The product loop end to end, every stage through the real binaries and real files:
//! train a small policy in simulation → export it → serve the D'Claw on `hil` over a
//! pseudo-terminal → run `visa-runtime` with logging → fine-tune from those logs → export
//! again → run again.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use visa_e2e::{binary, temp, Hil};

fn visa_train(args: &[&str]) -> Output {
    Command::new(binary("visa-train", "visa-train"))
        .args(args)
        .output()
        .expect("run visa-train")
}

fn ok(o: &Output, what: &str) -> (String, String) {
    let (out, err) = (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    );
    assert!(o.status.success(), "{what} failed:\n{out}\n{err}");
    (out, err)
}

fn logs_in(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|r| r.map(|e| e.unwrap().path()).collect())
        .unwrap_or_default();
    v.sort();
    v
}

fn deploy(hil: &Hil, model: &Path, log_dir: &Path) -> String {
    let o = Command::new(binary("visa-runtime", "visa-runtime"))
        .arg("--port")
        .arg(&hil.link)
        .arg("--model")
        .arg(model)
        .args([
            "--margin-ms",
            "20",
            "--episodes",
            "3",
            "--goal",
            "random",
            "--explore",
            "0.3",
            "--seed",
            "5",
        ])
        .arg("--log")
        .arg(log_dir)
        .output()
        .expect("run visa-runtime");
    let (out, _) = ok(&o, "visa-runtime");
    assert!(out.contains("success"), "the runtime reports its episodes: {out}");
    out
}

#[test]
fn train_export_deploy_log_finetune_redeploy() {
    let root = temp("loop");
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(&root).unwrap();
    let run = root.join("sim-run");
    let tuned = root.join("tuned-run");
    let (r, t) = (run.to_str().unwrap(), tuned.to_str().unwrap());

    // 1. Train in simulation (toy scale).
    let (out, _) = ok(
        &visa_train(&[
            "train",
            "--task",
            "dclaw-turn-fixed",
            "--algo",
            "visa",
            "--hidden",
            "32,32",
            "--repr",
            "16",
            "--batch",
            "16",
            "--envs",
            "8",
            "--warmup",
            "640",
            "--env-steps",
            "1280",
            "--eval-every",
            "640",
            "--eval-episodes",
            "2",
            "--utd",
            "0.25",
            "--out",
            r,
        ]),
        "train",
    );
    assert!(out.contains("final: success"), "{out}");
    let rows = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    assert_eq!(rows.lines().count(), 3, "header and two evaluations: {rows}");

    // 2. Export.
    let model = root.join("sim.visa");
    let (out, _) = ok(&visa_train(&["export", r, "--out", model.to_str().unwrap()]), "export");
    assert!(out.contains("action error"), "{out}");

    // 3–4. Serve the claw and deploy with logging.
    let hil = Hil::dclaw("loop", &["--pace"]);
    let logs = root.join("logs");
    deploy(&hil, &model, &logs);
    let first_logs = logs_in(&logs);
    assert_eq!(first_logs.len(), 1, "{first_logs:?}");

    // 5. Fine-tune from the logs (and a corrupt file, which is skipped with a warning).
    let junk = root.join("junk.mcap");
    std::fs::write(&junk, b"\x89MCAP0\r\nthis is not a log").unwrap();
    let mut args = vec!["finetune"];
    let first = first_logs[0].to_str().unwrap().to_string();
    args.push(&first);
    args.push(junk.to_str().unwrap());
    args.extend([
        "--from",
        r,
        "--out",
        t,
        "--updates",
        "60",
        "--sim-mix",
        "0.5",
        "--bc",
        "0.1",
    ]);
    let (out, err) = ok(&visa_train(&args), "finetune");
    assert!(
        out.contains("fine-tuned on 2 episodes") || out.contains("fine-tuned on"),
        "{out}"
    );
    assert!(err.contains("junk.mcap"), "the corrupt file is named: {err}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(tuned.join("finetune.json")).unwrap()).unwrap();
    assert_eq!(report["files_used"], 1);
    assert_eq!(
        report["episodes_train"].as_u64().unwrap() + report["episodes_holdout"].as_u64().unwrap(),
        3,
        "{report}"
    );
    assert!(report["after"]["log_likelihood"].as_f64().unwrap().is_finite());
    assert!(tuned.join("policy.visa").exists());

    // 5b. The same logs through --plant-from-logs: the plant fitted to a nominal claw's
    //     logs is the nominal plant, the simulated stage is a warm-started run in it, and
    //     the fit is checked on the episode it did not see.
    let fitted = root.join("fitted-run");
    let (out, err) = ok(
        &visa_train(&[
            "finetune",
            &first,
            "--from",
            r,
            "--out",
            fitted.to_str().unwrap(),
            "--plant-from-logs",
            "--sim-steps",
            "640",
            "--updates",
            "20",
        ]),
        "finetune --plant-from-logs",
    );
    assert!(err.contains("fitting the plant to the logs"), "{err}");
    assert!(
        out.contains("fitted plant: servo gain") && out.contains("held-out logs"),
        "{out}"
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fitted.join("finetune.json")).unwrap()).unwrap();
    let fit = &report["plant_fit"];
    // Three short episodes of a thrashing toy policy identify the claw only roughly: an
    // episode whose contacts went another way (the HIL integrates at its own step sizes)
    // can pull the fit off, and then the held-out episode refuses it. Either way the plant
    // trained in is a nominal claw's.
    if fit["rejected"].is_null() {
        let kp = fit["plant"]["kp"].as_f64().unwrap();
        assert!(
            (kp - 2.0).abs() < 0.3,
            "a nominal claw's gain is ROBEL's 2 N·m/rad: {fit}"
        );
        let (before, after) = (
            fit["holdout_before"][0].as_f64().unwrap(),
            fit["holdout_after"][0].as_f64().unwrap(),
        );
        assert!(
            after.is_finite() && after <= 2.0 * before + 1e-3,
            "held-out joint replay {before} -> {after}"
        );
    } else {
        assert_eq!(
            fit["plant"], fit["start"],
            "a refused fit trains in the run's plant: {fit}"
        );
        assert!(out.contains("refused"), "{out}");
    }
    assert_eq!(fit["sim_steps"], 640);
    let config: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fitted.join("config.json")).unwrap()).unwrap();
    assert_eq!(
        config["plant"], fit["plant"],
        "the simulated stage trained in the fitted plant"
    );
    assert_eq!(
        config["reset_pose"], true,
        "the simulated stage starts where the runtime starts the logged episodes: {config}"
    );
    assert!(fitted.join("init-from.json").exists() && fitted.join("policy.visa").exists());
    let rows = std::fs::read_to_string(fitted.join("metrics.csv")).unwrap();
    assert!(
        rows.lines().count() >= 2,
        "the simulated stage's own evaluations: {rows}"
    );

    // 5c. A run that kept only its learner (learner.bin, what is left where the 100 MB
    //     checkpoint is deleted) evaluates, exports and warm-starts the fitted route; it
    //     refuses a resume and a --sim-mix that needs the replay it no longer has.
    let lean = root.join("lean-run");
    std::fs::create_dir_all(&lean).unwrap();
    for f in ["config.json", "metrics.csv", "learner.bin", "policy.visa"] {
        std::fs::copy(run.join(f), lean.join(f)).unwrap();
    }
    let l = lean.to_str().unwrap();
    assert!(
        std::fs::metadata(run.join("learner.bin")).unwrap().len()
            < std::fs::metadata(run.join("checkpoint.bin")).unwrap().len(),
        "the learner is the checkpoint less its replay"
    );
    let (full, _) = ok(&visa_train(&["eval", r, "--episodes", "4", "--seed", "9"]), "eval full");
    let (slim, _) = ok(&visa_train(&["eval", l, "--episodes", "4", "--seed", "9"]), "eval lean");
    assert_eq!(full, slim.replace(l, r), "the same policy either way");
    let o = visa_train(&["train", "--resume", l]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("keeps only its learner") && err.contains("--init-from"),
        "{err}"
    );
    // `finetune LOG --from LEAN --out ROOT/NAME FLAGS...`
    let from_lean = |name: &str, flags: &[&str]| {
        let out = root.join(name);
        let mut args = vec!["finetune", first.as_str(), "--from", l, "--out", out.to_str().unwrap()];
        args.extend(flags);
        visa_train(&args)
    };
    let o = from_lean("lean-mix", &["--updates", "5"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("learner.bin") && err.contains("--sim-mix 0"),
        "{err}"
    );
    ok(
        &from_lean("lean-logs", &["--updates", "5", "--sim-mix", "0"]),
        "finetune from learner.bin on the logs alone",
    );
    let (out, _) = ok(
        &from_lean(
            "lean-fitted",
            &["--plant-from-logs", "--sim-steps", "640", "--offsets-from-logs"],
        ),
        "finetune --plant-from-logs --offsets-from-logs from learner.bin",
    );
    // The joints' calibration errors, fitted to the same logs: within the searched ±0.1 rad,
    // and, when the held-out episode takes them, the logs' calibration corrected by them.
    assert!(out.contains("joint reading errors"), "{out}");
    let lean_fitted = root.join("lean-fitted");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(lean_fitted.join("finetune.json")).unwrap()).unwrap();
    let fit = &report["offset_fit"];
    assert_eq!(fit["replays"], 470, "{fit}");
    let offsets: Vec<f64> = fit["offsets"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| o.as_f64().unwrap())
        .collect();
    assert!(
        offsets.len() == 9 && offsets.iter().all(|o| o.abs() <= 0.1 + 1e-12),
        "{fit}"
    );
    let written = lean_fitted.join("calibration.toml");
    assert_eq!(fit["accepted"].as_bool().unwrap(), written.exists(), "{fit}");
    if written.exists() {
        let (logged, fixed) = (
            calib::Calibration::dclaw_default(),
            calib::Calibration::load(&written).unwrap(),
        );
        for ((l, f), o) in logged.joints.iter().zip(&fixed.joints).zip(&offsets) {
            assert!((l.offset - o - f.offset).abs() < 1e-9, "{l:?} {f:?} {o}");
        }
        assert!(out.contains("visa-runtime --calib"), "{out}");
    }

    // 6. Export again: different weights.
    let model2 = root.join("tuned.visa");
    ok(
        &visa_train(&["export", t, "--out", model2.to_str().unwrap()]),
        "export tuned",
    );
    assert_ne!(std::fs::read(&model).unwrap(), std::fs::read(&model2).unwrap());

    // 7. Run again.
    let logs2 = root.join("logs2");
    deploy(&hil, &model2, &logs2);
    assert_eq!(logs_in(&logs2).len(), 1);

    // 8. A second round from the tuned run takes both rounds' logs (the first model is its
    //    ancestor); the pre-trained run refuses the tuned model's log, naming it and why.
    let second = logs_in(&logs2)[0].to_str().unwrap().to_string();
    let round2 = root.join("round2");
    let (_, err) = ok(
        &visa_train(&[
            "finetune",
            &first,
            &second,
            "--from",
            t,
            "--out",
            round2.to_str().unwrap(),
            "--updates",
            "10",
        ]),
        "finetune round 2",
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(round2.join("finetune.json")).unwrap()).unwrap();
    assert_eq!(report["files_used"], 2, "{report}\n{err}");
    let o = visa_train(&[
        "finetune",
        &second,
        "--from",
        r,
        "--out",
        root.join("y").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(
        err.contains(&format!("{second}: skipped")) && err.contains("not this run's nor an ancestor's"),
        "{err}"
    );

    // Nothing usable at all is a clear refusal.
    let o = visa_train(&[
        "finetune",
        junk.to_str().unwrap(),
        "--from",
        r,
        "--out",
        root.join("x").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("no usable episodes"));
}
