#!/usr/bin/env bash
# Exported policies on the project's HIL claws, through the robot binary (issue 24): each claw
# is a `hil serve` whose plant is not the simulator's, and `visa-runtime` runs each model on it
# with the same goals (seed GOALS) for every model and claw, so the comparison is paired.
#
# The claws are defined in scripts/claws.sh (ideal, nominal, weak, stiff, misassembled).
#
#   scripts/hil_claws.sh OUT.csv MODEL.visa [MODEL.visa ...]
#   env: EPISODES (50), GOALS (1000, the goal seed), CLAWS ("ideal nominal weak stiff misassembled"),
#        PARALLEL (2), B (the release binaries; default: build them into target/release; give
#        another build's to compare builds on the same claws and goals), CALIB (the
#        calibration `visa-runtime` is given: a file, e.g. a `finetune --offsets-from-logs`
#        calibration.toml; `truth` for each claw's own, what `visa-calib zero` would measure;
#        default ROBEL's map, as a user who skipped calibrating would run)
#
# PARALLEL claws run side by side (one pty each, paced in real time); within a claw the models
# run one after another. A paced claw needs a core of its own: on the project's 2-core VM with
# both cores training (even at SCHED_IDLE) a claw's replies came up to 0.6 s late in
# contact-heavy states and its servos' bus watchdogs tripped; with no training, four claws passed
# a short check, and with one core training, one claw ran clean.
# Writes OUT.csv: claw,model,episodes,successes,mean_final_error.
set -euo pipefail
cd "$(dirname "$0")/.."
out=$1
shift
EPISODES=${EPISODES:-50}
GOALS=${GOALS:-1000}
CLAWS=${CLAWS:-"ideal nominal weak stiff misassembled"}
PARALLEL=${PARALLEL:-2}
# shellcheck source=scripts/claws.sh
source scripts/claws.sh
claws_binaries
claws_workdir

one_claw() {
    local claw=$1 rows="$work/$1.csv" model r ok n err
    shift
    : > "$rows"
    start_claw "$claw" "$claw" || return 1
    local calib=()
    case ${CALIB:-} in
        "") ;;
        truth) calib=(--calib "$work/$claw.toml") ;;
        *) calib=(--calib "$CALIB") ;;
    esac
    for model in "$@"; do
        r=$(run_on_claw "$claw" "$model" "$EPISODES" "$GOALS" "${calib[@]}") || r=
        [[ -n $r ]] || { stop_claw "$claw"; return 1; }
        read -r ok n err <<< "$r"
        echo "$claw,$model,$n,$ok,$err" >> "$rows"
        echo "$(date -u +%H:%M:%S) $claw $model: $ok/$n, mean final error $err rad" >&2
    done
    stop_claw "$claw"
}

status=0
running=0
for claw in $CLAWS; do
    if ((running >= PARALLEL)); then wait -n || status=1; running=$((running - 1)); fi
    one_claw "$claw" "$@" &
    running=$((running + 1))
done
while ((running > 0)); do wait -n || status=1; running=$((running - 1)); done
echo "claw,model,episodes,successes,mean_final_error" > "$out"
for claw in $CLAWS; do cat "$work/$claw.csv" >> "$out"; done
exit $status
