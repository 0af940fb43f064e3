#!/usr/bin/env bash
# Interleaved, same-machine comparison of `visa-train bench-update` against the JAX peer
# (../shared/bench/visa_update_jax.py; needs `pip install jax optax`). The machine's speed
# drifts by tens of per cent over minutes, so each round runs the peer and ours back to back
# and the ratio is taken per round.
#
#   scripts/bench_update_vs_jax.sh [ROUNDS] [ALGO] [BATCH]
set -euo pipefail
rounds=${1:-5}
algo=${2:-visa}
batch=${3:-256}
jax_algo=$algo
[ "$algo" = crl-cpc ] && jax_algo=crl
cd "$(dirname "$0")/.."
cargo build --release -q -p visa-train
bin=target/release/visa-train
ups() { sed -E 's/.*"updates_per_s":([0-9.]+).*/\1/'; }
printf "round  jax_f32  ours_f32  ours_bf16  f32/jax  bf16/jax\n"
for r in $(seq 1 "$rounds"); do
  jax=$(python3 ../shared/bench/visa_update_jax.py --algo "$jax_algo" --batch "$batch" --steps 400 | tail -1 | grep -oE '[0-9.]+ updates/s' | grep -oE '^[0-9.]+')
  f32=$("$bin" bench-update --algo "$algo" --batch "$batch" --hidden 256,256 --precision f32 --seconds 4 --json | tail -1 | ups)
  bf16=$("$bin" bench-update --algo "$algo" --batch "$batch" --hidden 256,256 --precision bf16 --seconds 4 --json | tail -1 | ups)
  awk -v r="$r" -v j="$jax" -v f="$f32" -v b="$bf16" \
    'BEGIN { printf "%5d  %7.1f  %8.1f  %9.1f  %7.2f  %8.2f\n", r, j, f, b, f / j, b / j }'
done
