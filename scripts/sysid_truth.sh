#!/usr/bin/env bash
# What `visa-calib sysid` recovers against the truth (issue 24 item 2), per parameter, on three
# off-nominal HIL claws, each with the ideal drive (the law sysid fits) and with a realistic one
# (`hil serve --drive realistic`: a 2 ms current loop, a 0.01 N·m dead band, 0.02 N·m of gearbox
# friction — none of which sysid models):
#   weak:          servo gain 1.2 N·m/rad (nominal 2), valve damping 0.2 N·m·s/rad (nominal 0.1)
#   stiff:         valve friction 0.03 N·m (nominal 0) and damping 0.3 (3× nominal)
#   misassembled:  every joint 0.05 rad off ROBEL's map (the user calibrates with ROBEL's), and
#                  its servos act on each goal 100 ms (one 10 Hz tick) after it is written, on
#                  both drives (the ideal drive plus the latency; scripts/claws.sh's drive)
# Each: `visa-calib excite` (scripted steps and valve coast-downs) then `visa-calib sysid`.
#
# usage: scripts/sysid_truth.sh [OUT_DIR]     (default results/sysid-truth)
# writes OUT_DIR/recovery.csv (claw, drive, parameter, truth, identified, error_pct),
# OUT_DIR/summary.md, and each run's logs and identified calibration.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-results/sysid-truth}
cargo build --release -q -p hil -p calib-tools
B=target/release
mkdir -p "$OUT"
"$B/visa-calib" default --out "$OUT/robel.toml" > /dev/null

# The claws' true calibrations, as the HIL claws scripts define them (scripts/claws.sh).
work=$OUT
# shellcheck source=scripts/claws.sh
source scripts/claws.sh
truth() { claw_calib "$1" "$1-truth"; } # claw -> $OUT/CLAW-truth.toml, its true plant

echo "claw,drive,parameter,truth,identified,error_pct" > "$OUT/recovery.csv"
for claw in weak stiff misassembled; do
    t=$(truth "$claw")
    for drive in ideal realistic; do
        d="$OUT/$claw-$drive"
        rm -rf "$d"; mkdir -p "$d"
        spec=$drive
        if [[ $claw == misassembled ]]; then
            if [[ $drive == ideal ]]; then spec=latency=100ms; else spec=$(claw_drive "$claw"); fi
        fi
        "$B/hil" serve --robot dclaw --calib "$t" --drive "$spec" --link "$d/claw" --pace > "$d/hil.log" 2>&1 &
        hil=$!
        sleep 1
        "$B/visa-calib" excite --yes --port "$d/claw" --calib "$OUT/robel.toml" --out "$d/excite.mcap" > "$d/excite.txt" 2>&1
        kill "$hil"; wait "$hil" 2>/dev/null || true
        "$B/visa-calib" sysid "$d/excite.mcap" --out "$d/identified.toml" > "$d/sysid.txt" 2>&1 || true
        python3 - "$t" "$d/identified.toml" "$claw" "$drive" >> "$OUT/recovery.csv" <<'EOF'
import sys, tomllib
truth = tomllib.load(open(sys.argv[1], "rb")).get("plant", {})
try:
    got = tomllib.load(open(sys.argv[2], "rb")).get("plant", {})
except FileNotFoundError:
    got = {}
nominal = {"kp": 2.0, "valve_damping": 0.1, "valve_friction": 0.0, "delay": 0.0}
# The dead time is the drive's, not the calibration's: 100 ms on the mis-assembled claw.
if sys.argv[3] == "misassembled":
    truth = {**truth, "delay": 0.1}
for p in ["kp", "valve_damping", "valve_friction", "delay", "time_constant"]:
    t = truth.get(p, nominal.get(p))
    g = got.get(p)
    err = "" if t in (None, 0.0) or g is None else f"{100 * (g - t) / t:+.1f}"
    print(f"{sys.argv[3]},{sys.argv[4]},{p},{'' if t is None else t},{'' if g is None else f'{g:.4f}'},{err}")
EOF
    done
done

python3 - "$OUT" <<'EOF'
import csv, sys
out = sys.argv[1]
rows = list(csv.DictReader(open(f"{out}/recovery.csv")))
lines = ["# What sysid recovers against the truth", "",
         "`scripts/sysid_truth.sh` (one excitation run per claw and drive; truth from the HIL claw's",
         "calibration, nominal where the claw does not set it, and the dead time from its drive; the servo time constant has no truth:",
         "the virtual servo is not a first-order system).", "",
         "| claw | drive | kp (truth → found) | valve damping | valve friction | dead time (s) | time constant found |",
         "|---|---|---|---|---|---|---|"]
by = {}
for r in rows:
    by.setdefault((r["claw"], r["drive"]), {})[r["parameter"]] = r
def cell(r):
    if not r["identified"]:
        return f"{r['truth']} → not identified"
    e = f" ({r['error_pct']} %)" if r["error_pct"] else ""
    return f"{r['truth']} → {r['identified']}{e}"
for (claw, drive), ps in by.items():
    tc = ps["time_constant"]["identified"] or "–"
    lines.append(f"| {claw} | {drive} | {cell(ps['kp'])} | {cell(ps['valve_damping'])} | {cell(ps['valve_friction'])} | {cell(ps['delay'])} | {tc} s |")
open(f"{out}/summary.md", "w").write("\n".join(lines) + "\n")
print("\n".join(lines))
EOF
