#!/usr/bin/env bash
# Which fine-tuning settings make a policy better on an off-nominal claw (issue 24, item 3).
# One collection of logged episodes, then every lever fine-tunes the same run on the same logs,
# and each result runs on the claw on the same evaluation goals as the pre-trained policy (a
# paired comparison), and on the nominal claw (which fine-tuning must not hurt).
#
#   scripts/finetune_levers.sh OUT RUN_DIR [NAME="FINETUNE FLAGS" ...]
#   env: CLAW (weak; see scripts/claws.sh), EPISODES (100 collected), EXPLORE (0.3),
#        EVAL (50 evaluation episodes), GOALS (1000, the evaluation goal seed), SEED (0, the
#        collection's goals and noise, and fine-tuning's), EVAL_CLAWS ("$CLAW nominal", the claws
#        every model is evaluated on), PARALLEL (2 claws paced at once), B (the release binaries;
#        default: build them into target/release; give a copy to keep a run apart from rebuilds)
# A lever list of just "none" collects and evaluates the pre-trained policy only.
# A paced claw needs a core of its own: on the project's 2-core VM, with both cores training
# (even at SCHED_IDLE), a claw's replies came up to 0.6 s late in contact-heavy states and its
# servos' bus watchdogs tripped; with one core training, PARALLEL=1 ran clean.
#
# Without levers it measures: default (2000 updates, --sim-mix 0.5), critic-warmup
# (--critic-warmup 1000), bc (--bc 0.5), sim-mix-0.9, logs-only (--sim-mix 0), slow-actor
# (--lr-actor 3e-5), as-visa (--algo visa), and the update count and critic rate: few-updates
# (--updates 500), many-updates (--updates 8000), slow-critic (--lr-critic 3e-5). Relabelling
# is not a lever: the learner's sampler already gives every logged row the goals of its own
# future states and of the other rows. Resumable: finished steps are kept.
# Writes OUT/logs/ (the collection), OUT/LEVER/ (each fine-tuned run) and OUT/levers.csv:
#   lever,claw,episodes,successes,mean_final_error
# from OUT/rows/LEVER-CLAW.row, each beside LEVER-CLAW.runtime, its visa-runtime summary line
# (ticks, overruns, worst start lateness: whether the loop kept its rate).
set -euo pipefail
cd "$(dirname "$0")/.."
out=$1 run=$2
shift 2
CLAW=${CLAW:-weak}
EPISODES=${EPISODES:-100}
EXPLORE=${EXPLORE:-0.3}
EVAL=${EVAL:-50}
GOALS=${GOALS:-1000}
SEED=${SEED:-0}
PARALLEL=${PARALLEL:-2}
EVAL_CLAWS=${EVAL_CLAWS:-"$CLAW nominal"}
levers=("$@")
if [[ ${levers[*]:-} == none ]]; then
    levers=()
elif [[ ${#levers[@]} -eq 0 ]]; then
    levers=("default=" "critic-warmup=--critic-warmup 1000" "bc=--bc 0.5" "sim-mix-0.9=--sim-mix 0.9"
        "logs-only=--sim-mix 0" "slow-actor=--lr-actor 3e-5" "as-visa=--algo visa"
        "few-updates=--updates 500" "many-updates=--updates 8000" "slow-critic=--lr-critic 3e-5")
fi
# shellcheck source=scripts/claws.sh
source scripts/claws.sh
claws_binaries
mkdir -p "$out"
claws_workdir
[[ -f $run/policy.visa ]] || "$B/visa-train" export "$run" --out "$run/policy.visa"

collect_logs "$CLAW" "$run/policy.visa" "$EPISODES" "$SEED" "$EXPLORE" "$out/logs"
models=("pretrained=$run/policy.visa")
for l in ${levers[@]+"${levers[@]}"}; do
    name=${l%%=*} flags=${l#*=}
    if [[ ! -f $out/$name/policy.visa ]]; then
        rm -rf "$out/$name"
        # shellcheck disable=SC2086
        RAYON_NUM_THREADS=1 "$B/visa-train" finetune "$out"/logs/*.mcap --from "$run" --out "$out/$name" \
            --seed "$SEED" $flags > "$out/$name.log" 2>&1 || { cat "$out/$name.log" >&2; exit 1; }
    fi
    models+=("$name=$out/$name/policy.visa")
done

# Every model on the off-nominal claw and on the nominal one, each on a claw of its own,
# PARALLEL at a time. Each result is kept in OUT/rows/, so a rerun evaluates only what is new.
mkdir -p "$out/rows"
evaluate() { # lever model claw
    local k="$1-$3" r ok n err
    [[ -f $out/rows/$k.row ]] && return 0
    start_claw "$3" "$k" || return 1
    r=$(run_on_claw "$k" "$2" "$EVAL" "$GOALS") || r=
    stop_claw "$k"
    [[ -n $r ]] || return 1
    read -r ok n err <<< "$r"
    cp "$work/$k.summary" "$out/rows/$k.runtime"
    echo "$1,$3,$n,$ok,$err" > "$out/rows/$k.row"
}
status=0
running=0
for m in "${models[@]}"; do
    for claw in $EVAL_CLAWS; do
        if ((running >= PARALLEL)); then wait -n || status=1; running=$((running - 1)); fi
        evaluate "${m%%=*}" "${m#*=}" "$claw" &
        running=$((running + 1))
    done
done
while ((running > 0)); do wait -n || status=1; running=$((running - 1)); done
echo "lever,claw,episodes,successes,mean_final_error" > "$out/levers.csv"
cat "$out"/rows/*.row >> "$out/levers.csv" 2>/dev/null || true
cat "$out/levers.csv"
exit $status
