#!/usr/bin/env bash
# Learning-speed comparisons in one GPU call: several learning_speed.py processes share the GPU
# (learning runs may; their wall-clock is then the shared GPU's, said in the table).
# Usage: gpu_learning.sh "ENV METHOD VARIANTS MINUTES [EVAL_S]" ["ENV METHOD VARIANTS MINUTES" ...]
# STATE=DIR: each process saves its runs in DIR/<process> and goes on from there when it is
# run again (learning_speed.py --state; MINUTES is then the total), so a run can span two
# device calls on the warm machine (DIR under runs/, which the device keeps between calls).
# (VARIANTS: names of learning_speed.py's VARIANTS, comma-separated; one process each, or with
# "+" between them, variants that one process runs one after the other, e.g. ref+n4+n6 for
# short point_nd runs; EVAL_S: its --eval-every-s, default learning_speed.py's 30).
# SEEDS=K: seeds per learning_speed.py process (its --seeds, one vmapped sweep; default 3).
# SAVE_LEARNER=1: each process also writes its variants' final learners into its result folder
# (learning_speed.py --save-learner; ≈ 2 MB a PPO variant on the ants), for fall_anatomy.py.
# Session 35 found two runs of the same 3 seeds of free_ant rerl_ppo 0.33 apart, so a
# comparison of two variants may want more; K seeds share the process's part of the GPU.
# Start the call with the pip line of docs/PERFORMANCE.md.
#
# Lessons of session 21's first GPU call, which ran 19 processes at once:
# - All of them compile at once on the machine's 16 CPU cores: `her` took 259 s to compile and
#   `rerl` did not finish compiling in 9 minutes. MAX_JOBS (default 8) caps the processes.
# - An outer `timeout` killed the script before its summary. Each process now has its own limit
#   (LIMIT_S, default MINUTES·60 + 300 s for compiling, the barrier and the last eval), and
#   the summary and the archive are written whatever the processes did.
# - The device returns only 8 files. The result folders and the logs go into one archive,
#   $OUT/results.tgz; the summary (every eval line) is on stdout.
# Session 22: the processes meet at a barrier once compiled (learning_speed.py --barrier) and
# start training together, so that all of them share the GPU over the same span. (free_ant
# `rerl` took 514 s to compile on an H100 with or without it: XLA's fusion autotuner, now off,
# rerl_jax/xla_flags.py.)
set -u
if [ -n "${SEEDS:-}" ] && ! [[ $SEEDS =~ ^[1-9][0-9]*$ ]]; then
  echo "gpu_learning.sh: SEEDS must be a positive integer, got '$SEEDS'" >&2
  exit 2
fi
out=${OUT:-learning-logs}; mkdir -p "$out"
max_jobs=${MAX_JOBS:-8}
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$out/gpu.txt"
runs=()  # "ENV METHOD VARIANT MINUTES EVAL_S", one per process
for job in "$@"; do
  read -r env method variants minutes eval_s <<<"$job"
  if [ "$method" = brax_ppo ]; then  # brax's own PPO (brax_ppo_reference.py): a process a seed
    [ "$variants" = ref ] || { echo "gpu_learning.sh: brax_ppo runs only as 'ref', got $variants" >&2; exit 2; }
    for seed in 0 1 2; do runs+=("$env brax_ppo s$seed $minutes ${eval_s:-2048000}"); done
    continue
  fi
  for variant in ${variants//,/ }; do runs+=("$env $method $variant $minutes ${eval_s:-30}"); done
done
if [ "${#runs[@]}" -gt "$max_jobs" ]; then
  echo "gpu_learning.sh: ${#runs[@]} processes asked for, MAX_JOBS is $max_jobs;" \
       "more than that compile for minutes on the shared CPU cores (split the call or raise MAX_JOBS)" >&2
  exit 2
fi
barrier="$out/.barrier"; rm -rf "$barrier"
names=() pids=()
for run in "${runs[@]}"; do
  read -r env method variant minutes eval_s <<<"$run"
  name="$env-$method-${variant//+/-}"
  # A process of k variants trains k · MINUTES and compiles k times.
  k=$(awk -F+ '{print NF}' <<<"$variant")
  limit=${LIMIT_S:-$(python3 -c "print(int($k * (60 * $minutes + 60) + 240))")}
  # A device call ends at 600 s: a process past MAX_LIMIT_S (default 570) would take the
  # summary and the archive with it.
  limit=$(( limit > ${MAX_LIMIT_S:-570} ? ${MAX_LIMIT_S:-570} : limit ))
  if [ "$method" = brax_ppo ]; then  # EVAL_S is its --eval-every-steps
    timeout "$limit" python3 experiments/bench/brax_ppo_reference.py --env "$env" \
      --minutes "$minutes" --seeds 1 --first-seed "${variant#s}" --eval-every-steps "$eval_s" \
      --out "$out/$name" --barrier "$barrier" --barrier-size "${#runs[@]}" \
      --barrier-timeout 240 >"$out/$name.log" 2>&1 &
  else
    timeout "$limit" python3 experiments/bench/learning_speed.py --env "$env" --method "$method" \
      --minutes "$minutes" --variants "${variant//+/,}" --eval-every-s "$eval_s" --out "$out/$name" \
      ${SEEDS:+--seeds "$SEEDS"} ${SAVE_LEARNER:+--save-learner} \
      --barrier "$barrier" --barrier-size "${#runs[@]}" --barrier-timeout 240 \
      ${STATE:+--state "$STATE/$name"} >"$out/$name.log" 2>&1 &
  fi
  names+=("$name") pids+=($!)
done
for pid in "${pids[@]}"; do wait "$pid"; done
# brax's seeds, one process each, joined into one result per env (ENV-brax_ppo-ref).
for env in $(printf '%s\n' "${names[@]}" | sed -n 's/-brax_ppo-s[0-9]*$//p' | sort -u); do
  seeds=()
  for name in "${names[@]}"; do [[ $name == "$env-brax_ppo-s"* ]] && seeds+=("$out/$name"); done
  python3 experiments/bench/brax_ppo_reference.py --merge "${seeds[@]}" \
    --out "$out/$env-brax_ppo-ref" >"$out/$env-brax_ppo-ref.log" 2>&1
  names+=("$env-brax_ppo-ref")
done
for name in "${names[@]}"; do
  echo "== $name"; grep -v -i "warp\|warn\|slow\|^\*\*\*\|memory = \|^$" "$out/$name.log" | cut -c1-230
done
keep=()
for name in "${names[@]}"; do
  [ -d "$out/$name" ] && keep+=("$name"); [ -f "$out/$name.log" ] && keep+=("$name.log")
done
if [ "${#keep[@]}" -gt 0 ]; then
  (cd "$out" && tar czf results.tgz "${keep[@]}" && rm -rf "${keep[@]}" .barrier)
fi
