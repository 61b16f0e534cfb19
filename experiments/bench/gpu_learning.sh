#!/usr/bin/env bash
# Learning-speed comparisons of issue 12 in one GPU call: several learning_speed.py processes
# share the GPU (learning runs may; their wall-clock is then the shared GPU's, said in the
# table). Usage: gpu_learning.sh "ENV METHOD VARIANTS MINUTES" ["ENV METHOD VARIANTS MINUTES" ...]
# (VARIANTS: names of learning_speed.py's VARIANTS, comma-separated; one process each).
# Logs and result folders go to $OUT (or ./learning-logs). Start the call with the pip line of
# docs/PERFORMANCE.md.
set -u
out=${OUT:-learning-logs}; mkdir -p "$out"
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$out/gpu.txt"
pids=()
for job in "$@"; do
  read -r env method variants minutes <<<"$job"
  for variant in ${variants//,/ }; do
    name="$env-$method-$variant"
    python3 experiments/bench/learning_speed.py --env "$env" --method "$method" \
      --minutes "$minutes" --variants "$variant" --out "$out/$name" >"$out/$name.log" 2>&1 &
    pids+=($!)
  done
done
for pid in "${pids[@]}"; do wait "$pid"; done
for log in "$out"/*.log; do echo "== $log"; grep -v -i "warp\|warn" "$log" | tail -6; done
