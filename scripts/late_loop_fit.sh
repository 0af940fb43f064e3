#!/usr/bin/env bash
# Does a control loop that runs late bias the plant `finetune --plant-from-logs` fits to its logs?
#
#   scripts/late_loop_fit.sh OUT [BINARIES_DIR ...]
#   env: B (the release binaries that train the toy policy and serve and run the claw; default:
#        build them into target/release)
#
# One toy policy (the end-to-end test's, trained in a plant that is not the claw's: gain 3, valve
# damping 0.05, friction 0.01, so the fit has to move to the truth and keeping its starting
# values cannot pass for a good fit), the ideal-drive HIL claw (ROBEL's plant exactly: servo
# gain 2 N·m/rad, valve damping 0.1 N·m·s/rad, friction 0), and two logged sessions of 6 episodes
# on it: `steady`, left alone, and `stalled`, whose visa-runtime is stopped (SIGSTOP) for 150 ms
# every 1.1 s, as a loaded host preempts it (its ticks then start late and the absolute deadlines
# catch up; 150 ms stays under the servos' 300 ms bus watchdog). Then the binaries in each
# BINARIES_DIR (default target/release; give an older build to compare) fit the plant to each
# session's logs. A stall of the HIL itself is not tried: the virtual servos would apply the
# writes queued during it only when it resumes, which no log can show and a real servo never does.
#
# Writes OUT/toy/ (the policy's run), OUT/steady/ and OUT/stalled/ (the MCAP logs), and
# OUT/fits.csv: binaries,session,kp,valve_damping,valve_friction,train_joint_rms,train_valve_rms,
# holdout_joint_rms,holdout_valve_rms,late_ticks (late_ticks empty for builds that do not report it).
set -euo pipefail
cd "$(dirname "$0")/.."
out=$1
shift
# shellcheck source=scripts/claws.sh
source scripts/claws.sh
claws_binaries
dirs=("$@")
[[ ${#dirs[@]} -gt 0 ]] || dirs=("$B")
mkdir -p "$out"
claws_workdir

if [[ ! -f $out/toy/policy.visa ]]; then
    rm -rf "$out/toy"
    cp "$work/robel.toml" "$work/start.toml"
    printf '\n[plant]\nkp = 3.0\nvalve_damping = 0.05\nvalve_friction = 0.01\n' >> "$work/start.toml"
    "$B/visa-train" train --plant "$work/start.toml" --task dclaw-turn-fixed --algo visa --hidden 32,32 --repr 16 --batch 16 \
        --envs 8 --warmup 640 --env-steps 1280 --eval-every 640 --eval-episodes 2 --utd 0.25 \
        --out "$out/toy" > /dev/null
    "$B/visa-train" export "$out/toy" --out "$out/toy/policy.visa" > /dev/null
fi

session() { # name stall(0|1)
    [[ -d $out/$1 ]] && return 0
    start_claw ideal "$1"
    "$B/visa-runtime" --port "$work/$1.pty" --model "$out/toy/policy.visa" --margin-ms 20 \
        --episodes 6 --goal random --explore 0.3 --seed 5 --log "$out/$1.tmp" > "$work/$1.out" 2>&1 &
    local pid=$!
    if [[ $2 == 1 ]]; then
        sleep 2
        while kill -0 "$pid" 2>/dev/null; do
            kill -STOP "$pid" 2>/dev/null || break
            sleep 0.15
            kill -CONT "$pid" 2>/dev/null || break
            sleep 1.1
        done
    fi
    wait "$pid" || { cat "$work/$1.out" >&2; return 1; }
    stop_claw "$1"
    tail -1 "$work/$1.out"
    mv "$out/$1.tmp" "$out/$1"
}
session steady 0
session stalled 1

echo "binaries,session,kp,valve_damping,valve_friction,train_joint_rms,train_valve_rms,holdout_joint_rms,holdout_valve_rms,late_ticks" > "$out/fits.csv"
for d in "${dirs[@]}"; do
    for s in steady stalled; do
        rm -rf "$work/fit"
        RAYON_NUM_THREADS=1 "$d/visa-train" finetune "$out/$s"/*.mcap --from "$out/toy" --out "$work/fit" \
            --plant-from-logs --sim-steps 640 --seed 0 > /dev/null 2>&1
        python3 - "$work/fit/finetune.json" "$d" "$s" >> "$out/fits.csv" <<'PY'
import json, sys
f = json.load(open(sys.argv[1]))["plant_fit"]
p, h = f["plant"], f.get("holdout_after") or ["", ""]
print(",".join(str(x) for x in [sys.argv[2], sys.argv[3], p["kp"], p["valve_damping"], p["valve_friction"],
      *f["train_after"], *h, f.get("late_ticks", "")]))
PY
    done
done
cat "$out/fits.csv"
