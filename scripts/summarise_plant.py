#!/usr/bin/env python3
"""The table of scripts/plant_adapt.sh's runs and their HIL-claw evaluations (issue 24 item 2).

    scripts/summarise_plant.py results/sim-to-real/plant

For each claw and source seed: the source policy and its warm start in the claw's identified
plant, in simulation under that plant (the mean of the held-out sets 12345 and 777, 200
episodes each, with the far-goal bin) and on the HIL claw (claws-NAME-CLAW.csv from
scripts/hil_claws.sh, paired goals); then per source group (the source's name without its
`-sN` seed) and claw the mean ± sample std over seeds of the claw's change in success points.
"""
import csv
import json
import statistics
import sys
from collections import defaultdict
from pathlib import Path


def sim(d, prefix):
    v = [json.loads((d / f"{prefix}-200-seed{s}.json").read_text()) for s in (12345, 777)]
    succ = 100 * statistics.fmean(x["success"] for x in v)
    far = 100 * statistics.fmean(x["by_distance"]["far"]["success"] for x in v)
    return succ, far


def main(root):
    root = Path(root)
    rows, gains = [], defaultdict(list)
    for f in sorted(root.glob("claws-*.csv")):
        name_claw = f.stem[len("claws-"):]
        name, _, claw = name_claw.rpartition("-")
        d = root / f"{name}-{claw}"
        if not d.is_dir():
            continue
        hil = {}
        for r in csv.DictReader(f.open()):
            hil["adapted" if str(d) in r["model"] else "source"] = 100 * int(r["successes"]) / int(r["episodes"])
        if len(hil) != 2:
            continue
        (ss, sf), (as_, af) = sim(d, "source-eval"), sim(d, "eval")
        rows.append((claw, name, ss, as_, sf, af, hil["source"], hil["adapted"]))
        group = name.rsplit("-s", 1)[0]
        gains[(group, claw)].append(hil["adapted"] - hil["source"])
    print("| claw | source | sim: source → adapted | sim far goals | HIL claw: source → adapted (50 episodes) | change |")
    print("|---|---|---|---|---|---|")
    for claw, name, ss, as_, sf, af, hs, ha in rows:
        print(f"| {claw} | {name} | {ss:.1f} → {as_:.1f} % | {sf:.1f} → {af:.1f} % | {hs:.0f} → {ha:.0f} % | {ha - hs:+.0f} |")
    print()
    print("| source | claw | seeds | HIL change, points (mean ± sample std) |")
    print("|---|---|---|---|")
    for (group, claw), g in sorted(gains.items()):
        sd = f" ± {statistics.stdev(g):.1f}" if len(g) > 1 else ""
        print(f"| {group} | {claw} | {len(g)} | {statistics.fmean(g):+.1f}{sd} |")


if __name__ == "__main__":
    main(sys.argv[1])
