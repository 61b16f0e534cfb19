"""Time HGG's on-device assignment (issue 15: K = 1024 tasks, P = 2048 trajectories, < 50 ms on one
H100) on the cost structures a run meets, against scipy's optimum, and optionally against the
auction of another tree (e.g. `.ref/`, the code before a change) in the same process.

    python experiments/bench/assignment.py                      # K 1024, P 2048
    python experiments/bench/assignment.py --tasks 256 --pool 512 --ref .ref --ref-max-rounds 2000

Cases (all K × P, float32):
  constant   every cost equal: HGG's first iteration, before any trajectory is in the pool
  valid1     1% of the pool valid, the rest at one cost above the dearest (an early pool)
  valid50    half of the pool valid (the pool after the first iteration at P = 2·B)
  clusters   trajectories in groups of 64 identical ones (many similar episodes)
  hgg        every task competes for the trajectories nearest far targets (kernels.py's case)
  random     uniform costs (the easy case; few rounds)
The table gives rounds, milliseconds (median of --repeats after one compile), milliseconds per
round and the relative gap of the total to scipy's `linear_sum_assignment`.
"""

import argparse
import importlib.util
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import linear_sum_assignment

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from rerl_jax.assignment import auction_assignment  # noqa: E402


def cases(tasks: int, pool: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    out = {"constant": np.ones((tasks, pool), np.float32)}
    for name, share in [("valid1", 0.01), ("valid50", 0.5)]:
        cost = rng.uniform(0, 10, (tasks, pool)).astype(np.float32)
        valid = rng.uniform(size=pool) < share
        valid[0] = True
        cost[:, ~valid] = cost[:, valid].max() + 1.0
        out[name] = cost
    group = min(64, pool)
    points = np.repeat(rng.uniform(0, 10, (pool // group, 2)), group, axis=0)
    targets = rng.uniform(0, 10, (tasks, 2))
    out["clusters"] = np.linalg.norm(targets[:, None] - points[None], axis=-1).astype(np.float32)
    starts, ends = rng.random((tasks, 2)), rng.random((pool, 2))
    out["hgg"] = np.float32(np.linalg.norm(starts[:, None] - ends[None], axis=-1)
                            + 3 * np.linalg.norm(ends - 0.9, axis=-1)[None])
    out["random"] = rng.uniform(0, 10, (tasks, pool)).astype(np.float32)
    return out


def load_auction(tree: pathlib.Path):
    """`auction_assignment` of another checkout's rerl_jax/assignment.py."""
    spec = importlib.util.spec_from_file_location("ref_assignment",
                                                  tree / "rerl_jax" / "assignment.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.auction_assignment


def timed(solve, cost, repeats):
    result = solve(cost)
    result.rounds.block_until_ready()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        result = solve(cost)
        result.rounds.block_until_ready()
        times.append((time.perf_counter() - start) * 1e3)
    return result, float(np.median(times))


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", type=int, default=1024, help="K")
    p.add_argument("--pool", type=int, default=2048, help="P")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--rel-eps", default="1e-6,1e-3", help="hgg.rel_eps values, comma-separated")
    p.add_argument("--ref", type=pathlib.Path, help="another tree whose auction runs beside")
    p.add_argument("--ref-max-rounds", type=int, default=100_000,
                   help="round cap of the other tree's auction (its rounds may be slow)")
    p.add_argument("--cases", default="", help="comma-separated subset of the cases")
    a = p.parse_args()
    if a.tasks > a.pool:
        p.error(f"--tasks must be <= --pool, got {a.tasks} > {a.pool}")
    solvers = []
    for rel in (float(x) for x in a.rel_eps.split(",")):
        solvers.append((f"this tree, rel_eps {rel:g}",
                        jax.jit(lambda c, rel=rel: auction_assignment(c, rel_eps_min=rel))))
    if a.ref:
        ref = load_auction(a.ref.resolve())
        solvers.append((f"{a.ref}, rel_eps 1e-06, cap {a.ref_max_rounds}",
                        jax.jit(lambda c: ref(c, max_rounds=a.ref_max_rounds))))
    chosen = cases(a.tasks, a.pool)
    if a.cases:
        chosen = {k: v for k, v in chosen.items() if k in a.cases.split(",")}
    print(f"Device: {jax.devices()[0].device_kind}; K = {a.tasks}, P = {a.pool}; median of "
          f"{a.repeats} after one compile.\n")
    print("| case | solver | rounds | ms | ms/round | gap to scipy | converged |")
    print("|---|---|---|---|---|---|---|")
    for name, cost in chosen.items():
        rows, cols = linear_sum_assignment(cost)
        optimum = float(cost[rows, cols].sum())
        start = time.perf_counter()
        linear_sum_assignment(cost)
        scipy_ms = (time.perf_counter() - start) * 1e3
        print(f"| {name} | scipy (host) | — | {scipy_ms:.1f} | — | 0 | — |", flush=True)
        device_cost = jnp.asarray(cost)
        for label, solve in solvers:
            result, ms = timed(solve, device_cost, a.repeats)
            rounds = int(result.rounds)
            total = float(cost[np.arange(a.tasks), np.asarray(result.columns)].sum())
            gap = (total - optimum) / max(abs(optimum), 1e-9)
            print(f"| {name} | {label} | {rounds} | {ms:.1f} | {ms / max(rounds, 1):.3f} | "
                  f"{gap:+.1e} | {bool(result.converged)} |", flush=True)


if __name__ == "__main__":
    main()
