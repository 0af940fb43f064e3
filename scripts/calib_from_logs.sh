#!/usr/bin/env bash
# The joints' calibration errors fitted from a claw's logs (`finetune --offsets-from-logs`,
# issue 24): collect logged episodes of a policy on an off-nominal HIL claw with ROBEL's map,
# fit the plant and the offsets to them, and run the same policy on that claw with ROBEL's
# map and with the corrected calibration, on the same evaluation goals (a paired comparison).
#
#   scripts/calib_from_logs.sh OUT RUN_DIR
#   env: CLAW (misassembled; see scripts/claws.sh), EPISODES (100 collected), EXPLORE (0.3),
#        EVAL (50), GOALS (1000, the evaluation goal seed), SEED (0: the collection's goals and
#        noise, and the fit's held-out split), SIM_STEPS (200000, finetune's simulated stage;
#        the policy it trains is not evaluated here: scripts/hil_claws.sh with CALIB= does
#        that), B (the release binaries; default: build them into target/release)
# Writes OUT/logs/, OUT/tuned/ (finetune's run, with calibration.toml and finetune.json) and
# OUT/calib.csv: calibration,claw,episodes,successes,mean_final_error, and OUT/runtime-CALIB.txt,
# each evaluation's visa-runtime summary (its ticks, overruns and worst lateness). Resumable.
set -euo pipefail
cd "$(dirname "$0")/.."
out=$1 run=$2
CLAW=${CLAW:-misassembled}
EPISODES=${EPISODES:-100}
EXPLORE=${EXPLORE:-0.3}
EVAL=${EVAL:-50}
GOALS=${GOALS:-1000}
SEED=${SEED:-0}
SIM_STEPS=${SIM_STEPS:-200000}
# shellcheck source=scripts/claws.sh
source scripts/claws.sh
claws_binaries
mkdir -p "$out"
claws_workdir
[[ -f $run/policy.visa ]] || "$B/visa-train" export "$run" --out "$run/policy.visa"
collect_logs "$CLAW" "$run/policy.visa" "$EPISODES" "$SEED" "$EXPLORE" "$out/logs"
if [[ ! -f $out/tuned/finetune.json ]]; then
    rm -rf "$out/tuned"
    RAYON_NUM_THREADS=1 "$B/visa-train" finetune "$out"/logs/*.mcap --from "$run" --out "$out/tuned" \
        --seed "$SEED" --plant-from-logs --offsets-from-logs --updates 0 --sim-steps "$SIM_STEPS" \
        > "$out/tuned.log" 2>&1 || { cat "$out/tuned.log" >&2; exit 1; }
fi
[[ -f $out/tuned/calibration.toml ]] || { echo "the fit was refused: no calibration to run" >&2; exit 1; }
# A unit whose evaluations are written is finished: a rerun of the queue skips it.
if [[ -f $out/calib.csv ]]; then cat "$out/calib.csv"; exit 0; fi
start_claw "$CLAW" eval
{
    echo "calibration,claw,episodes,successes,mean_final_error"
    for c in robel fitted; do
        flags=()
        [[ $c == fitted ]] && flags=(--calib "$out/tuned/calibration.toml")
        r=$(run_on_claw eval "$run/policy.visa" "$EVAL" "$GOALS" "${flags[@]}")
        read -r ok n err <<< "$r"
        cp "$work/eval.summary" "$out/runtime-$c.txt"
        echo "$c,$CLAW,$n,$ok,$err"
    done
} > "$out/calib.csv.tmp"
mv "$out/calib.csv.tmp" "$out/calib.csv"
cat "$out/calib.csv"
