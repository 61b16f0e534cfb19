#!/bin/bash
# CPU queue after the point_maze PPO pair: point_nd PPO pairs (3 seeds), then point_maze L and alpha ablations (2 seeds).
cd /work/scratch/q2
while [ "$(wc -l < /work/scratch/pm/done.txt 2>/dev/null || echo 0)" -lt 2 ]; do sleep 10; done
R="/work/main/.venv/bin/python -m rerl_jax sweep"
for n in 2 3; do for m in rerl_ppo sr; do
  $R --env point_nd --method $m --env-kwargs n_dims=$n --seeds 3 --num-envs 256 --total-env-steps 1024000 \
     --iterations-per-chunk 8 --sweep-dir /work/scratch/q2/nd${n}_$m > nd${n}_$m.log 2>&1
  echo "nd${n}_$m rc=$?" >> done.txt
done; done
$R --env point_maze --method rerl --seeds 2 --grid 'lipschitz=[1,5,20]' --num-envs 64 --total-env-steps 640000 \
   --iterations-per-chunk 5 --sweep-dir /work/scratch/q2/L_point_maze > L.log 2>&1; echo "L rc=$?" >> done.txt
