#!/usr/bin/env python3
"""The table of a gap-sensitivity CSV (scripts/gap_sensitivity.sh): for each condition, the
success over models (mean ± sample std; a model's success is the mean of its episode sets)
and the paired change from the exact simulator's.

    scripts/summarise_gaps.py GAPS.csv [--group-by-dir]

With --group-by-dir the models are grouped by the name of their run's directory without its
seed suffix (`crl-cpc-s0` → `crl-cpc`), one table per group, then one over all models.
"""
import csv
import statistics
import sys
from collections import defaultdict
from pathlib import Path


def mean_std(xs):
    m = statistics.fmean(xs)
    return m, (statistics.stdev(xs) if len(xs) > 1 else float("nan"))


def fmt(xs, scale=100.0, digits=1):
    m, s = mean_std(xs)
    if len(xs) == 1:
        return f"{scale * m:.{digits}f}"
    return f"{scale * m:.{digits}f} ± {scale * s:.{digits}f}"


def group_of(model):
    run = Path(model).parent.name or Path(model).stem
    head, _, tail = run.rpartition("-s")
    return head if head and tail.isdigit() else run


def table(rows, title):
    # success[condition][model] = mean over sets
    per = defaultdict(lambda: defaultdict(list))
    err = defaultdict(lambda: defaultdict(list))
    order = []
    for r in rows:
        if r["condition"] not in order:
            order.append(r["condition"])
        per[r["condition"]][r["model"]].append(float(r["success"]))
        err[r["condition"]][r["model"]].append(float(r["final_error"]))
    models = sorted(per["none"])
    print(f"\n### {title} ({len(models)} models)\n")
    print("| condition | success (%) | change from exact (points) | final error (rad) |")
    print("|---|---|---|---|")
    base = {m: statistics.fmean(per["none"][m]) for m in models}
    for c in order:
        ms = [m for m in models if m in per[c]]
        s = [statistics.fmean(per[c][m]) for m in ms]
        d = [statistics.fmean(per[c][m]) - base[m] for m in ms]
        e = [statistics.fmean(err[c][m]) for m in ms]
        change = "—" if c == "none" else fmt(d)
        print(f"| {c} | {fmt(s)} | {change} | {fmt(e, 1.0, 3)} |")


def main():
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    if len(args) != 1:
        sys.exit(__doc__)
    rows = list(csv.DictReader(open(args[0])))
    if not rows:
        sys.exit(f"{args[0]}: no rows")
    if "--group-by-dir" in sys.argv:
        groups = defaultdict(list)
        for r in rows:
            groups[group_of(r["model"])].append(r)
        for g in sorted(groups):
            table(groups[g], g)
    table(rows, "all models")


if __name__ == "__main__":
    main()
