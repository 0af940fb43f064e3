#!/usr/bin/env bash
# Exported policies on the project's HIL claws, through the robot binary (issue 24): each claw
# is a `hil serve` whose plant is not the simulator's, and `visa-runtime` runs each model on it
# with the same goals (seed GOALS) for every model and claw, so the comparison is paired.
#
#   nominal       ROBEL's plant, the realistic drive
#   weak          servo gain 1.2 N·m/rad (nominal 2), valve damping 0.2 (nominal 0.1)
#   stiff         valve friction 0.03 N·m (nominal 0) and damping 0.3 (3x nominal)
#   misassembled  every joint 0.05 rad off ROBEL's map (the runtime uses ROBEL's), and one
#                 10 Hz tick (100 ms) of latency before each goal position acts
# Every claw but `ideal` uses `hil serve --drive realistic` (a 2 ms current loop, a dead
# band, gearbox friction), which no simulator here models; `ideal` is ROBEL's plant with the
# ideal drive, the simulator's own law.
#
#   scripts/hil_claws.sh OUT.csv MODEL.visa [MODEL.visa ...]
#   env: EPISODES (50), GOALS (1000, the goal seed), CLAWS ("ideal nominal weak stiff misassembled")
#
# The claws run side by side (one pty each, paced in real time); within a claw the models run
# one after another. Writes OUT.csv: claw,model,episodes,successes,mean_final_error.
set -euo pipefail
cd "$(dirname "$0")/.."
out=$1
shift
EPISODES=${EPISODES:-50}
GOALS=${GOALS:-1000}
CLAWS=${CLAWS:-"ideal nominal weak stiff misassembled"}
B=target/release
cargo build --release -q -p hil -p visa-runtime -p calib-tools
work=$(mktemp -d)
trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$work"' EXIT
"$B/visa-calib" default --out "$work/robel.toml" > /dev/null

claw_calib() { # claw -> its true calibration (and plant)
    local f="$work/$1.toml"
    case $1 in
        nominal | ideal) cp "$work/robel.toml" "$f" ;;
        weak) cp "$work/robel.toml" "$f"; printf '\n[plant]\nkp = 1.2\nvalve_damping = 0.2\n' >> "$f" ;;
        stiff) cp "$work/robel.toml" "$f"; printf '\n[plant]\nvalve_damping = 0.3\nvalve_friction = 0.03\n' >> "$f" ;;
        misassembled) python3 - "$work/robel.toml" "$f" <<'EOF'
import re, sys
text = open(sys.argv[1]).read()
out = re.sub(r"^offset = (\S+)$", lambda m: f"offset = {float(m.group(1)) + 0.05}", text, flags=re.M)
open(sys.argv[2], "w").write(out)
EOF
        ;;
        *) echo "unknown claw $1" >&2; exit 2 ;;
    esac
    echo "$f"
}

claw_drive() {
    case $1 in
        ideal) echo ideal ;;
        misassembled) echo "current_tau=2ms,deadband=0.01,friction=0.02,latency=100ms" ;;
        *) echo realistic ;;
    esac
}

one_claw() {
    local claw=$1 rows="$work/$1.csv"
    shift
    local calib drive
    calib=$(claw_calib "$claw")
    drive=$(claw_drive "$claw")
    "$B/hil" serve --robot dclaw --calib "$calib" --drive "$drive" --link "$work/$claw.pty" --pace \
        > "$work/$claw.hil.log" 2>&1 &
    local hil=$!
    sleep 1
    : > "$rows"
    for model in "$@"; do
        local line
        line=$("$B/visa-runtime" --port "$work/$claw.pty" --model "$model" --episodes "$EPISODES" \
            --goal random --seed "$GOALS" --margin-ms 40 --max-failed-ticks 20 2> "$work/$claw.err" | tail -1) || {
            echo "$claw: $model failed:" >&2; cat "$work/$claw.err" >&2; kill "$hil"; return 1; }
        local ok n err
        ok=$(echo "$line" | sed -E 's/.*success ([0-9]+)\/([0-9]+).*/\1/')
        n=$(echo "$line" | sed -E 's/.*success ([0-9]+)\/([0-9]+).*/\2/')
        err=$(echo "$line" | sed -E 's/.*mean final angle error ([0-9.]+) rad.*/\1/')
        echo "$claw,$model,$n,$ok,$err" >> "$rows"
        echo "$(date -u +%H:%M:%S) $claw $model: $ok/$n, mean final error $err rad" >&2
    done
    kill "$hil"; wait "$hil" 2>/dev/null || true
}

pids=()
for claw in $CLAWS; do
    one_claw "$claw" "$@" &
    pids+=($!)
done
status=0
for p in "${pids[@]}"; do wait "$p" || status=1; done
echo "claw,model,episodes,successes,mean_final_error" > "$out"
for claw in $CLAWS; do cat "$work/$claw.csv" >> "$out"; done
exit $status
