#!/bin/bash
# point_maze rerl_ppo vs sr, 3 seeds each (one vmapped program per method), CPU, B=256, 2.05 M steps.
cd /work/scratch/pm
for m in rerl_ppo sr; do
  /usr/bin/time -v /work/main/.venv/bin/python -m rerl_jax sweep --env point_maze --method $m --seeds 3 \
    --num-envs 256 --total-env-steps 2048000 --iterations-per-chunk 4 --sweep-dir /work/scratch/pm/$m > $m.log 2>&1
  echo "$m rc=$?" >> done.txt
done
