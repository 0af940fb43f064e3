#!/usr/bin/env python3
"""Success of paired runs from their held-out evaluations, as a Markdown table.

    scripts/summarise_evals.py RESULTS_DIR|LABEL=RUN,RUN,... ... [--sets 12345,777] [--prefix eval]
                               [--against NAME]

Every run directory NAME-sS under a RESULTS_DIR counts, grouped by NAME; LABEL=RUN,RUN,... names
a group's run directories directly. A run's evaluation set E is eval-200-seedE.json (written by
`visa-train eval --json`, e.g. by scripts/safe_objectives.sh) or, failing that, the episode
rows eval-200-seedE.csv (`eval --episodes-csv`, whose start_error_rad is the goal distance), so
older runs count too. A seed's success is the
mean over the evaluation sets, each set equally weighted; the table gives mean ± sample standard
deviation over seeds, overall and by goal distance (near / middle / far thirds of a half turn;
a dash where no episode fell in the bin, as for Screw, whose goals start at the valve), and
every seed's own figure, so nothing is hidden behind the mean. `--prefix mujoco` reads
mujoco-200-seedE.json instead: the same policies' episodes in MuJoCo
(scripts/fetch_policy_mujoco.py). `--air` (Pick & Place) adds success on the goals on the table
and on those in the air, each episode's goal height read from eval-200-seedE.csv (every prefix's
episode rows are those episodes, in that order). `--against NAME` adds a second table: each
other group's mean minus NAME's, overall and per bin, in points, with the difference's standard
error (Welch: sqrt(s1²/n1 + s2²/n2)) and the difference measured in those errors, which is how
the results' summaries call a gap "within noise"; a group of one seed has no spread, so no error.
"""
import argparse
import csv
import json
import math
import re
import statistics
import sys
from pathlib import Path


def mean_std(v):
    """Mean and sample standard deviation; undefined (NaN) when any value is (an empty bin)."""
    if not v or any(math.isnan(x) for x in v):
        return float("nan"), float("nan")
    return statistics.fmean(v), (statistics.stdev(v) if len(v) > 1 else float("nan"))


def load_set(d, s, prefix="eval"):
    """(success, {bin: success}, final error) of one evaluation set of run `d`, or None."""
    j, c = d / f"{prefix}-200-seed{s}.json", d / f"{prefix}-200-seed{s}.csv"
    if j.exists():
        e = json.loads(j.read_text())
        # A bin no episode fell in (every Screw goal is "near") has no success rate, not 0 %.
        by = {b: e["by_distance"][b] for b in BINS}
        by = {b: v["success"] if v.get("episodes", 1) > 0 else float("nan") for b, v in by.items()}
        return e["success"], by, e["final_error"]
    if c.exists():
        with c.open() as f:
            rows = list(csv.DictReader(f))
        third = math.pi / 3
        def bin_of(r):
            dist = float(r["start_error_rad"])
            return "near" if dist < third else "middle" if dist < 2 * third else "far"
        by = {b: [int(r["success"]) for r in rows if bin_of(r) == b] for b in BINS}
        return (
            statistics.fmean(int(r["success"]) for r in rows),
            {b: statistics.fmean(v) if v else float("nan") for b, v in by.items()},
            statistics.fmean(float(r["final_error_rad"]) for r in rows),
        )
    return None


BINS = ("near", "middle", "far")


def air_split(d, s, prefix):
    """(success on table goals, success on goals in the air) of one set, or None."""
    starts, rows = d / f"eval-200-seed{s}.csv", d / f"{prefix}-200-seed{s}.csv"
    if not (starts.exists() and rows.exists()):
        return None
    with starts.open() as f:
        goals = list(csv.DictReader(f))
    with rows.open() as f:
        ends = list(csv.DictReader(f))
    if len(goals) != len(ends) or "goal_z" not in (goals[0] if goals else {}):
        return None
    # A goal in the air is raised above the block's resting height (the table goals sit at it).
    air = [float(g["goal_z"]) > float(g["block_start_z"]) + 1e-3 for g in goals]
    split = []
    for want in (False, True):
        v = [int(e["success"]) for e, a in zip(ends, air) if a == want]
        split.append(statistics.fmean(v) if v else float("nan"))
    return tuple(split)


