#!/usr/bin/env python3
"""The table of one or more fine-tuning lever CSVs (scripts/finetune_levers.sh): per lever and
claw, the success (mean ± sample std over the CSVs, i.e. over seeds when each CSV is one seed's)
and the paired change from the pre-trained policy on the same claw and goals.

    scripts/summarise_levers.py LEVERS.csv [LEVERS.csv ...]
"""
import csv
import statistics
import sys
from collections import defaultdict


def fmt(xs, signed=False, digits=1):
    m = f"{statistics.fmean(xs):{'+' if signed else ''}.{digits}f}"
    return m if len(xs) == 1 else f"{m} ± {statistics.stdev(xs):.{digits}f}"


def main():
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    success = defaultdict(list)  # (lever, claw) -> [per file]
    change = defaultdict(list)
    levers, claws = [], []
    for path in sys.argv[1:]:
        rows = list(csv.DictReader(open(path)))
        if not rows:
            sys.exit(f"{path}: no rows")
        ok = {(r["lever"], r["claw"]): 100.0 * int(r["successes"]) / int(r["episodes"]) for r in rows}
        for (lever, claw), s in ok.items():
            if lever not in levers:
                levers.append(lever)
            if claw not in claws:
                claws.append(claw)
            success[(lever, claw)].append(s)
            base = ok.get(("pretrained", claw))
            if base is not None:
                change[(lever, claw)].append(s - base)
    levers.sort(key=lambda l: (l != "pretrained", l != "default", l))
    head = "| lever | " + " | ".join(f"{c}: success (%) | {c}: change (points)" for c in claws) + " |"
    print(head)
    print("|---" * (1 + 2 * len(claws)) + "|")
    for lever in levers:
        cells = []
        for c in claws:
            s = success.get((lever, c))
            d = change.get((lever, c))
            cells.append(fmt(s) if s else "—")
            cells.append("—" if lever == "pretrained" or not d else fmt(d, signed=True))
        print(f"| {lever} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
