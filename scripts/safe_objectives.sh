#!/usr/bin/env bash
# ViSA's SaFE readings (and any other `train` variants) side by side, seeds paired, evaluated on
# the project's two held-out sets of 200 episodes (seeds 12345 and 777, which training and
# tuning never use). Resumable: a run whose evaluations exist is skipped, and one that was
# stopped part way continues from its last checkpoint (every 100k steps).
#
#   scripts/safe_objectives.sh OUT STEPS "SEEDS" "NAME=TRAIN FLAGS" ...
#   e.g. scripts/safe_objectives.sh results/safe-objectives/turn-200k 200000 "0 1 2" \
#          "boosted=--safe boosted" "ours=--safe ours"
#
# Runs go in two lanes of one thread each (RAYON_NUM_THREADS=1): on the project's 2-core VMs
# two one-thread learners make 1.5x the updates of one two-thread learner (visa-train/PERF.md).
# The results do not depend on the thread count. BIN picks the binary (default: the release build).
# KEEP_CHECKPOINTS=1 keeps each finished run's checkpoint.bin (tens of MB, ignored by git), so
# that it can be continued to a longer budget (`train --resume DIR --env-steps N`) or fine-tuned.
set -euo pipefail
out=$1 steps=$2 seeds=$3
shift 3
bin=${BIN:-target/release/visa-train}
lanes=${LANES:-2}
mkdir -p "$out"
jobs=()
for s in $seeds; do
  for v in "$@"; do jobs+=("${v%%=*}|${v#*=}|$s"); done
done
run_one() {
  local name=$1 flags=$2 seed=$3 dir="$out/$1-s$3"
  if [[ -f $dir/eval-200-seed777.json ]]; then return; fi
  if [[ -f $dir/checkpoint.bin ]]; then
    # Interrupted (a session ended, the machine restarted): continue from its last checkpoint,
    # exactly as if it had not stopped (`train --resume`; the rows after it are redone).
    echo "$(date -u +%H:%M:%S) resuming $dir from its checkpoint"
    RAYON_NUM_THREADS=1 "$bin" train --resume "$dir" --env-steps "$steps" >> "$dir.log" 2>&1
  else
    rm -rf "$dir"
    # shellcheck disable=SC2086
    RAYON_NUM_THREADS=1 "$bin" train $flags --env-steps "$steps" --seed "$seed" --out "$dir" > "$dir.log" 2>&1
  fi
  for es in 12345 777; do
    "$bin" eval "$dir" --episodes 200 --seed $es --json --episodes-csv "$dir/eval-200-seed$es.csv" > "$dir/eval-200-seed$es.json.tmp"
    mv "$dir/eval-200-seed$es.json.tmp" "$dir/eval-200-seed$es.json"
  done
  [[ -n ${KEEP_CHECKPOINTS:-} ]] || rm -f "$dir/checkpoint.bin"
  rm -f "$dir.log"
}
# Each lane takes the next job no lane has claimed (mkdir is atomic), so a lane whose jobs are
# already finished helps with the rest rather than standing idle. Claims last one invocation.
claims=$(mktemp -d)
trap 'rm -rf "$claims"' EXIT
lane() {
  local k=$1 i name flags seed
  for ((i = 0; i < ${#jobs[@]}; i++)); do
    mkdir "$claims/$i" 2> /dev/null || continue
    IFS='|' read -r name flags seed <<< "${jobs[i]}"
    echo "$(date -u +%H:%M:%S) lane $k: $name seed $seed"
    run_one "$name" "$flags" "$seed"
  done
}
for ((k = 0; k < lanes; k++)); do lane $k & done
wait
echo "$(date -u +%H:%M:%S) all done"
