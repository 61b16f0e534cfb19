cd /work/main
for c in 400 2000; do
  .venv/bin/python -m rerl_jax train --env point_maze --method rerl --num-envs 256 --region-capacity $c --total-env-steps 1024000 --iterations-per-chunk 4 --run-dir /work/scratch/cap/c$c --no-plots --checkpoint-every 100 > /work/scratch/cap/c$c.log 2>&1
done
