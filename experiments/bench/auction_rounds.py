"""Rounds of HGG's auction on `kernels.py`'s HGG cost (K tasks, P trajectories, T steps), by
ε-scaling factor and final ε, against scipy's optimum.

The cost matrix comes from fixed PRNG keys, so the rounds are the same on any device (up to
float differences); a GPU's time is then about rounds × its time per round (kernels.py gives the
exact mode's time). Times printed here include compile.

    python experiments/bench/auction_rounds.py --scaling 5,10 --rel-eps 1e-6,1e-3,1e-2
"""

import argparse
import functools
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))


def hgg_inputs(tasks: int, pool: int, steps: int, goal: int = 2):
    """(starts (K, G), targets (K, G), achieved (P, T+1, G), values (P, T+1)) of kernels.py's
    HGG-like problem, from fixed keys: every task competes for the trajectories near far
    targets."""
    import jax
    import jax.numpy as jnp

    k_pool, k_start = jax.random.split(jax.random.PRNGKey(3))
    achieved = jnp.cumsum(0.05 * jax.random.normal(k_pool, (pool, steps + 1, goal)), axis=1)
    values = -jnp.linalg.norm(achieved - achieved[:, :1], axis=-1) * 0.1
    starts = 0.1 * jax.random.normal(k_start, (tasks, goal))
    k_goal = jax.random.split(jax.random.PRNGKey(1), 4)[2]
    targets = 2.0 + 0.5 * jax.random.normal(k_goal, (tasks, goal))
    return starts, targets, achieved, values


def hgg_cost(starts, targets, achieved, values):
    """HGG's matching cost (K, P) of `hgg_inputs` (c = 3, every step and trajectory valid)."""
    import jax.numpy as jnp

    from rerl_jax.methods import hgg

    return hgg.match_costs(starts, targets, achieved[:, 0], achieved,
                           jnp.ones(achieved.shape[:2], bool), jnp.ones(achieved.shape[0], bool),
                           values, 3.0)[0]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", type=int, default=1024)
    parser.add_argument("--pool", type=int, default=2048)
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--scaling", default="5", help="ε-scaling factors θ, comma-separated")
    parser.add_argument("--rel-eps", default="1e-6,1e-3,1e-2", help="final ε / cost range")
    args = parser.parse_args(argv)

    import jax
    import numpy as np
    from scipy.optimize import linear_sum_assignment

    from rerl_jax.assignment import auction_assignment

    cost = np.asarray(hgg_cost(*hgg_inputs(args.tasks, args.pool, args.steps)))
    rows, cols = linear_sum_assignment(cost)
    optimum = float(cost[rows, cols].sum())
    print(f"device {jax.devices()[0].device_kind}; K = {args.tasks}, P = {args.pool}, "
          f"T = {args.steps}; scipy's optimum {optimum:.4f}")
    print("| θ | rel_eps | rounds | total | gap to optimum | converged | s (with compile) |")
    print("|---|---|---|---|---|---|---|")
    for scaling in (float(x) for x in args.scaling.split(",")):
        for rel in (float(x) for x in args.rel_eps.split(",")):
            solve = jax.jit(functools.partial(auction_assignment, rel_eps_min=rel,
                                              scaling=scaling))
            start = time.perf_counter()
            result = jax.block_until_ready(solve(cost))
            seconds = time.perf_counter() - start
            total = float(result.total_cost)
            print(f"| {scaling:g} | {rel:g} | {int(result.rounds)} | {total:.4f} | "
                  f"{total / optimum - 1:.2e} | {bool(result.converged)} | {seconds:.1f} |",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
