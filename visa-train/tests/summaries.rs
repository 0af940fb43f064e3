//! The scripts that turn committed runs into the results tables (`scripts/summarise_evals.py`,
//! `scripts/summarise_sources.py`), run on small synthetic runs whose figures are known.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn script(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scripts").join(name)
}

fn python(script_name: &str, args: &[&str]) -> Output {
    Command::new("python3")
        .arg(script(script_name))
        .args(args)
        .output()
        .expect("python3 runs")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("visa-summaries-{}-{name}", std::process::id()));
    let _ = fs::remove_dir_all(&d);
    fs::create_dir_all(&d).unwrap();
    d
}

/// A run directory with its two held-out evaluations at `success` (the same in every bin).
fn evaluated_run(dir: &Path, success: f64) {
    let bins = serde_json::json!({"success": success});
    evaluated_run_by_distance(
        dir,
        success,
        serde_json::json!({"near": bins, "middle": bins, "far": bins}),
    );
}

/// A run directory with its two held-out evaluations at `success`, with `eval --json`'s
/// `by_distance` object as given.
fn evaluated_run_by_distance(dir: &Path, success: f64, by_distance: serde_json::Value) {
    fs::create_dir_all(dir).unwrap();
    for set in [12345, 777] {
        let e = serde_json::json!({"success": success, "final_error": 0.5, "by_distance": by_distance});
        fs::write(dir.join(format!("eval-200-seed{set}.json")), e.to_string()).unwrap();
    }
}

fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

#[test]
fn a_named_group_labels_each_run_by_its_seed_and_refuses_a_seed_twice() {
    let d = tmp("evals");
    evaluated_run(&d.join("a/crl-s0"), 0.5);
    evaluated_run(&d.join("a/crl-s2"), 0.7);
    evaluated_run(&d.join("b/crl-s2"), 0.9);
    let group = |runs: &[&str]| {
        let dirs: Vec<String> = runs.iter().map(|r| d.join(r).display().to_string()).collect();
        format!("CRL={}", dirs.join(","))
    };
    let out = python("summarise_evals.py", &[&group(&["a/crl-s0", "a/crl-s2"])]);
    assert!(out.status.success(), "{}", text(&out));
    let table = text(&out);
    // Seeds 0 and 2: mean 60 %, sample std 14.1; labelled by seed, not by position.
    assert!(table.contains("| CRL | 2 | 60.0 ± 14.1 |"), "{table}");
    assert!(table.contains("s0: 50.0, s2: 70.0"), "{table}");
    // The same seed from two folders would hide one run behind the other: refused.
    let out = python("summarise_evals.py", &[&group(&["a/crl-s2", "b/crl-s2"])]);
    assert!(
        !out.status.success() && text(&out).contains("two runs of seed 2"),
        "{}",
        text(&out)
    );
    // A results folder groups its NAME-sS runs.
    let out = python("summarise_evals.py", &[d.join("a").to_str().unwrap()]);
    assert!(text(&out).contains("| crl | 2 | 60.0 ± 14.1 |"), "{}", text(&out));
    fs::remove_dir_all(&d).unwrap();
}

#[test]
fn against_a_group_gives_each_difference_with_its_welch_standard_error() {
    let d = tmp("against");
    for (run, success) in [
        ("crl-s0", 0.5),
        ("crl-s1", 0.7),
        ("visa-s0", 0.6),
        ("visa-s1", 0.9),
        ("gcbc-s0", 0.1),
    ] {
        evaluated_run(&d.join(run), success);
    }
    let dir = d.to_str().unwrap();
    let out = python("summarise_evals.py", &[dir, "--against", "crl"]);
    assert!(out.status.success(), "{}", text(&out));
    let t = text(&out);
    // ViSA 75 % against CRL 60 %: +15 points; SE = sqrt(450/2 + 200/2) = 18.0, 0.8 of it.
    assert!(t.contains("| visa | 2 vs 2 | +15.0 (SE 18.0, +0.8) |"), "{t}");
    // One seed has no spread, so no error is made up for it.
    assert!(t.contains("| gcbc | 1 vs 2 | -50.0 (one seed: no error) |"), "{t}");
    assert!(
        !t.contains("| crl | 2 vs"),
        "the reference is not compared with itself: {t}"
    );
    let out = python("summarise_evals.py", &[dir, "--against", "c-learning"]);
    assert!(
        !out.status.success() && text(&out).contains("no such group"),
        "{}",
        text(&out)
    );
    fs::remove_dir_all(&d).unwrap();
}

