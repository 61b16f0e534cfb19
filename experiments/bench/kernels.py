"""Speed and memory of the kernels: batched goal generation, insert, sample, relabel, and HGG's
matching cost and assignment.

Default sizes are the paper's (D.3) at training scale: B = 4096 envs, N = 5 regions of C = 2000
trajectories (N·C = 10⁴) of T = 500 ant steps (obs 29, action 8, G = 2), Z = 50, batch 256.
Target: goal generation for the whole batch under 20 ms on one H100.

    python experiments/bench/kernels.py            # GPU, full size
    python experiments/bench/kernels.py --small    # CPU check, seconds

Prints one markdown table. "time" is the median wall time of `--repeats` calls after compile;
"XLA temp" is the compiled program's scratch memory (`memory_analysis`, also on CPU); "device
peak" is the process's peak device memory so far (`memory_stats`, n/a on CPU), which includes the
memory itself and the inputs.
"""

import argparse
import functools
import itertools
import time

import jax
import jax.numpy as jnp
import numpy as np
from auction_rounds import hgg_cost, hgg_inputs  # this folder (the script's path)

from rerl_jax import goals, memory
from rerl_jax.assignment import auction_assignment
from rerl_jax.types import Trajectory


def parse():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--envs", type=int, default=4096, help="B")
    p.add_argument("--regions", type=int, default=5, help="N")
    p.add_argument("--capacity", type=int, default=2000, help="C per region")
    p.add_argument("--steps", type=int, default=500, help="T")
    p.add_argument("--obs", type=int, default=29)
    p.add_argument("--action", type=int, default=8)
    p.add_argument("--goal", type=int, default=2, help="G")
    p.add_argument("--top-z", type=int, default=50, help="Z")
    p.add_argument("--batch", type=int, default=256, help="sample batch size")
    p.add_argument("--chunks", default="128,64,256,512",
                   help="env chunk sizes of the by_region strategy (the first is also swept)")
    p.add_argument("--gather-chunks", default="32,64", help="chunk sizes of the gather strategy")
    p.add_argument("--tasks", type=int, default=1024, help="HGG: K tasks matched at once")
    p.add_argument("--pool", type=int, default=2048, help="HGG: P pool trajectories")
    p.add_argument("--rounds-per-check", default="1,8",
                   help="HGG: auction rounds per loop iteration, timed at each rel_eps")
    p.add_argument("--rel-eps", default="1e-6,1e-3,1e-2",
                   help="HGG: the auction's rel_eps values to time (1e-6 = exact)")
    p.add_argument("--hgg-only", action="store_true",
                   help="time only HGG's matching and assignment (skip the memory and goals)")
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--no-naive", action="store_true", help="skip compiling the naive vmap")
    p.add_argument("--small", action="store_true",
                   help="CPU-sized: B=64, C=64, T=50, Z=10, 3 repeats")
    args = p.parse_args()
    if args.small:
        args.envs, args.capacity, args.steps, args.top_z, args.repeats = 64, 64, 50, 10, 3
        args.tasks, args.pool = 64, 128
        args.chunks, args.gather_chunks = "16,64", "16"
    return args


def device_peak_mb():
    stats = jax.devices()[0].memory_stats()
    if not stats or "peak_bytes_in_use" not in stats:
        return "n/a"
    return f"{stats['peak_bytes_in_use'] / 2**20:.0f}"


def timed(fn, args, repeats, donate=False):
    """(median ms, XLA temp MB) of jit(fn)(*args); with donate, arg 0 is fed back each call."""
    compiled = jax.jit(fn, donate_argnums=(0,) if donate else ()).lower(*args).compile()
    analysis = compiled.memory_analysis()
    temp = "n/a" if analysis is None else f"{analysis.temp_size_in_bytes / 2**20:.0f}"
    out = jax.block_until_ready(compiled(*args))
    times = []
    for _ in range(repeats):
        if donate:
            args = (out, *args[1:])
        start = time.perf_counter()
        out = jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - start)
    return float(np.median(times)) * 1e3, temp, out


def random_memory(key, a):
    n, c, t = a.regions, a.capacity, a.steps
    mem = memory.RegionMemory.create(n, c, t, a.obs, a.action, a.goal)
    k = jax.random.split(key, 6)
    return mem.replace(
        obs=jax.random.normal(k[0], mem.obs.shape), actions=jax.random.normal(k[1],
                                                                              mem.actions.shape),
        achieved=jnp.cumsum(0.1 * jax.random.normal(k[2], mem.achieved.shape), axis=2),
        goal=jax.random.normal(k[3], mem.goal.shape),
        anti_goal=jax.random.normal(k[4], mem.anti_goal.shape),
        values=jax.random.normal(k[5], mem.values.shape),
        valid=jnp.ones_like(mem.valid), count=jnp.full_like(mem.count, c))


