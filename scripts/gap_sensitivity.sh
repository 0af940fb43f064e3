#!/usr/bin/env bash
# How much each sim-to-real gap costs a policy (issue 24, item 1): every exported model is
# evaluated on the project's two held-out sets of 200 episodes (seeds 12345 and 777) in the
# exact simulator, with each gap alone (`eval --gaps NAME`), and with all of them. The
# episodes' starts and goals are the same in every condition, so the costs are paired.
#
#   scripts/gap_sensitivity.sh OUT.csv MODEL.visa [MODEL.visa ...]
#
# Writes one row per model, condition and episode set:
#   model,condition,set,episodes,success,final_error
# and prints the table of scripts/summarise_gaps.py. BIN picks the binary (default: the
# release build); each evaluation runs on one thread.
set -euo pipefail
out=$1
shift
bin=${BIN:-target/release/visa-train}
conditions=(none servo-gain servo-damping valve-damping valve-friction latency encoder-noise calibration-offset jitter all)
echo "model,condition,set,episodes,success,final_error" > "$out.tmp"
for model in "$@"; do
  for c in "${conditions[@]}"; do
    for set in 12345 777; do
      json=$(RAYON_NUM_THREADS=1 "$bin" eval "$model" --episodes 200 --seed "$set" --gaps "$c" --json)
      python3 -c 'import json,sys; v=json.loads(sys.argv[1]); print(",".join(sys.argv[2:5] + [str(v[k]) for k in ("episodes", "success", "final_error")]))' \
        "$json" "$model" "$c" "$set" >> "$out.tmp"
    done
  done
  echo "$(date -u +%H:%M:%S) $model done" >&2
done
mv "$out.tmp" "$out"
python3 "$(dirname "$0")/summarise_gaps.py" "$out"