def difference(seeds, ref, key):
    """`seeds` minus `ref` in `key`, in points, with its Welch standard error when both have spread."""
    (mv, sv), (mr, sr) = (mean_std([100 * x[key] for x in g.values()]) for g in (seeds, ref))
    d = mv - mr
    if math.isnan(d):
        return "—"
    if len(seeds) < 2 or len(ref) < 2:
        return f"{d:+.1f} (one seed: no error)"
    se = math.sqrt(sv**2 / len(seeds) + sr**2 / len(ref))
    return f"{d:+.1f} (SE {se:.1f}, {d / se:+.1f})" if se > 0 else f"{d:+.1f} (SE 0)"


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("sources", nargs="+", help="a results directory, or LABEL=RUN,RUN,...")
    p.add_argument("--sets", default="12345,777", help="evaluation seeds, comma-separated")
    p.add_argument("--prefix", default="eval", help="read PREFIX-200-seedE.json (eval; mujoco for the MuJoCo check)")
    p.add_argument("--air", action="store_true", help="also success on table goals and on goals in the air")
    p.add_argument("--against", metavar="NAME", help="also each group's difference from group NAME, with its standard error")
    a = p.parse_args()
    sets = a.sets.split(",")
    runs = []
    for src in a.sources:
        if "=" in src:
            label, dirs = src.split("=", 1)
            for i, d in enumerate(dirs.split(",")):
                # A run directory named NAME-sS is seed S; any other counts in the order given.
                m = re.fullmatch(r".+-s(\d+)", Path(d).name)
                runs.append((label, int(m.group(1)) if m else i, Path(d)))
        else:
            for d in sorted(Path(src).iterdir()):
                m = re.fullmatch(r"(.+)-s(\d+)", d.name)
                if d.is_dir() and m:
                    runs.append((m.group(1), int(m.group(2)), d))
    groups = {}
    for name, seed, d in runs:
        evals = [load_set(d, s, a.prefix) for s in sets]
        if any(e is None for e in evals):
            print(f"skipping {d}: not every evaluation set is there", file=sys.stderr)
            continue
        row = {"all": statistics.fmean(e[0] for e in evals), "error": statistics.fmean(e[2] for e in evals)}
        for b in BINS:
            row[b] = statistics.fmean(e[1][b] for e in evals)
        if a.air:
            splits = [air_split(d, s, a.prefix) for s in sets]
            if any(x is None for x in splits):
                sys.exit(f"{d}: --air needs every set's {a.prefix} and eval episode CSVs, with goal heights")
            row["table"] = statistics.fmean(x[0] for x in splits)
            row["air"] = statistics.fmean(x[1] for x in splits)
        group = groups.setdefault(name, {})
        if seed in group:
            sys.exit(f"{name}: two runs of seed {seed} ({d} and one before it); give each seed once")
        group[seed] = row
    if not groups:
        sys.exit(f"no evaluated runs in {', '.join(a.sources)}")
    # One seed has no spread: its figure alone; a bin with no episodes: a dash.
    pct = lambda ms: "—" if math.isnan(ms[0]) else f"{100 * ms[0]:.1f}" + ("" if math.isnan(ms[1]) else f" ± {100 * ms[1]:.1f}")
    extra = " table goals | air goals |" if a.air else ""
    print(f"| run | seeds | success | near | middle | far |{extra} final error (rad; m for Fetch) | per seed |")
    print("|---|---|---|---|---|---|" + ("---|---|" if a.air else "") + "---|---|")
    for name, seeds in groups.items():
        col = lambda k: [seeds[s][k] for s in sorted(seeds)]
        per_seed = ", ".join(f"s{s}: {100 * seeds[s]['all']:.1f}" for s in sorted(seeds))
        err = mean_std(col("error"))
        air = f" {pct(mean_std(col('table')))} | {pct(mean_std(col('air')))} |" if a.air else ""
        err = f"{err[0]:.3f}" + ("" if math.isnan(err[1]) else f" ± {err[1]:.3f}")
        print(
            f"| {name} | {len(seeds)} | {pct(mean_std(col('all')))} | {pct(mean_std(col('near')))} "
            f"| {pct(mean_std(col('middle')))} | {pct(mean_std(col('far')))} |{air} {err} | {per_seed} |"
        )
    if a.against is not None:
        if a.against not in groups:
            sys.exit(f"--against {a.against}: no such group (groups: {', '.join(groups)})")
        print()
        print(f"Against {a.against}, in points (Welch standard error; the difference in standard errors):")
        print()
        print("| run | seeds | success | near | middle | far |")
        print("|---|---|---|---|---|---|")
        ref = groups[a.against]
        for name, seeds in groups.items():
            if name == a.against:
                continue
            cells = [difference(seeds, ref, k) for k in ("all",) + BINS]
            print(f"| {name} | {len(seeds)} vs {len(ref)} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