def random_trajectories(key, a):
    b, t = a.envs, a.steps
    k = jax.random.split(key, 5)
    return Trajectory(
        obs=jax.random.normal(k[0], (b, t + 1, a.obs)),
        actions=jax.random.normal(k[1], (b, t, a.action)),
        achieved=jnp.cumsum(0.1 * jax.random.normal(k[2], (b, t + 1, a.goal)), axis=1),
        goal=jax.random.normal(k[3], (b, a.goal)), anti_goal=jnp.zeros((b, a.goal)),
        target=jax.random.normal(k[4], (b, a.goal)), start=jnp.zeros((b, a.goal)),
        bootstrap_value=jnp.zeros(b))


def time_hgg(a, row):
    """HGG's matching cost and the auction at every rel_eps × rounds-per-check (issue 15).

    K tasks against a pool of P trajectories; target < 50 ms at K = 1024, P = 2048 on one H100.
    """
    # The costs are HGG-like (heavy competition for the trajectories near
    # the targets), so the auction's rounds are those a run meets, not a random matrix's.
    hgg_problem = hgg_inputs(a.tasks, a.pool, a.steps, a.goal)  # (starts, targets, pool, V)
    ms, temp, cost = timed(hgg_cost, hgg_problem, a.repeats)
    row("hgg match_costs", f"K={a.tasks} P={a.pool} T={a.steps}", ms, temp)
    from scipy.optimize import linear_sum_assignment  # noqa: PLC0415 (host reference only)
    host_cost = np.asarray(cost)
    start = time.perf_counter()
    rows_, cols_ = linear_sum_assignment(host_cost)
    scipy_ms = (time.perf_counter() - start) * 1e3
    row("scipy linear_sum_assignment (host, reference)",
        f"K={a.tasks} P={a.pool}: total {host_cost[rows_, cols_].sum():.4f}", scipy_ms, "n/a")
    checks = [int(x) for x in a.rounds_per_check.split(",")]
    rel_eps = [float(x) for x in a.rel_eps.split(",")]
    for rel, per_check in itertools.product(rel_eps, checks):
        solve = functools.partial(auction_assignment, rel_eps_min=rel, rounds_per_check=per_check)
        ms, temp, result = timed(solve, (cost,), a.repeats)
        row(f"hgg assignment, rel_eps {rel:g}" + (" (exact)" if rel == 1e-6 else "")
            + f", {per_check} rounds per check",
            f"K={a.tasks} P={a.pool}: {int(result.rounds)} rounds, total "
            f"{float(result.total_cost):.4f}, converged {bool(result.converged)}", ms, temp)


