"""Which eval goals a shaped reward leaves unreachable for a discounting agent (issue 14, CPU).

Under `rerl.reward dense` (the ants' `rerl_ppo`) a step pays −‖φ(s) − g‖ (1 within δ). In a
maze the way round to g passes states farther from g than the wall that stands between the
start and g, so, discounted, walking round can be worth less than walking to that wall and
standing there — Trott et al. (2019)'s local optimum, which Eq. 2's anti-goal is for. This
script asks, for every eval goal of a 2-D maze env, which of two walkers from the env's start
earns more discounted reward:

  round     walks the shortest path to g at `speed` per step — the polyline through the
            centres of the cells of the env's geodesic table (`envs/geodesic.py`) that descend
            its path length to g's cell, pulled taut (a waypoint is skipped while the straight
            segment past it stays feasible) — and then stays at g;
  straight  each step takes the feasible move that most lowers ‖p − g‖ (blocked by a wall it
            slides along it or stops), as a policy that climbs the shaped reward would.

A goal where `straight` earns at least as much as `round` and does not reach g is one whose
optimum (of the two) is not to reach it: an agent that learns its values exactly still fails
it. Returns are infinite-horizon (PPO bootstraps the time limit): K steps simulated with
γ^K < 1e-6, then the last state's reward for ever. The walkers move on the env's feasible
goal set (`env.is_feasible`), one of 32 headings or none a step, so this is geometry, not the
ant's physics; `speed` defaults to 0.12 m a step, what ant_maze's trained `rerl_ppo` walked in
session 41 (the geodesic length over the first step within δ, median of 60 episodes).

    python experiments/bench/shaping_optimum.py --env ant_maze --gammas 0.98,0.995
    python experiments/bench/shaping_optimum.py --env point_maze --speed 0.05

Rewards: `dense`, `eq2` (ḡ = φ(s_0), the anti-goal of an env on its own task), `sparse`, each
with the Euclidean d or the maze's geodesic one (`--distance`). Bad input: one line on
stderr, exit code 2.
"""

import argparse
import functools
import math
import os
import sys
from typing import Any, NamedTuple

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path[:0] = [ROOT]

HEADINGS = 32
REWARDS = ("dense", "eq2", "sparse")
DISTANCES = ("euclidean", "geodesic")


class InputError(ValueError):
    """Bad command-line input: printed as one line, exit code 2."""


def walk(start, goal, objective, is_feasible, speed: float, threshold: float, steps: int):
    """(steps + 1, 2) positions of a walker from `start` that each step takes the feasible move
    of length `speed` (one of HEADINGS headings) that most lowers objective(p, goal), or stays
    when none lowers it or once within `threshold` of goal."""
    import jax
    import jax.numpy as jnp

    angles = jnp.arange(HEADINGS) * (2 * jnp.pi / HEADINGS)
    moves = speed * jnp.stack([jnp.cos(angles), jnp.sin(angles)], axis=-1)

    def step(p, _):
        candidates = p + moves
        score = jnp.where(jax.vmap(is_feasible)(candidates), objective(candidates, goal), jnp.inf)
        best = jnp.argmin(score)
        arrived = jnp.linalg.norm(p - goal) <= threshold
        better = (score[best] < objective(p, goal)) & ~arrived
        p = jnp.where(better, candidates[best], p)
        return p, p

    _, path = jax.lax.scan(step, start, None, length=steps)
    return jnp.concatenate([start[None], path])


def shortest_polyline(table, start, goal):
    """(W, 2) waypoints from `start` to `goal` (2,) each: the centres of the cells of a shortest
    8-neighbour path in `table` (a `GeodesicTable`) between their cells, then goal itself. Each
    step goes to the free neighbour n that minimises edge length + D[n, goal's cell]: on a
    shortest-path metric that is a shortest path."""
    import numpy as np

    nx, ny = table.shape
    paths = np.asarray(table.table)
    here, target = (int(table.cell_index(np.asarray(p, np.float32))) for p in (start, goal))
    centre = lambda k: table.lo + table.cell * (np.array(divmod(k, ny)) + 0.5)  # noqa: E731
    waypoints = [np.asarray(start, np.float64)]
    for _ in range(nx * ny):
        if here == target:
            break
        i, j = divmod(here, ny)
        options = []
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)):
            a, b = i + di, j + dj
            if not (0 <= a < nx and 0 <= b < ny and table.free[a, b]):
                continue
            if di and dj and not (table.free[a, j] and table.free[i, b]):
                continue  # no corner cutting, as the table was built
            options.append((table.cell * math.hypot(di, dj) + paths[a * ny + b, target],
                            a * ny + b))
        if not options:
            break
        here = min(options)[1]
        waypoints.append(centre(here))
    waypoints.append(np.asarray(goal, np.float64))
    return np.stack(waypoints)


