#!/bin/bash
# point_maze rerl ablations, small, CPU: alpha, N, Z (3 values x 2 seeds each, one sweep each).
cd /work/scratch/q3
R="/work/main/.venv/bin/python -m rerl_jax sweep --env point_maze --method rerl --seeds 2 --num-envs 64 --total-env-steps 640000 --iterations-per-chunk 5"
$R --grid 'alpha=[0.1,1,5]' --sweep-dir /work/scratch/q3/alpha_point_maze > alpha.log 2>&1; echo "alpha rc=$?" >> done.txt
$R --grid 'num_regions=[1,5,9]' --sweep-dir /work/scratch/q3/N_point_maze > N.log 2>&1; echo "N rc=$?" >> done.txt
$R --grid 'top_z=[10,50,100]' --sweep-dir /work/scratch/q3/Z_point_maze > Z.log 2>&1; echo "Z rc=$?" >> done.txt