def main():
    a = parse()
    print(f"# devices: {jax.devices()}", flush=True)
    rows = []

    def row(name, what, ms, temp):
        rows.append((name, what, f"{ms:.2f}" if ms is not None else "—", temp, device_peak_mb()))
        print(f"  {name} [{what}]: {ms} ms, temp {temp} MB", flush=True)

    if a.hgg_only:
        time_hgg(a, row)
        print_table(rows)
        return
    hp = dict(alpha=1.0, beta=1.0, lipschitz=5.0, num_regions=float(a.regions), top_z=a.top_z)
    key = jax.random.PRNGKey(0)
    mem = random_memory(key, a)
    k_ids, k_task, k_goal, k_traj = jax.random.split(jax.random.PRNGKey(1), 4)
    region_ids = jax.random.randint(k_ids, (a.envs,), 0, a.regions)
    tasks = jax.random.normal(k_task, (a.envs, 3 * a.goal))
    targets = jax.random.normal(k_goal, (a.envs, a.goal))
    region_goals = jax.random.normal(k_goal, (a.regions, a.goal))
    scale = goals.value_scale(0.99)
    goal_args = (mem.achieved, mem.valid, scale * mem.trajectory_values, mem.keys)
    sizes = f"B={a.envs} N={a.regions} C={a.capacity} T={a.steps} G={a.goal} Z={a.top_z}"
    goal_inputs = (*goal_args, region_ids, tasks, targets, region_goals, jnp.ones(a.regions, bool))
    variants = [("by_region", int(x)) for x in a.chunks.split(",")]
    variants += [("gather", int(x)) for x in a.gather_chunks.split(",") if x]
    for strategy, chunk in variants:
        def batched(*args, chunk=chunk, strategy=strategy):
            return goals.generate_goals_batched(*args, **hp, chunk_size=chunk, strategy=strategy)
        ms, temp, _ = timed(batched, goal_inputs, a.repeats)
        row(f"goals, per env, {strategy} (chunk {chunk})", sizes, ms, temp)

    if a.goal == 2:  # rerl.goal_distance = geodesic: ant_maze's path-length table (576 cells)
        import envs  # noqa: PLC0415 (only this row needs MuJoCo)

        table = envs.make("ant_maze").geodesic_table()

        def geodesic(*args, chunk=variants[0][1]):
            return goals.generate_goals_batched(*args, **hp, chunk_size=chunk,
                                                target_distance=table.distance)
        ms, temp, _ = timed(geodesic, goal_inputs, a.repeats)
        row(f"goals, per env, by_region (chunk {variants[0][1]}), geodesic distance", sizes,
            ms, temp)

    def swept(alphas, ids, *args):  # a sweep vmaps over HParams and seeds (own region ids)
        return jax.vmap(lambda alpha, ids: goals.generate_goals_batched(
            *args[:4], ids, *args[5:], **dict(hp, alpha=alpha), chunk_size=variants[0][1]))(
            alphas, ids)
    other_ids = jax.random.randint(jax.random.PRNGKey(3), (a.envs,), 0, a.regions)
    ms, temp, _ = timed(swept, (jnp.array([0.5, 2.0]), jnp.stack([region_ids, other_ids]),
                                *goal_inputs), a.repeats)
    row(f"goals, by_region (chunk {variants[0][1]}), vmap over 2 configs", sizes, ms, temp)

    def per_region(*args):  # goal_mode=per_region: one proposal per region
        return goals.generate_goals_batched(*args, **hp, chunk_size=a.regions)
    ms, temp, _ = timed(per_region, (*goal_args, jnp.arange(a.regions), tasks[:a.regions],
                                     targets[:a.regions], region_goals,
                                     jnp.ones(a.regions, bool)), a.repeats)
    row("goals, per region (B=N)", sizes, ms, temp)

    if not a.no_naive:  # what the batched entry point avoids: compile only, never run
        def naive(ach, valid, values, keys, ids, task, goal, rg, rgv):
            def one(n, x, g):
                others = rgv & (jnp.arange(a.regions) != n)
                step_valid = jnp.broadcast_to(valid[n][:, None], ach.shape[1:3])
                return goals.generate_goal(ach[n], step_valid, values[n], valid[n], keys[n],
                                           x, g, rg, others, **hp)
            return jax.vmap(one)(ids, task, goal)
        try:
            analysis = jax.jit(naive).lower(
                *goal_args, region_ids, tasks, targets, region_goals,
                jnp.ones(a.regions, bool)).compile().memory_analysis()
            temp = "n/a" if analysis is None else f"{analysis.temp_size_in_bytes / 2**20:.0f}"
        except Exception as err:  # noqa: BLE001 - report, don't die
            temp = f"compile failed: {type(err).__name__}"
        row("goals, naive vmap (not run)", sizes, None, temp)

    traj = random_trajectories(k_traj, a)
    insert = functools.partial(memory.insert, gamma=0.99, threshold=0.5)
    ms, temp, mem = timed(insert, (mem, traj, region_ids), a.repeats, donate=True)
    row("insert (+ Eq. 12 cell max, all regions)", f"B={a.envs} T={a.steps}", ms, temp)

    def draw(m, k):
        return memory.sample(m, k, a.batch, jnp.ones(a.regions), 0.8, threshold=0.5)
    ms, temp, _ = timed(draw, (mem, jax.random.PRNGKey(2)), a.repeats)
    row(f"sample (batch {a.batch}, HER 0.8)", f"obs={a.obs} A={a.action}", ms, temp)

    # As the trainer samples: 100 minibatches in one scan off one replay index (per minibatch;
    # no per-call dispatch, which the single call above includes).
    def draws(m, k):
        index = memory.replay_index(m)
        def one(total, key):
            tx = memory.sample(m, key, a.batch, jnp.ones(a.regions), 0.8, threshold=0.5,
                               index=index)
            return total + tx.reward.sum() + tx.obs.sum(), None
        return jax.lax.scan(one, 0.0, jax.random.split(k, 100))[0]
    ms, temp, _ = timed(draws, (mem, jax.random.PRNGKey(3)), a.repeats)
    row(f"sample in a scan (batch {a.batch}, per minibatch of 100)", f"obs={a.obs} A={a.action}",
        ms / 100, temp)

    relabel_all = functools.partial(memory.relabel_regions, gamma=0.99, threshold=0.5)
    ms, temp, mem = timed(relabel_all, (mem, region_goals, region_goals,
                                        jnp.ones(a.regions, bool)), a.repeats, donate=True)
    row("relabel_regions (all N)", f"N·C={a.regions * a.capacity}", ms, temp)

    ms, temp, _ = timed(lambda m: memory.region_anti_goals(m, region_goals), (mem,), a.repeats)
    row("region_anti_goals", f"N·C·T={a.regions * a.capacity * a.steps}", ms, temp)

    time_hgg(a, row)

    paper = memory.RegionMemory.size_bytes(5, 2000, 500, 29, 8, 2)
    here = mem.nbytes
    print(f"\nRegion memory: this run {here / 2**20:.0f} MiB; the paper's buffer (10⁴ ant "
          f"trajectories of 500 steps, obs 29, action 8, G 2) {paper / 2**20:.0f} MiB.")
    print_table(rows)


def print_table(rows):
    print(f"\nDevice: {jax.devices()[0].device_kind}.\n")
    print("| kernel | sizes | time (ms) | XLA temp (MiB) | device peak so far (MiB) |")
    print("|---|---|---|---|---|")
    for r in rows:
        print("| " + " | ".join(r) + " |")


if __name__ == "__main__":
    main()
