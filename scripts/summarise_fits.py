#!/usr/bin/env python3
"""What `finetune --plant-from-logs` fitted in each unit of scripts/finetune_levers.sh, against
the claw's truth and the excitation fit of scripts/sysid_truth.sh, and how well each plant
replays the logs (training and held-out episodes).

    scripts/summarise_fits.py RESULTS_DIR [LEVER=fitted]

RESULTS_DIR holds one directory per unit named CLAW-SOURCE (e.g. weak-crl-cpc-s0), each with
LEVER/finetune.json; the truths and excitation fits are read from results/sysid-truth.
"""
import json
import pathlib
import sys
import tomllib

ROOT = pathlib.Path(__file__).resolve().parent.parent
NOMINAL = {"kp": 2.0, "valve_damping": 0.1, "valve_friction": 0.0}


def plant_of(path):
    if not path.exists():
        return {}
    return tomllib.loads(path.read_text()).get("plant", {})


def main():
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    results = pathlib.Path(sys.argv[1])
    lever = sys.argv[2] if len(sys.argv) > 2 else "fitted"
    truth_dir = ROOT / "results" / "sysid-truth"
    print("| unit | servo gain: truth / sysid / fitted | valve damping: truth / sysid / fitted "
          "| valve friction: truth / sysid / fitted | replay RMS joint / valve (rad), training logs: nominal → fitted "
          "| held-out logs: nominal → fitted |")
    print("|---|---|---|---|---|---|")
    for unit in sorted(p for p in results.iterdir() if (p / lever / "finetune.json").exists()):
        claw = unit.name.split("-")[0]
        fit = json.loads((unit / lever / "finetune.json").read_text())["plant_fit"]
        truth = {**NOMINAL, **plant_of(truth_dir / f"{claw}-truth.toml")}
        sysid = plant_of(truth_dir / f"{claw}-realistic" / "identified.toml")
        cells = []
        for k, digits in (("kp", 2), ("valve_damping", 3), ("valve_friction", 3)):
            s = f"{sysid[k]:.{digits}f}" if k in sysid else "—"
            cells.append(f"{truth[k]:.{digits}f} / {s} / {fit['plant'][k]:.{digits}f}")
        pair = lambda a, b: "—" if a is None or b is None else f"{a[0]:.3f} / {a[1]:.3f} → {b[0]:.3f} / {b[1]:.3f}"
        cells.append(pair(fit["train_before"], fit["train_after"]))
        cells.append(pair(fit["holdout_before"], fit["holdout_after"]))
        print(f"| {unit.name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