MAX_WAYPOINTS = 256  # a grid path's cells (the U's longest is ≈ 60), padded to one shape


@functools.cache
def _segments_feasible(is_feasible, samples: int = 64):
    """jit: (J, 2) ends and (2,) a start -> (J,) bool, every one of `samples` points of each
    segment feasible. Cached per env method, so every call has one compiled shape."""
    import jax
    import jax.numpy as jnp

    fractions = jnp.linspace(0.0, 1.0, samples)

    def check(start, ends):
        points = start + fractions[None, :, None] * (ends[:, None] - start)
        return jax.vmap(jax.vmap(is_feasible))(points).all(axis=1)

    return jax.jit(check)


def pull_taut(waypoints, is_feasible):
    """(W', 2) ⊆ waypoints (W, 2): from each kept waypoint, the farthest later one that a
    straight segment reaches through feasible points only (`is_feasible` of one (2,) point;
    the next waypoint if none farther), so a grid path's zigzag becomes straight lines that
    touch the walls' margins."""
    import numpy as np

    waypoints = np.asarray(waypoints, np.float32)
    if len(waypoints) > MAX_WAYPOINTS:
        raise ValueError(f"a path of {len(waypoints)} waypoints; at most {MAX_WAYPOINTS}")
    check = _segments_feasible(is_feasible)
    kept, i, last = [0], 0, len(waypoints) - 1
    while i < last:
        ends = np.concatenate([waypoints[i + 1:], np.repeat(waypoints[-1:], MAX_WAYPOINTS
                                                            - (last - i), axis=0)])
        clear = np.asarray(check(waypoints[i], ends))[:last - i]
        i = i + 1 + int(np.flatnonzero(clear).max() if clear.any() else 0)
        kept.append(i)
    return waypoints[kept]


def along(waypoints, speed: float, steps: int):
    """(steps + 1, 2) points at arc length speed·t (t = 0..steps) along the polyline, then its
    end for ever."""
    import numpy as np

    segments = np.linalg.norm(np.diff(waypoints, axis=0), axis=-1)
    arc = np.concatenate([[0.0], np.cumsum(segments)])
    s = np.minimum(speed * np.arange(steps + 1), arc[-1])
    return np.stack([np.interp(s, arc, waypoints[:, d]) for d in range(2)], axis=-1)


def discounted_return(rewards, gamma: float):
    """Σ_t γ^t r_t over rewards (K,) of steps 0..K−1, plus γ^K r_{K−1}/(1 − γ): the last
    reward held for ever (the walkers have stopped by then)."""
    import jax.numpy as jnp

    k = rewards.shape[0]
    discounts = gamma ** jnp.arange(k, dtype=jnp.float32)
    return jnp.sum(discounts * rewards) + gamma ** k * rewards[-1] / (1.0 - gamma)


def reward_function(name: str, distance):
    """(achieved, goal, anti_goal, threshold) -> () of the repo's own rewards (rerl_jax.goals)."""
    from rerl_jax import goals

    if name == "dense":
        return functools.partial(goals.dense_reward, distance=distance)
    if name == "eq2":
        return functools.partial(goals.intrinsic_reward, distance=distance)
    return goals.sparse_reward


class Comparison(NamedTuple):
    """Per goal: goals (E, 2); the round and the straight walker's returns (E,); whether the
    straight walker reaches g (E,) bool; the round path's length (E,)."""

    goals: Any
    round: Any
    straight: Any
    reached: Any
    path_length: Any


class Routes(NamedTuple):
    """What the walkers need of an env, whatever the reward and γ: the start φ(s_0) (2,), the
    goals (E, 2) and the round walker's polyline to each (a list of (W_e, 2))."""

    start: Any
    goals: Any
    polylines: list


def round_routes(env, goals=None) -> Routes:
    """The start and the shortest path, pulled taut, to each of `goals` (default: the env's
    eval goals); the straight line where the env has no walls."""
    import jax
    import numpy as np

    # jitted: MJX's init takes a minute op by op on the CPU
    start = np.asarray(env.achieved_goal(jax.jit(env.reset)(jax.random.PRNGKey(0))))
    goals = np.asarray(env.eval_goals() if goals is None else goals, np.float32)
    table = env.geodesic_table()
    if table is None:
        polylines = [np.stack([start, g]) for g in goals]
    else:
        polylines = [pull_taut(shortest_polyline(table, start, g), env.is_feasible)
                     for g in goals]
    return Routes(start, goals, polylines)


