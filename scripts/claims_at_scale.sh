#!/usr/bin/env bash
# Issue 23, item 4: every row still missing at working scale, as one resumable queue, in the
# order the claims need them (each step two one-thread lanes, scripts/safe_objectives.sh):
#
#   1. C-learning and GCBC once each (seed 0) on Turn at 1.2M, the main job's budget, for the
#      robot-tasks figure: OUT/robot-tasks/turn-1200k.
#   2. The augmentation ablation (the paper's Fig. 6): ViSA with its default objective and each
#      of the six hindsight distributions, and CRL (CPC), the figure's reference line, Turn at
#      600k, seeds 0-2: OUT/augmentation/turn-600k. Its checkpoints are kept: `strong` is the
#      default ViSA and `crl-cpc` is step 3's CRL (CPC), and step 3 continues them.
#      Then C-learning's seeds 1 and 2 (OUT/robot-tasks/turn-1200k), since its seed 0 beat
#      every other learner by 18 points.
#   3. Every objective on Turn at 1.2M, seeds 0-2, all on this simulator (MuJoCo's contact
#      sets, since 2026-12-21; results/safe-objectives/turn-1200k's runs predate them):
#      first ViSA `boosted` (the default) and CRL (CPC), then `ours`, CRL (NCE), `conditional`
#      and `factorcl`: OUT/safe-objectives/turn-1200k-contact-sets. Runs of the same command on
#      this simulator that are finished are copied, not retrained (ViSA `boosted` seeds 0-2:
#      results/main-job/new-plant; CRL (CPC) seed 2: results/sim-to-real/fitted/sources); the
#      others continue step 2's `strong` and `crl-cpc` runs from 600k when their checkpoints are
#      still in this checkout. Checkpoints are kept: these are issue 24's sources (learner.bin
#      is committed for CRL (CPC) seeds 0-2 and ViSA seed 2; a copied run without one is
#      evaluated, not fine-tunable: `train --seed S` of the same command makes it).
#   4. The objectives not yet run on Screw at 500k, seeds 0-2 (CRL (CPC) and ViSA `boosted` are
#      results/gamma-sweep/screw-500k's γ = 0.99 runs, this simulator): `ours`, `conditional`,
#      `factorcl` and CRL (NCE): OUT/safe-objectives/screw-500k.
#
#   scripts/claims_at_scale.sh [OUT]        # default OUT = results
#
# On the project's 2-core AMD EPYC VM a Turn run takes about 1.5 h at 1.2M (45 min at 600k;
# C-learning about 2.5 h at 1.2M; CRL (CPC) ran about 13k env steps a minute a lane with both
# lanes busy on 2026-12-24, 1.2M in 87 min) and a Screw run 26 to 40 min at 500k (26-31 min
# beside one paced HIL claw, 2026-12-25): about 29
# hours for the whole queue. Each step ends with a table.md (scripts/summarise_evals.py) and curves.png per
# folder. Stopped runs continue from their last checkpoint (every 100k steps) when it is run
# again in the same checkout (checkpoint.bin is ignored by git: a fresh checkout starts them
# over); never run two copies at once. BIN picks the binary (default the release build: copy
# it elsewhere first if you will rebuild meanwhile); AUG_STEPS, BASE_STEPS, SCREW_STEPS, SEEDS
# and C_LEARNING_SEEDS change the budgets and seeds.
set -euo pipefail
out=${1:-results}
bin=${BIN:-target/release/visa-train}
here=$(dirname "$0")
seeds=${SEEDS:-0 1 2}
turn="--task dclaw-turn-uniform"
screw="--task dclaw-screw-random"
base_steps=${BASE_STEPS:-1200000}
# table DIR [summarise_evals.py arguments...]: DIR/table.md (every NAME-sS under DIR unless
# groups are named; `--against crl-cpc` adds each row's difference from CRL (CPC) with its
# standard error) and DIR/curves.png (DIR's runs, and those CURVES_ALSO names).
table() {
  local dir=$1
  shift
  {
    echo "# $(basename "$(dirname "$dir")") $(basename "$dir"): success on the two held-out sets of 200 episodes"
    echo
    "$here/summarise_evals.py" "${@:-$dir}"
  } > "$dir/table.md"
  # shellcheck disable=SC2086 # CURVES_ALSO is a list of run globs
  "$bin" curves --out "$dir/curves.png" "$dir"/*-s? ${CURVES_ALSO:-}
}

base=$out/robot-tasks/turn-1200k
# The robot-tasks figure: C-learning and GCBC beside ViSA and CRL (CPC) of the same budget and
# simulator.
robot_runs="results/main-job/new-plant/boosted-s? results/sim-to-real/fitted/sources/crl-cpc-s2"
BIN=$bin "$here/safe_objectives.sh" "$base" "$base_steps" 0 \
  "c-learning=$turn --algo c-learning" "gcbc=$turn --algo gcbc"
CURVES_ALSO=$robot_runs table "$base"

aug=$out/augmentation/turn-600k
variants=()
for a in strong weak middle random-time random-goal only-augment; do
  variants+=("$a=$turn --algo visa --aug $a")
done
KEEP_CHECKPOINTS=1 BIN=$bin "$here/safe_objectives.sh" "$aug" "${AUG_STEPS:-600000}" "$seeds" "${variants[@]}"
# The paper draws CRL's best as the line every distribution is read against.
KEEP_CHECKPOINTS=1 BIN=$bin "$here/safe_objectives.sh" "$aug" "${AUG_STEPS:-600000}" "$seeds" "crl-cpc=$turn --algo crl-cpc"
table "$aug" "$aug" --against crl-cpc

# C-learning's seed 0 came out far ahead of every other learner (results/robot-tasks/summary.md):
# its other seeds, so that the finding stands on three.
BIN=$bin "$here/safe_objectives.sh" "$base" "$base_steps" "${C_LEARNING_SEEDS:-1 2}" "c-learning=$turn --algo c-learning"
CURVES_ALSO=$robot_runs table "$base"

objectives=$out/safe-objectives/turn-1200k-contact-sets
mkdir -p "$objectives"
# reuse DIR RUN: RUN, a finished and evaluated run of DIR's command and seed on this simulator,
# stands for DIR rather than being trained again (its logs stay behind).
reuse() {
  [[ -e $1 || ! -f $2/eval-200-seed777.json ]] || { cp -r "$2" "$1" && rm -f "$1"/*.log; }
}
for s in $seeds; do
  reuse "$objectives/boosted-s$s" "results/main-job/new-plant/boosted-s$s"
  reuse "$objectives/crl-cpc-s$s" "results/sim-to-real/fitted/sources/crl-cpc-s$s"
  # Otherwise a finished `strong` (`crl-cpc`) run of step 2 is `boosted`'s (`crl-cpc`'s)
  # command, seed and simulator for 600k steps (no schedule depends on the budget), so it is
  # continued, not redone. Not bit for bit a 1.2M run of that seed: the 600k run's last
  # iteration is cut to its budget, so the two part there (a run of the same recipe and seed,
  # not a copy).
  for pair in strong:boosted crl-cpc:crl-cpc; do
    from=$aug/${pair%%:*}-s$s to=$objectives/${pair#*:}-s$s
    if [[ ! -e $to && -f $from/checkpoint.bin ]]; then
      mkdir -p "$to.tmp"
      cp -r "$from/." "$to.tmp/"
      rm -f "$to.tmp"/eval-* "$to.tmp/policy.visa" "$to.tmp/curve.png"
      mv "$to.tmp" "$to"
    fi
  done
done
# The two learners issue 24 starts from first, so that its sources exist before the rest.
KEEP_CHECKPOINTS=1 BIN=$bin "$here/safe_objectives.sh" "$objectives" "$base_steps" "$seeds" \
  "boosted=$turn --algo visa" "crl-cpc=$turn --algo crl-cpc"
table "$objectives" "$objectives" --against crl-cpc
KEEP_CHECKPOINTS=1 BIN=$bin "$here/safe_objectives.sh" "$objectives" "$base_steps" "$seeds" \
  "ours=$turn --algo visa --safe ours" "crl-nce=$turn --algo crl-nce" \
  "conditional=$turn --algo visa --safe conditional" "factorcl=$turn --algo visa --safe factorcl"
table "$objectives" "$objectives" --against crl-cpc

screw_dir=$out/safe-objectives/screw-500k
BIN=$bin "$here/safe_objectives.sh" "$screw_dir" "${SCREW_STEPS:-500000}" "$seeds" \
  "ours=$screw --algo visa --safe ours" "crl-nce=$screw --algo crl-nce" \
  "conditional=$screw --algo visa --safe conditional" "factorcl=$screw --algo visa --safe factorcl"
gamma=results/gamma-sweep/screw-500k
list() { local p=$1 s r=(); for s in $seeds; do r+=("$p-s$s"); done; local IFS=,; echo "${r[*]}"; }
table "$screw_dir" "CRL (CPC)=$(list "$gamma/crl-cpc-g0.99")" "ViSA boosted=$(list "$gamma/visa-g0.99")" \
  "ViSA ours=$(list "$screw_dir/ours")" "CRL (NCE)=$(list "$screw_dir/crl-nce")" \
  "ViSA conditional=$(list "$screw_dir/conditional")" "ViSA factorcl=$(list "$screw_dir/factorcl")" \
  --against "CRL (CPC)"
echo "$(date -u +%H:%M:%S) done: $base, $aug, $objectives, $screw_dir (table.md each)"
