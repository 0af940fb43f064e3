#!/usr/bin/env bash
# Sim-to-"real" with the HIL claw standing in for the robot (issue 8): a policy trained on the
# nominal simulator is deployed on a claw whose plant is away from nominal (servo gain 1.2
# instead of 2 N·m/rad, valve damping 0.2 instead of 0.1 N·m·s/rad); each round it collects
# episodes with exploration, is fine-tuned offline from all logs so far, and is evaluated again.
#
# usage: scripts/sim_to_real.sh RUN_DIR [OUT_DIR]
#   RUN_DIR: a `visa-train train` run on dclaw-turn-uniform (holds checkpoint.bin and policy.visa)
#   env: SEEDS ("0 1 2"), ROUNDS (2), EVAL (20 episodes), COLLECT (10 episodes), UPDATES (1000)
# writes OUT_DIR/rounds.csv (seed, round, success, mean_error), OUT_DIR/rounds.png, logs and runs.
set -euo pipefail
cd "$(dirname "$0")/.."
RUN=${1:?usage: scripts/sim_to_real.sh RUN_DIR [OUT_DIR]}
OUT=${2:-results/sim-to-real}
SEEDS=${SEEDS:-"0 1 2"}
ROUNDS=${ROUNDS:-2}
EVAL=${EVAL:-20}
COLLECT=${COLLECT:-10}
UPDATES=${UPDATES:-1000}
cargo build --release -q -p hil -p visa-runtime -p visa-train -p calib-tools
B=target/release
mkdir -p "$OUT"
"$B/visa-calib" default --out "$OUT/claw.toml" > /dev/null
printf '\n[plant]\nkp = 1.2\nvalve_damping = 0.2\n' >> "$OUT/claw.toml"

# Runs the policy $2 on claw $1 for $3 episodes with exploration $4, seed $5, logging into $6.
deploy() {
    "$B/visa-runtime" --port "$1" --model "$2" --episodes "$3" --explore "$4" --seed "$5" \
        --goal random --margin-ms 40 --max-failed-ticks 20 --log "$6"
}

one_seed() {
    local s=$1 d="$OUT/seed$s"
    rm -rf "$d"; mkdir -p "$d"
    "$B/hil" serve --robot dclaw --calib "$OUT/claw.toml" --link "$d/claw" --pace > "$d/hil.log" 2>&1 &
    local hil=$!
    sleep 1
    local from="$RUN" policy="$RUN/policy.visa"
    for r in $(seq 0 "$ROUNDS"); do
        # The same evaluation goals every round (seed 1000 + s): a paired comparison.
        local line
        line=$(deploy "$d/claw" "$policy" "$EVAL" 0 $((1000 + s)) "$d/eval$r" | tail -1)
        echo "seed $s round $r: $line"
        local ok err
        ok=$(echo "$line" | sed -E 's/.*success ([0-9]+)\/([0-9]+).*/\1 \2/' | awk '{print $1 / $2}')
        err=$(echo "$line" | sed -E 's/.*mean final angle error ([0-9.]+) rad.*/\1/')
        echo "$s,$r,$ok,$err" >> "$d/rounds.csv"
        [ "$r" -eq "$ROUNDS" ] && break
        deploy "$d/claw" "$policy" "$COLLECT" 0.3 $((2000 + 10 * s + r)) "$d/collect$r" > /dev/null
        if ! "$B/visa-train" finetune "$d"/collect*/*.mcap --from "$from" --out "$d/round$((r + 1))" \
            --updates "$UPDATES" --sim-mix 0.5 --seed "$s" > "$d/finetune$r.txt" 2>&1; then
            echo "seed $s round $r: finetune failed:"; cat "$d/finetune$r.txt"; kill "$hil"; return 1
        fi
        tail -2 "$d/finetune$r.txt"
        from="$d/round$((r + 1))"
        policy="$from/policy.visa"
    done
    kill "$hil" 2> /dev/null || true
    wait "$hil" 2> /dev/null || true
}

# Seeds one after another: fine-tuning takes both cores, and a starved HIL claw misses replies.
for s in $SEEDS; do one_seed "$s"; done
echo "seed,round,success,mean_error" > "$OUT/rounds.csv"
for s in $SEEDS; do cat "$OUT/seed$s/rounds.csv" >> "$OUT/rounds.csv"; done
"$B/visa-train" plot-csv "$OUT/rounds.csv" --x round --y success --band \
    --title "HIL claw off nominal: success before and after each fine-tuning round" --out "$OUT/rounds.png"
"$B/visa-train" plot-csv "$OUT/rounds.csv" --x round --y success --label seed \
    --title "per seed" --out "$OUT/rounds-per-seed.png"
cat "$OUT/rounds.csv"
