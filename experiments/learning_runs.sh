#!/usr/bin/env bash
# The learning runs of docs/RESULTS.md: each method of $METHODS (default: rerl her) on each env
# of $ENVS, one seed each, all started at once on one GPU (they share it: wall-clock per run is
# slower than alone). Each run writes its run directory under $OUT/<env>-<method>-s<seed>/.
#   SEED=0 LIMIT=540 METHODS="rerl_ppo sr" bash experiments/learning_runs.sh
set -u
out=${OUT:-runs}; seed=${SEED:-0}; limit=${LIMIT:-540}
methods=${METHODS:-rerl her}; envs=${ENVS:-point_maze point_nd2 point_nd3 ant_maze}
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
run() {  # run NAME ENV METHOD [flags...]
  local name=$1 env=$2 method=$3; shift 3
  timeout "$limit" python3 -m rerl_jax train --env "$env" --method "$method" --seed "$seed" \
    --run-dir "$out/$name-$method-s$seed" "$@" > "$out/$name-$method-s$seed.log" 2>&1 &
}
mkdir -p "$out"
for method in $methods; do
  for name in $envs; do
    case $name in
      point_nd*) run "$name" point_nd "$method" --env-kwargs "n_dims=${name#point_nd}" ;;
      *) run "$name" "$name" "$method" ;;
    esac
  done
done
wait
for f in "$out"/*.log; do echo "== $f"; grep -v -i warp "$f" | tail -4; done