#[test]
fn a_bin_no_episode_fell_in_is_a_dash_not_zero_percent() {
    // Screw's goals start at the valve, so `eval` puts every episode in "near"; its middle and
    // far bins hold no episodes and must not read as 0 % success (nor as a 0-point difference).
    let d = tmp("empty-bins");
    for (run, success) in [("crl-s0", 0.2), ("crl-s1", 0.3), ("visa-s0", 0.25), ("visa-s1", 0.35)] {
        let empty = serde_json::json!({"episodes": 0, "success": 0.0});
        let near = serde_json::json!({"episodes": 200, "success": success});
        evaluated_run_by_distance(
            &d.join(run),
            success,
            serde_json::json!({"near": near, "middle": empty, "far": empty}),
        );
    }
    let out = python("summarise_evals.py", &[d.to_str().unwrap(), "--against", "crl"]);
    assert!(out.status.success(), "{}", text(&out));
    let t = text(&out);
    assert!(t.contains("| crl | 2 | 25.0 ± 7.1 | 25.0 ± 7.1 | — | — |"), "{t}");
    assert!(
        t.contains("| visa | 2 vs 2 | +5.0 (SE 7.1, +0.7) | +5.0 (SE 7.1, +0.7) | — | — |"),
        "{t}"
    );
    fs::remove_dir_all(&d).unwrap();
}

#[test]
fn the_sources_table_pairs_each_claw_figure_with_its_simulated_success() {
    let d = tmp("sources");
    // Two learners, one seed each; the weak claw through the plant fit, the mis-assembled one
    // through the calibration fit.
    for (learner, sim, before, after) in [("visa", 0.8, 20, 30), ("crl-cpc", 0.8, 15, 20)] {
        let run = d.join(format!("runs/{learner}-s0"));
        evaluated_run(&run, sim);
        let unit = d.join(format!("out/weak-{learner}-s0"));
        fs::create_dir_all(&unit).unwrap();
        fs::write(
            unit.join("levers.csv"),
            format!(
                "lever,claw,episodes,successes,mean_final_error\npretrained,weak,50,{before},0.9\nfitted,weak,50,{after},0.7\n\
                 pretrained,nominal,50,40,0.2\nfitted,nominal,50,38,0.2\nfitted-reset,weak,50,{},0.6\n",
                after + 2
            ),
        )
        .unwrap();
        for set in [12345, 777] {
            fs::write(unit.join(format!("sim-truth-seed{set}.json")), r#"{"success": 0.5}"#).unwrap();
        }
    }
    let unit = d.join("out/misassembled-crl-cpc-s0");
    fs::create_dir_all(&unit).unwrap();
    fs::write(
        unit.join("calib.csv"),
        "calibration,claw,episodes,successes,mean_final_error\nrobel,misassembled,50,25,0.6\nfitted,misassembled,50,35,0.4\n",
    )
    .unwrap();
    let src = |l: &str| format!("{l}-s0={}", d.join(format!("runs/{l}-s0")).display());
    let out = python(
        "summarise_sources.py",
        &[d.join("out").to_str().unwrap(), &src("visa"), &src("crl-cpc")],
    );
    assert!(out.status.success(), "{}", text(&out));
    let t = text(&out);
    // ViSA on the weak claw: 40 % → 60 % (+20 points); 40 / 80 = 0.50 of the nominal
    // simulator, 40 / 50 = 0.80 of the claw's true plant; the nominal claw 80 → 76 %.
    assert!(
        t.contains("| visa-s0 | weak | 80.0 | 50.0 | 40.0 → 60.0 | +20.0 | 0.50 | 0.80 | 80.0 → 76.0 |"),
        "{t}"
    );
    assert!(
        t.contains("| crl-cpc-s0 | misassembled | 80.0 | — | 50.0 → 70.0 | +20.0 | 0.62 | — | — |"),
        "{t}"
    );
    // A lever beyond `fitted` (two episodes more than it, here; not run on the nominal claw):
    // ViSA 64 %, +24 over the source, +4 over `fitted`.
    assert!(
        t.contains("| fitted-reset | visa | weak | 1 | 64.0 | +24.0 | +4.0 | — |"),
        "{t}"
    );
    // After adaptation ViSA ends at 60 %, CRL at 40 %: 1.50×.
    assert!(t.contains("weak 1.50"), "{t}");
    fs::remove_dir_all(&d).unwrap();
}
