cd /work/main
for v in "default|" "period20|--ppo.unrolls-per-update 2" "period20_mb16|--ppo.unrolls-per-update 2 --ppo.num-minibatches 16"; do
  name=${v%%|*}; flags=${v#*|}
  /usr/bin/time -f "%e s" .venv/bin/python -m rerl_jax train --env point_nd --method rerl_ppo --num-envs 256 --total-env-steps 1024000 --iterations-per-chunk 8 --run-dir /work/scratch/ppo_cpu/$name $flags --no-plots > /work/scratch/ppo_cpu/$name.log 2>&1
done