def compare(env, gamma: float, speed: float, reward: str, distance: str,
            goals=None, routes: Routes | None = None) -> Comparison:
    """The two walkers from the env's start φ(s_0) on `goals` (default: its eval goals), along
    `routes` (default: `round_routes(env, goals)`; pass them to share one across calls)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from rerl_jax import goals as goal_kernels

    routes = round_routes(env, goals) if routes is None else routes
    start = jnp.asarray(routes.start)
    table = env.geodesic_table()
    if table is None:  # no walls: the path is the straight line
        geodesic, longest = goal_kernels.euclidean, float(np.max(np.linalg.norm(
            routes.goals - routes.start, axis=-1)))
    else:
        paths = np.asarray(table.table)
        geodesic, longest = table.distance, float(paths[paths < table.unreachable].max())
    reward_fn = reward_function(reward, geodesic if distance == "geodesic" else
                                goal_kernels.euclidean)
    threshold = env.goal_threshold
    # Long enough for γ^K < 1e-6 and for the round walker to cross the maze twice over.
    steps = max(math.ceil(math.log(1e-6) / math.log(gamma)), math.ceil(2 * longest / speed))

    def both_returns(goal, round_path):
        path = walk(start, goal, goal_kernels.euclidean, env.is_feasible, speed, threshold,
                    steps)
        values = []
        for p in (round_path, path):
            rewards = jax.vmap(reward_fn, in_axes=(0, None, None, None))(
                p[1:], goal, start, threshold)
            values.append(discounted_return(rewards, gamma))
        return values[0], values[1], jnp.linalg.norm(path[-1] - goal) <= threshold

    eval_goals, polylines = routes.goals, routes.polylines
    round_paths = jnp.asarray(np.stack([along(w, speed, steps) for w in polylines]), jnp.float32)
    round_, straight, reached = jax.jit(jax.vmap(both_returns))(jnp.asarray(eval_goals),
                                                                round_paths)
    lengths = np.array([np.linalg.norm(np.diff(w, axis=0), axis=-1).sum() for w in polylines])
    return Comparison(eval_goals, np.asarray(round_), np.asarray(straight), np.asarray(reached),
                      lengths)


def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="ant_maze")
    parser.add_argument("--gammas", default="0.97,0.98,0.99,0.995",
                        help="comma-separated discounts in (0, 1)")
    parser.add_argument("--speed", type=float, default=0.12, help="metres a step, > 0")
    parser.add_argument("--rewards", default="dense,eq2", help=f"of {', '.join(REWARDS)}")
    parser.add_argument("--distance", default="euclidean,geodesic",
                        help=f"the reward's d, of {', '.join(DISTANCES)}")
    args = parser.parse_args(argv)
    try:
        args.gammas = [float(g) for g in args.gammas.split(",")]
    except ValueError:
        raise InputError(f"--gammas must be comma-separated numbers, got {args.gammas!r}") from None
    if not all(0.0 < g < 1.0 for g in args.gammas):
        raise InputError(f"--gammas must each be in (0, 1), got {args.gammas}")
    if not (math.isfinite(args.speed) and args.speed > 0):
        raise InputError(f"--speed must be a positive number, got {args.speed}")
    for flag, allowed in (("rewards", REWARDS), ("distance", DISTANCES)):
        values = getattr(args, flag).split(",")
        bad = [v for v in values if v not in allowed]
        if bad:
            raise InputError(f"--{flag}: {', '.join(bad)} not allowed; allowed: "
                             f"{', '.join(allowed)}")
        setattr(args, flag, values)
    return args


def main(argv: list[str] | None = None) -> int:
    try:
        args = parse_args(argv)
        import numpy as np

        import envs

        if args.env not in envs.names():
            raise InputError(f"--env {args.env!r} is not an env; allowed: "
                             f"{', '.join(envs.names())}")
        env = envs.make(args.env)
        if env.goal_size != 2:
            raise InputError(f"--env {args.env} has a {env.goal_size}-D goal; this script "
                             "walks 2-D goal spaces")
    except InputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    horizon = env.episode_length
    routes = round_routes(env)  # the same for every reward and γ
    print(f"{args.env}: {len(env.eval_goals())} eval goals, walkers at {args.speed} a step "
          f"from φ(s_0); 'lost' = the straight walker stops short of g and earns ≥ the round "
          f"one; 'beyond T' = the round path is longer than {args.speed} × T = {horizon} steps")
    print("| reward | d | γ | goals lost | lost share | round: mean return | "
          "straight: mean return | beyond T |")
    print("|---|---|---|---|---|---|---|---|")
    for reward in args.rewards:
        for distance in args.distance if reward != "sparse" else ["euclidean"]:
            for gamma in args.gammas:
                c = compare(env, gamma, args.speed, reward, distance, routes=routes)
                lost = (c.straight >= c.round) & ~c.reached
                beyond = int(np.sum(c.path_length > args.speed * horizon))
                print(f"| {reward} | {distance} | {gamma} | {int(lost.sum())} | "
                      f"{lost.mean():.3f} | {c.round.mean():.1f} | {c.straight.mean():.1f} | "
                      f"{beyond} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
