#!/usr/bin/env bash
# Issue 24 item 5, the simulator out of sample: `visa-train sim-check` on the shipped MuJoCo
# traces (the set the contact model was tuned on), on the two committed held-out sets, and on
# fresh held-out sets generated here by MuJoCo (scripts/mujoco_traces.py, seeds never used
# for tuning; the traces are regenerated, not committed: 1.7 MB each). Writes OUT/NAME.json
# (sim-check --json, every episode's errors) and OUT/summary.md.
#
#   scripts/sim_fidelity.sh OUT ["SEEDS"]      (default seeds: 6001 to 6010; 5001 to 5005 were the development sets of the 2026-12-21 contact fixes)
#   needs: pip install mujoco==4.0.1 numpy; BIN picks the binary (default: the release build)
set -euo pipefail
out=$1 seeds=${2:-"6001 6002 6003 6004 6005 6006 6007 6008 6009 6010"}
B=${BIN:-target/release/visa-train}
mkdir -p "$out"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
sets=("shipped=../shared/reference/mujoco-dclaw-traces.csv"
  "heldout-seed2026=dclaw-sim/data/mujoco-heldout-seed2026.csv"
  "heldout-seed4711=dclaw-sim/data/mujoco-heldout-seed4711.csv")
for s in $seeds; do
  python3 scripts/mujoco_traces.py generate --seed "$s" --episodes 200 --out "$tmp/seed$s.csv" > /dev/null
  sets+=("fresh-seed$s=$tmp/seed$s.csv")
done
for set in "${sets[@]}"; do
  "$B" sim-check --traces "${set#*=}" --json > "$out/${set%%=*}.json"
done
python3 - "$out" "${sets[@]%%=*}" <<'PY'
import json, statistics, sys
out, names = sys.argv[1], sys.argv[2:]
rows = ["| set | joint RMS, rad | valve RMS, rad | worst episode (its joint RMS) | others' joint RMS | worst final valve error, rad |",
        "|---|---|---|---|---|---|"]
fresh = []
for n in names:
    v = json.load(open(f"{out}/{n}.json"))
    eps = v["per_episode"]
    worst = max(eps, key=lambda e: e["joint_rms_error"])
    rows.append(f"| {n} | {v['joint_rms_error']:.2e} | {v['valve_rms_error']:.2e} | {worst['episode']} ({worst['joint_rms_error']:.2e}) "
                f"| {v['joint_rms_error_without_worst']:.2e} | {v['worst_final_valve_error']:.2e} |")
    if n.startswith("fresh"):
        fresh.append((v["joint_rms_error"], v["valve_rms_error"]))
if len(fresh) >= 2:
    j, a = zip(*fresh)
    rows.append(f"| fresh sets, mean ± sample std ({len(fresh)}) | {statistics.mean(j):.2e} ± {statistics.stdev(j):.2e} "
                f"| {statistics.mean(a):.2e} ± {statistics.stdev(a):.2e} | | | |")
    rows.append(f"| fresh sets within 0.01 rad joint / 0.02 rad valve RMS | {sum(x <= 0.01 for x in j)} of {len(j)} | {sum(x <= 0.02 for x in a)} of {len(a)} | | | |")
open(f"{out}/summary.md", "w").write("\n".join(rows) + "\n")
print("\n".join(rows))
PY
