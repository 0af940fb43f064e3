#!/usr/bin/env python3
"""The table of a HIL-claws CSV (scripts/hil_claws.sh): per claw and group of models, the
success on the claw (mean ± sample std over models) and its ratio to each model's simulated
success (the mean of the run's two held-out 200-episode evaluations, eval-200-seed12345.json
and eval-200-seed777.json beside the model; issue 24 asks for at least 0.9).

    scripts/summarise_claws.py CLAWS.csv

A model's group is its run directory's name without the seed suffix (`robust-s0` → `robust`).
"""
import csv
import json
import statistics
import sys
from collections import defaultdict
from pathlib import Path


def group_of(model):
    run = Path(model).parent.name
    head, _, tail = run.rpartition("-s")
    return head if head and tail.isdigit() else run


def sim_success(model):
    d = Path(model).parent
    vals = []
    for s in (12345, 777):
        f = d / f"eval-200-seed{s}.json"
        if f.exists():
            vals.append(json.loads(f.read_text())["success"])
    return statistics.fmean(vals) if vals else float("nan")


def fmt(xs, scale=100.0, digits=1):
    xs = [x for x in xs if x == x]
    if not xs:
        return "—"
    m = statistics.fmean(xs)
    if len(xs) == 1:
        return f"{scale * m:.{digits}f}"
    return f"{scale * m:.{digits}f} ± {scale * statistics.stdev(xs):.{digits}f}"


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    rows = list(csv.DictReader(open(sys.argv[1])))
    if not rows:
        sys.exit(f"{sys.argv[1]}: no rows")
    claws = list(dict.fromkeys(r["claw"] for r in rows))
    table = defaultdict(list)
    sims = {}
    for r in rows:
        ok = int(r["successes"]) / int(r["episodes"])
        sims[r["model"]] = sim_success(r["model"])
        table[(r["claw"], group_of(r["model"]))].append((r["model"], ok))
    print("| claw | models | episodes each | success on the claw (%) | simulated success (%) | claw ÷ simulation |")
    print("|---|---|---|---|---|---|")
    episodes = {r["claw"]: r["episodes"] for r in rows}
    for claw in claws:
        for g in sorted({g for (c, g) in table if c == claw}):
            items = table[(claw, g)]
            ok = [s for _, s in items]
            sim = [sims[m] for m, _ in items]
            ratio = [s / sims[m] if sims[m] > 0 else float("nan") for m, s in items]
            print(
                f"| {claw} | {g} ({len(items)}) | {episodes[claw]} | {fmt(ok)} | {fmt(sim)} | {fmt(ratio, 1.0, 2)} |"
            )


if __name__ == "__main__":
    main()
