#!/usr/bin/env python3
"""The tables of scripts/sources_on_claws.sh: each pre-trained policy on the HIL claws, before
and after the logs' fits, against its simulated success, and per learner over seeds.

    scripts/summarise_sources.py OUT NAME=RUN_DIR[@UNITS] ...

A source NAME is LEARNER-sSEED (e.g. visa-s0, crl-cpc-s2): sources that differ only in the seed
are one learner's seeds. A source's units are OUT/CLAW-NAME, or UNITS/CLAW-NAME where the source
names a folder of its own (units made by the same protocol before this one had a folder, e.g.
results/sim-to-real/fitted's seed-2 units). For the weak and stiff claws CLAW-NAME/levers.csv holds the
`pretrained` and `fitted` rows on that claw and on the nominal one; for the mis-assembled claw
CLAW-NAME/calib.csv holds the source with ROBEL's map (`robel`) and with the calibration
corrected from the logs (`fitted`); a unit without its claw's file (e.g. a mis-assembled unit
holding a levers.csv of the plant fit alone) is unfinished or another protocol's, and is
skipped with a message. Any other lever in a levers.csv (e.g. `fitted-reset`, the
simulated stage from the reset pose: sources_on_claws.sh's RESET_POSE=1) gets a table of its
own, its change paired with `pretrained` and with `fitted`. Simulated success is the mean of the two held-out sets:
RUN_DIR/eval-200-seedE.json (the nominal simulator) and CLAW-NAME/sim-truth-seedE.json
(the claw's true plant). Every spread is the sample standard deviation over seeds.
"""
import csv
import json
import re
import statistics
import sys
from pathlib import Path

SETS = ("12345", "777")


EPISODES = set()  # the claw figures' episode counts, for the heading


def pct(rows, key, claw):
    """Success (%) of the row `key` on `claw` in a levers.csv / calib.csv, or None."""
    for r in rows:
        if r[0] == key and r[1] == claw:
            EPISODES.add(int(r[2]))
            return 100.0 * int(r[3]) / int(r[2])
    return None


def sim(paths):
    """Mean success (%) over the evaluation sets, or None if one is missing."""
    if not all(p.exists() for p in paths):
        return None
    return 100.0 * statistics.fmean(json.loads(p.read_text())["success"] for p in paths)


def fmt(xs, signed=False, digits=1):
    """Mean ± sample std of the figures that exist, or a dash."""
    xs = [x for x in xs if x is not None]
    if not xs:
        return "—"
    m = f"{statistics.fmean(xs):{'+' if signed else ''}.{digits}f}"
    return m if len(xs) == 1 else f"{m} ± {statistics.stdev(xs):.{digits}f}"


def one(x, signed=False):
    return "—" if x is None else f"{x:{'+' if signed else ''}.1f}"


