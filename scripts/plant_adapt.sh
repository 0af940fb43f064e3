#!/usr/bin/env bash
# Issue 24 item 2, the identified plant end to end: a pre-trained run, warm-started in the
# simulator centred on each claw's identified plant (`train --init-from RUN --plant FILE`),
# then evaluated in that simulator (the project's held-out sets, seeds 12345 and 777) and
# exported for the claw. The plants come from `scripts/sysid_truth.sh` (visa-calib excite and
# sysid on each HIL claw with its realistic drive: results/sysid-truth/CLAW-realistic/identified.toml).
# The HIL evaluation of the exports is `scripts/hil_claws.sh` (see results/sim-to-real/plant/summary.md).
#
#   scripts/plant_adapt.sh OUT SOURCE_RUN NAME [train flags...]
#   env: CLAWS ("weak stiff misassembled"), STEPS (200000), SEED (0)
#
# Writes OUT/NAME-CLAW/ (the adapted run, policy.visa, eval-200-seed*.json) and, for the source
# itself in each plant, OUT/NAME-CLAW/source-eval-200-seed*.json. Resumable: finished runs are skipped.
set -euo pipefail
out=$1 src=$2 name=$3
shift 3
B=${BIN:-target/release/visa-train}
CLAWS=${CLAWS:-"weak stiff misassembled"}
STEPS=${STEPS:-200000}
SEED=${SEED:-0}
mkdir -p "$out"
for claw in $CLAWS; do
  plant=results/sysid-truth/$claw-realistic/identified.toml
  dir=$out/$name-$claw
  [[ -f $dir/eval-200-seed777.json ]] && continue
  rm -rf "$dir"
  echo "$(date -u +%H:%M:%S) $name on $claw"
  RAYON_NUM_THREADS=1 "$B" train --init-from "$src" --plant "$plant" --env-steps "$STEPS" --seed "$SEED" \
    --precision f32 "$@" --out "$dir" > "$dir.log" 2>&1
  for es in 12345 777; do
    "$B" eval "$src" --plant "$plant" --episodes 200 --seed $es --json > "$dir/source-eval-200-seed$es.json"
    "$B" eval "$dir" --episodes 200 --seed $es --json --episodes-csv "$dir/eval-200-seed$es.csv" > "$dir/eval-200-seed$es.json.tmp"
    mv "$dir/eval-200-seed$es.json.tmp" "$dir/eval-200-seed$es.json"
  done
  rm -f "$dir/checkpoint.bin" "$dir.log"
done
echo "$(date -u +%H:%M:%S) done"
