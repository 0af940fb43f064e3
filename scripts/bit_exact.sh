#!/usr/bin/env bash
# Short runs of every learner and reading that `train` keeps, for checking that a refactor
# keeps runs bit for bit: compare two outputs with `scripts/bit_exact.sh compare A B`
# (every metrics.csv column but the wall-time ones, wall_s and updates_per_s).
#
#   BIN=path/to/visa-train scripts/bit_exact.sh run OUT
#   scripts/bit_exact.sh compare OUT_A OUT_B
set -euo pipefail
if [[ $1 == compare ]]; then
  status=0
  for f in "$2"/*/metrics.csv; do
    name=$(basename "$(dirname "$f")")
    other="$3/$name/metrics.csv"
    # Columns 3 (wall_s) and 16 (updates_per_s) are timings.
    if cmp -s <(cut -d, -f1,2,4-15 "$f") <(cut -d, -f1,2,4-15 "$other"); then
      echo "same      $name ($(($(wc -l < "$f") - 1)) rows)"
    else
      echo "DIFFERENT $name"; status=1
    fi
  done
  exit $status
fi
out=$2 bin=${BIN:-target/release/visa-train}
mkdir -p "$out"
small="--env-steps 12000 --warmup 4000 --eval-every 4000 --eval-episodes 4 --envs 8 --hidden 64,64 --batch 32"
runs=(
  "visa-boosted|--algo visa --safe boosted"
  "visa-ours|--algo visa --safe ours"
  "visa-literal|--algo visa --safe literal"
  "visa-factorcl|--algo visa --safe factorcl"
  "visa-conditional|--algo visa --safe conditional"
  "visa-only-augment|--algo visa --aug only-augment"
  "visa-random-time|--algo visa --aug random-time --angle-octaves 2 --no-symmetry"
  "crl-cpc|--algo crl-cpc"
  "crl-nce|--algo crl-nce --critic-hidden 64,64,64"
  "c-learning|--algo c-learning"
  "gcbc|--algo gcbc"
  "visa-f32|--algo visa --precision f32 --random-dynamics"
  "screw|--task dclaw-screw-random --algo visa"
)
for r in "${runs[@]}"; do
  name=${r%%|*} flags=${r#*|}
  rm -rf "${out:?}/$name"
  # shellcheck disable=SC2086
  "$bin" train $small $flags --seed 3 --out "$out/$name" > "$out/$name.log" 2>&1 || { echo "failed: $name"; cat "$out/$name.log"; exit 1; }
  rm -f "$out/$name/checkpoint.bin" "$out/$name/policy.visa" "$out/$name.log"
  echo "ran $name"
done
