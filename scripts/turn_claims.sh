#!/usr/bin/env bash
# Issue 23, item 4's last rows at working scale, in one resumable command:
#   - the augmentation ablation (the paper's Fig. 6): ViSA with its default objective and each
#     of the six hindsight distributions (strong, weak, middle, random-time, random-goal,
#     only-augment), on Turn (dclaw-turn-uniform) at 600k env steps, seeds 0-2;
#   - C-learning and GCBC once each (seed 0) on Turn at 1.2M, the main job's budget, for the
#     robot-tasks figure beside the CRL and ViSA runs of results/safe-objectives/turn-1200k.
#
#   scripts/turn_claims.sh [OUT]        # default OUT = results
#
# Writes OUT/robot-tasks/turn-1200k/{c-learning,gcbc}-s0 first (two lanes, about 1.5 h each on
# a 2-core VM), then OUT/augmentation/turn-600k/NAME-sS (18 runs, about 45 min each, two at a
# time), each with its two held-out evaluations of 200 episodes (seeds 12345 and 777); then a
# table.md (scripts/summarise_evals.py) and curves.png per folder. Stopped runs continue from
# their last checkpoint when it is run again (scripts/safe_objectives.sh). BIN picks the
# binary (default the release build: copy it elsewhere first if you will rebuild meanwhile);
# AUG_STEPS, BASE_STEPS and AUG_SEEDS change the budgets and seeds.
set -euo pipefail
out=${1:-results}
bin=${BIN:-target/release/visa-train}
here=$(dirname "$0")
turn="--task dclaw-turn-uniform"
table() {
  local dir=$1
  {
    echo "# $(basename "$(dirname "$dir")") $(basename "$dir"): success on the two held-out sets of 200 episodes"
    echo
    "$here/summarise_evals.py" "$dir"
  } > "$dir/table.md"
  "$bin" curves --out "$dir/curves.png" "$dir"/*-s?
}
base=$out/robot-tasks/turn-1200k
BIN=$bin "$here/safe_objectives.sh" "$base" "${BASE_STEPS:-1200000}" 0 \
  "c-learning=$turn --algo c-learning" "gcbc=$turn --algo gcbc"
table "$base"
aug=$out/augmentation/turn-600k
variants=()
for a in strong weak middle random-time random-goal only-augment; do
  variants+=("$a=$turn --algo visa --aug $a")
done
BIN=$bin "$here/safe_objectives.sh" "$aug" "${AUG_STEPS:-600000}" "${AUG_SEEDS:-0 1 2}" "${variants[@]}"
table "$aug"
echo "$(date -u +%H:%M:%S) $base/table.md, $aug/table.md"
