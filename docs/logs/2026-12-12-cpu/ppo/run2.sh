cd /work/main
for v in "nd2_sr|point_nd|sr|n_dims=2" "nd3_rerl_ppo|point_nd|rerl_ppo|n_dims=3" "nd3_sr|point_nd|sr|n_dims=3" "nd2_rerl_ppo_json|point_nd|rerl_ppo|n_dims=2"; do
  IFS='|' read name env method kw <<< "$v"
  .venv/bin/python -m rerl_jax train --env $env --method $method --env-kwargs $kw --num-envs 256 --total-env-steps 1024000 --iterations-per-chunk 8 --run-dir /work/scratch/ppo_cpu/$name --no-plots > /work/scratch/ppo_cpu/$name.log 2>&1
done
