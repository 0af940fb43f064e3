#!/usr/bin/env bash
# Issue 24, items 1, 3 and 6 for a set of pre-trained policies, one protocol for every one, so
# that learners (ViSA against CRL (CPC)) compare over seeds on the same claws and goals:
#
#   - the weak and stiff HIL claws: 100 episodes logged with exploration 0.3 (goal seed 0), then
#     `finetune --plant-from-logs --updates 0 --task-start` (the plant fitted to 80 of them,
#     200k simulated steps in it, the fingers starting where the task draws them, finetune's
#     default before 2026-12-25), and the source and its adaptation on 50 paired evaluation
#     episodes (goal seed 1000) on that claw and on the nominal one (scripts/finetune_levers.sh,
#     lever `fitted`);
#   - the mis-assembled claw (joint offsets, 100 ms latency): the same collection, then
#     `finetune --plant-from-logs --offsets-from-logs`, and the source on 50 paired episodes with
#     ROBEL's map and with the calibration corrected from the logs (scripts/calib_from_logs.sh);
#   - the source in simulation centred on the weak and stiff claws' true plants
#     (results/sysid-truth/CLAW-truth.toml; the ideal drive), on the project's two held-out sets
#     of 200 episodes, so that its success on each claw can be read against what the claw's
#     physics allows in simulation as well as against the nominal simulator (item 1's ratio).
#
#   scripts/sources_on_claws.sh OUT NAME=RUN_DIR ...     e.g. visa-s0=results/.../boosted-s0
#   env: CLAWS ("weak stiff misassembled"), SIM_STEPS (200000, the simulated stage in each
#        fitted plant), RESET_POSE (1: on the weak and stiff claws also the lever `fitted-reset`,
#        the same stage with the fingers starting at the reset pose, as every logged episode
#        did, finetune's default now; about 25 minutes more a unit), B (the release
#        binaries; default: built into target/release), and
#        finetune_levers.sh's / calib_from_logs.sh's own settings (EPISODES, EVAL, GOALS, SEED).
#
# Writes OUT/CLAW-NAME/ for each claw and source (resumable: finished steps are kept) and, at
# the end, OUT/table.md (scripts/summarise_sources.py). A paced claw needs a core of its own:
# on the project's 2-core VM run it beside one trainer at most. About 40 minutes a source and
# claw there.
set -euo pipefail
cd "$(dirname "$0")/.."
out=$1
shift
[[ $# -gt 0 ]] || { echo "usage: $0 OUT NAME=RUN_DIR ..." >&2; exit 2; }
CLAWS=${CLAWS:-weak stiff misassembled}
export SIM_STEPS=${SIM_STEPS:-200000}
# shellcheck source=scripts/claws.sh
source scripts/claws.sh
claws_binaries
export B
mkdir -p "$out"
for src in "$@"; do
  name=${src%%=*} run=${src#*=}
  [[ $name != "$src" && -d $run ]] || { echo "$src: expected NAME=RUN_DIR with a run directory" >&2; exit 2; }
  for claw in $CLAWS; do
    unit=$out/$claw-$name
    echo "$(date -u +%H:%M:%S) $name on the $claw claw"
    case $claw in
      weak | stiff)
        levers=("fitted=--plant-from-logs --updates 0 --sim-steps $SIM_STEPS --task-start")
        [[ ${RESET_POSE:-0} == 1 ]] && levers+=("fitted-reset=--plant-from-logs --updates 0 --sim-steps $SIM_STEPS --reset-pose")
        CLAW=$claw EVAL_CLAWS="$claw nominal" PARALLEL=1 scripts/finetune_levers.sh "$unit" "$run" "${levers[@]}" > /dev/null
        for es in 12345 777; do
          f=$unit/sim-truth-seed$es.json
          [[ -f $f ]] && continue
          "$B/visa-train" eval "$run/policy.visa" --plant "results/sysid-truth/$claw-truth.toml" \
            --episodes 200 --seed "$es" --json > "$f.tmp"
          mv "$f.tmp" "$f"
        done
        ;;
      misassembled) CLAW=$claw scripts/calib_from_logs.sh "$unit" "$run" > /dev/null ;;
      *) echo "no protocol for the $claw claw (weak, stiff, misassembled)" >&2; exit 2 ;;
    esac
  done
done
{
  echo "# Pre-trained policies on the HIL claws and after the logs' fits: $(date -u +%Y-%m-%d)"
  echo
  scripts/summarise_sources.py "$out" "$@"
} > "$out/table.md"
cat "$out/table.md"