def main():
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    out = Path(sys.argv[1])
    units = []  # (learner, seed, claw, figures)
    for src in sys.argv[2:]:
        name, _, run = src.partition("=")
        run, _, home = run.partition("@")
        m = re.fullmatch(r"(.+)-s(\d+)", name)
        if not m or not run:
            sys.exit(f"{src}: expected LEARNER-sSEED=RUN_DIR[@UNITS]")
        nominal_sim = sim([Path(run) / f"eval-200-seed{s}.json" for s in SETS])
        for unit in sorted(Path(home or out).glob(f"*-{name}")):
            claw = unit.name[: -len(name) - 1]
            f = {"nominal_sim": nominal_sim, "truth_sim": sim([unit / f"sim-truth-seed{s}.json" for s in SETS])}
            # The protocol fixes each claw's file (sources_on_claws.sh): any other is another protocol's.
            want = "calib.csv" if claw == "misassembled" else "levers.csv"
            if not (unit / want).exists():
                print(f"skipping {unit}: no {want} (not finished, or another protocol's unit)", file=sys.stderr)
                continue
            rows = list(csv.reader(open(unit / want)))[1:]
            if want == "levers.csv":
                f |= {"before": pct(rows, "pretrained", claw), "after": pct(rows, "fitted", claw),
                      "nominal_before": pct(rows, "pretrained", "nominal"), "nominal_after": pct(rows, "fitted", "nominal"),
                      "others": {r[0]: (pct(rows, r[0], claw), pct(rows, r[0], "nominal"))
                                 for r in rows if r[0] not in ("pretrained", "fitted")}}
            else:
                f |= {"before": pct(rows, "robel", claw), "after": pct(rows, "fitted", claw)}
            units.append((m.group(1), int(m.group(2)), claw, f))
    if not units:
        sys.exit(f"no finished units under {out}")

    n = " or ".join(str(e) for e in sorted(EPISODES))
    print(f"## Each source ({n} paired episodes a claw figure; simulated: 2 × 200 held-out episodes)")
    print()
    print("| source | claw | nominal sim | claw's true plant, sim | on the claw: pre-trained → adapted | change (points) "
          "| ÷ nominal sim | ÷ true-plant sim | nominal claw: before → after |")
    print("|---|---|---|---|---|---|---|---|---|")
    for learner, seed, claw, f in sorted(units, key=lambda u: (u[2], u[0], u[1])):
        b, a = f["before"], f["after"]
        change = None if b is None or a is None else a - b
        r_nom = None if b is None or not f["nominal_sim"] else b / f["nominal_sim"]
        r_truth = None if b is None or not f["truth_sim"] else b / f["truth_sim"]
        nom = (f"{one(f.get('nominal_before'))} → {one(f.get('nominal_after'))}"
               if f.get("nominal_before") is not None else "—")
        print(f"| {learner}-s{seed} | {claw} | {one(f['nominal_sim'])} | {one(f['truth_sim'])} | {one(b)} → {one(a)} "
              f"| {one(change, True)} | {'—' if r_nom is None else f'{r_nom:.2f}'} "
              f"| {'—' if r_truth is None else f'{r_truth:.2f}'} | {nom} |")
    print()
    print("## Per learner and claw, over seeds (mean ± sample std)")
    print()
    print("| learner | claw | seeds | pre-trained (%) | adapted (%) | change (points) | ÷ nominal sim, pre-trained "
          "| ÷ true-plant sim, pre-trained | nominal claw change after adapting |")
    print("|---|---|---|---|---|---|---|---|---|")
    groups = {}
    for learner, seed, claw, f in units:
        groups.setdefault((claw, learner), []).append(f)
    after = {}
    for (claw, learner), fs in sorted(groups.items()):
        ch = [f["after"] - f["before"] for f in fs if f["after"] is not None and f["before"] is not None]
        ratio = [f["before"] / f["nominal_sim"] for f in fs if f["before"] is not None and f["nominal_sim"]]
        truth = [f["before"] / f["truth_sim"] for f in fs if f["before"] is not None and f["truth_sim"]]
        nom = [f["nominal_after"] - f["nominal_before"] for f in fs
               if f.get("nominal_after") is not None and f.get("nominal_before") is not None]
        after[(claw, learner)] = [f["after"] for f in fs if f["after"] is not None]
        r, t = fmt(ratio, digits=2), fmt(truth, digits=2)
        print(f"| {learner} | {claw} | {len(fs)} | {fmt([f['before'] for f in fs])} | {fmt([f['after'] for f in fs])} "
              f"| {fmt(ch, True)} | {r} | {t} | {fmt(nom, True) if nom else '—'} |")
    others = sorted({lever for *_, f in units for lever in f.get("others", {})})
    if others:
        print()
        print("## Other levers, per learner and claw, over seeds (changes paired with the same unit's rows)")
        print()
        print("| lever | learner | claw | seeds | adapted (%) | change over pre-trained | change over `fitted` "
              "| nominal claw change over pre-trained |")
        print("|---|---|---|---|---|---|---|---|")
        for lever in others:
            for (claw, learner), fs in sorted(groups.items()):
                got = [(f, x, y) for f in fs for x, y in [f.get("others", {}).get(lever, (None, None))] if x is not None]
                if not got:
                    continue
                over_pre = [x - f["before"] for f, x, _ in got if f["before"] is not None]
                over_fit = [x - f["after"] for f, x, _ in got if f["after"] is not None]
                nom = [y - f["nominal_before"] for f, _, y in got
                       if y is not None and f.get("nominal_before") is not None]
                print(f"| {lever} | {learner} | {claw} | {len(got)} | {fmt([x for _, x, _ in got])} | {fmt(over_pre, True)} "
                      f"| {fmt(over_fit, True)} | {fmt(nom, True) if nom else '—'} |")
    learners = sorted({k[1] for k in after})
    if "visa" in learners and "crl-cpc" in learners:
        print()
        print("ViSA ÷ CRL (CPC) after adaptation (ratio of the seeds' means): " + ", ".join(
            f"{claw} {statistics.fmean(after[(claw, 'visa')]) / statistics.fmean(after[(claw, 'crl-cpc')]):.2f}"
            for claw in sorted({k[0] for k in after})
            if after.get((claw, "visa")) and after.get((claw, "crl-cpc")) and statistics.fmean(after[(claw, "crl-cpc")]) > 0))


if __name__ == "__main__":
    main()
