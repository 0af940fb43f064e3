#!/usr/bin/env bash
# Issue 27, item 5 in one command: CRL (CPC), CRL (NCE) and ViSA (its default objective) on the
# four Fetch tasks, seeds paired, each policy evaluated on the two held-out sets of 200
# episodes (seeds 12345 and 777) in our plant and, for the plain tasks, on the same episodes
# in MuJoCo (scripts/fetch_policy_mujoco.py); then a table and curves per task.
#
#   scripts/fetch_results.sh OUT STEPS "SEEDS" [TASK ...]
#   e.g. scripts/fetch_results.sh results/robot-tasks 1000000 "0 1 2" fetch-pick-place
#
# Each task's runs go in OUT/TASK-BUDGET (e.g. results/robot-tasks/fetch-pick-place-1m; the
# budget as 1m, 1500k or the step count), with its table.md, table-hard.md and curves.png.
# TRAIN=0 trains nothing: it evaluates and tables the runs that have finished (those with
# their two eval-200 sets), so a table can be made while the rest are still training.
#
# A Hard variant is not trained on its own: its rule only judges episodes (nothing ends early,
# the learners are reward-free), so training on it is training on its plain task, bit for bit
# (visa-train/tests/cli.rs, `training_on_a_hard_fetch_variant_is_training_on_its_plain_task`).
# Each plain task's runs are evaluated under the Hard rule too (hard-200-seedS.json beside
# eval-200-seedS.json; in MuJoCo, mujoco-hard-200-seedS.json: its block paths judged by
# `visa-train eval --paths`) and tabled in table-hard.md; naming a Hard task trains its plain one.
#
# Resumable (finished runs are skipped, interrupted ones continue from their last checkpoint;
# see scripts/safe_objectives.sh, which trains them in LANES one-thread lanes, default 2).
# LEARNERS picks a subset, e.g. LEARNERS="crl-cpc visa";
# PYTHON the interpreter with MuJoCo 3.3 and gymnasium-robotics 1.4.2 (default python3; the
# MuJoCo check is skipped, with a message, where it has neither). BIN picks the binary.
set -euo pipefail
out=$1 steps=$2 seeds=$3
shift 3
tasks=()
for t in "${@:-fetch-push fetch-pick-place}"; do
  for u in $t; do
    u=${u%-hard}
    [[ " ${tasks[*]} " == *" $u "* ]] || tasks+=("$u")
  done
done
bin=${BIN:-target/release/visa-train}
py=${PYTHON:-python3}
learners=${LEARNERS:-crl-cpc crl-nce visa}
here=$(dirname "$0")
mujoco=1
if ! "$py" -c "import mujoco, gymnasium_robotics" 2> /dev/null; then
  echo "no MuJoCo/gymnasium-robotics in $py: the MuJoCo check is skipped" >&2
  mujoco=0
fi
if ((steps % 1000000 == 0)); then
  budget=$((steps / 1000000))m
elif ((steps % 1000 == 0)); then
  budget=$((steps / 1000))k
else
  budget=$steps
fi
for task in "${tasks[@]}"; do
  task_out=$out/$task-$budget
  # Pick & Place: success on the table's goals and on those in the air, apart.
  split=()
  [[ $task == fetch-pick-place ]] && split=(--air)
  variants=()
  for l in $learners; do variants+=("$l=--task $task --algo $l"); done
  if [[ ${TRAIN:-1} != 0 ]]; then
    BIN=$bin "$here/safe_objectives.sh" "$task_out" "$steps" "$seeds" "${variants[@]}"
  fi
  finished=()
  for dir in "$task_out"/*-s*; do
    [[ -f $dir/eval-200-seed777.json ]] && finished+=("$dir")
  done
  if ((${#finished[@]} == 0)); then
    echo "$task_out: no finished runs yet" >&2
    continue
  fi
  for dir in "${finished[@]}"; do
    for s in 12345 777; do
      [[ -f $dir/hard-200-seed$s.json ]] && continue
      "$bin" eval "$dir" --task "$task-hard" --episodes 200 --seed $s --json \
        --episodes-csv "$dir/hard-200-seed$s.csv" > "$dir/hard-200-seed$s.json.tmp"
      mv "$dir/hard-200-seed$s.json.tmp" "$dir/hard-200-seed$s.json"
    done
  done
  if [[ $mujoco == 1 ]]; then
    for dir in "${finished[@]}"; do
      for s in 12345 777; do
        [[ -f $dir/mujoco-hard-200-seed$s.json ]] && continue
        # MuJoCo's block paths (a megabyte a set, not kept) judged by the Hard rule in Rust.
        paths=$(mktemp)
        "$py" "$here/fetch_policy_mujoco.py" "$dir" --starts "$dir/eval-200-seed$s.csv" --seed-base "$s" \
          --bin "$bin" --json "$dir/mujoco-200-seed$s.json" --csv "$dir/mujoco-200-seed$s.csv" --paths "$paths"
        "$bin" eval --paths "$paths" --task "$task-hard" --json \
          --episodes-csv "$dir/mujoco-hard-200-seed$s.csv" > "$dir/mujoco-hard-200-seed$s.json.tmp"
        mv "$dir/mujoco-hard-200-seed$s.json.tmp" "$dir/mujoco-hard-200-seed$s.json"
        rm -f "$paths"
      done
    done
  fi
  {
    echo "# $task, $steps env steps, seeds $seeds"
    echo
    echo "In our plant (the two held-out sets of 200 episodes):"
    echo
    "$here/summarise_evals.py" "$task_out" "${split[@]}"
    if [[ $mujoco == 1 ]]; then
      echo
      echo "In MuJoCo, on the same starts and goals:"
      echo
      "$here/summarise_evals.py" "$task_out" "${split[@]}" --prefix mujoco
    fi
  } > "$task_out/table.md"
  {
    echo "# $task-hard: the runs of $task judged by the Hard rule, $steps env steps, seeds $seeds"
    echo
    "$here/summarise_evals.py" "$task_out" "${split[@]}" --prefix hard
    if [[ $mujoco == 1 ]]; then
      echo
      echo "In MuJoCo, on the same starts and goals (its block paths judged by fetch-sim's Hard rule):"
      echo
      "$here/summarise_evals.py" "$task_out" "${split[@]}" --prefix mujoco-hard
    fi
  } > "$task_out/table-hard.md"
  "$bin" curves --out "$task_out/curves.png" "${finished[@]}"
  echo "$(date -u +%H:%M:%S) $task: $task_out/table.md"
done
