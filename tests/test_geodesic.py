"""The maze path-length table (envs/geodesic.py), Eq. 11 with `rerl.goal_distance = geodesic`
and Eq. 2 with `rerl.reward_distance = geodesic`, against plain Python references (a heapq
Dijkstra over a loop-built grid)."""

import functools
import heapq
import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import geodesic
from rerl_jax import goals, methods
from rerl_jax import memory as mem
from rerl_jax.config import ConfigError, HParams, RERLConfig, TrainConfig
from rerl_jax.methods import rerl
from rerl_jax.methods.base import GoalState, ProposerContext, Tasks
from rerl_jax.train import make_train
from tests.test_goals import (
    ARG_ORDER,
    assert_batched_equals_vmapped,
    batched_inputs,
    random_region,
    ref_goal,
)

# --------------------------------------------------------------------------------------------
# Reference: cells, edges and Dijkstra by loops


def ref_table(lo, hi, cell, centres, halves):
    """(K, K) path lengths, free (nx, ny), by loops and heapq (clearance 0)."""
    nx, ny = (math.ceil((hi[d] - lo[d]) / cell - 1e-9) for d in range(2))

    def centre(i, j):
        return lo[0] + cell * (i + 0.5), lo[1] + cell * (j + 0.5)

    def is_free(i, j):
        x, y = centre(i, j)
        return not any(abs(x - c[0]) < h[0] and abs(y - c[1]) < h[1]
                       for c, h in zip(centres, halves, strict=True))

    free = [[is_free(i, j) for j in range(ny)] for i in range(nx)]
    inside = lambda i, j: 0 <= i < nx and 0 <= j < ny  # noqa: E731

    def neighbours(i, j):
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                a, b = i + di, j + dj
                if (di or dj) and inside(a, b) and free[a][b]:
                    if di and dj and not (free[i + di][j] and free[i][j + dj]):
                        continue
                    yield a, b, cell * math.hypot(di, dj)

    def dijkstra(source):
        dist = {source: 0.0}
        heap = [(0.0, source)]
        while heap:
            d, (i, j) = heapq.heappop(heap)
            if d > dist[(i, j)]:
                continue
            for a, b, w in neighbours(i, j):
                if d + w < dist.get((a, b), math.inf):
                    dist[(a, b)] = d + w
                    heapq.heappush(heap, (d + w, (a, b)))
        return dist

    free_list = [(i, j) for i in range(nx) for j in range(ny) if free[i][j]]

    def nearest(i, j):
        if free[i][j]:
            return i, j
        x, y = centre(i, j)
        return min(free_list, key=lambda c: (math.dist((x, y), centre(*c)), c))

    rows = {c: dijkstra(c) for c in free_list}
    table = np.full((nx * ny, nx * ny), np.inf)
    for i in range(nx):
        for j in range(ny):
            a = nearest(i, j)
            for k in range(nx):
                for m in range(ny):
                    table[i * ny + j, k * ny + m] = rows[a].get(nearest(k, m), math.inf)
    return table, np.array(free)


def random_walls(rng, num_walls=4, size=6.0):
    centres = rng.uniform(0.0, size, (num_walls, 2))
    halves = rng.uniform(0.3, 1.5, (num_walls, 2))
    return centres, halves


@pytest.mark.parametrize("seed", range(4))
def test_table_matches_loop_dijkstra_on_random_walls(seed):
    rng = np.random.default_rng(seed)
    centres, halves = random_walls(rng)
    lo, hi, cell = np.zeros(2), np.array([6.0, 5.0]), 0.5
    table = geodesic.build(lo, hi, cell, centres, halves)
    want, free = ref_table(lo, hi, cell, centres, halves)
    np.testing.assert_array_equal(table.free, free)
    reachable = np.isfinite(want)
    np.testing.assert_allclose(table.table[reachable], want[reachable], rtol=1e-6)
    assert np.all(table.table[~reachable] == np.float32(table.unreachable))
    assert table.unreachable > want[reachable].max()
    assert (~free).any() and (want[reachable] > 0).any()  # walls and paths were exercised


def test_distance_is_the_table_but_never_below_the_straight_line():
    rng = np.random.default_rng(5)
    centres, halves = random_walls(rng)
    table = geodesic.build(np.zeros(2), np.array([6.0, 6.0]), 0.5, centres, halves)
    a = np.float32(rng.uniform(-0.5, 6.5, (500, 2)))  # some outside the grid: clipped in
    b = np.float32(rng.uniform(-0.5, 6.5, (500, 2)))
    got = np.asarray(jax.jit(table.distance)(a, b))
    cells = lambda p: (np.clip(np.floor(p / 0.5).astype(int), 0, 11) @ [12, 1])  # noqa: E731
    want = np.maximum(np.linalg.norm(a - b, axis=-1), table.table[cells(a), cells(b)])
    np.testing.assert_allclose(got, want, rtol=1e-6)
    # Broadcasting as Eq. 11 uses it: (C, S, 2) states against one target.
    grid = np.asarray(table.distance(jnp.asarray(a.reshape(20, 25, 2)), jnp.asarray(b[0])))
    np.testing.assert_allclose(grid.ravel(), np.asarray(table.distance(a, b[0])), rtol=1e-6)


def test_point_maze_paths_go_round_the_walls():
    """The start pocket (0, 0.5) and the top corridor (0, 4) are 3.5 apart through the wall; the
    taut path round it touches the wall corners (3, −1), (3, −3), (−3, −3), (−3, 3): 20.5. The
    table may exceed it by the 8-neighbour grid's excess and the cells' size, never undercut it.
    In one open corridor it is the straight line within the grid's excess."""
    env = envs.make("point_maze")
    table = env.geodesic_table()
    far = float(table.distance(jnp.array([0.0, 0.5]), jnp.array([0.0, 4.0])))
    taut = [(0.0, 0.5), (3.0, -1.0), (3.0, -3.0), (-3.0, -3.0), (-3.0, 3.0), (0.0, 4.0)]
    taut_length = sum(math.dist(p, q) for p, q in itertools.pairwise(taut))
    assert taut_length <= far <= 1.15 * taut_length
    straight = float(table.distance(jnp.array([-4.0, -4.0]), jnp.array([-4.0, 4.0])))
    assert 8.0 <= straight <= 8.0 * 1.1
    # Waypoints agree with the env's own feasible set (margin 0) at every cell centre.
    _, centres = geodesic.free_cells([-5, -5], [5, 5], 0.5, np.asarray(env._wall_centres),
                                     np.asarray(env._wall_halves))
    feasible = np.asarray(jax.vmap(env.is_feasible)(jnp.asarray(centres.reshape(-1, 2),
                                                                jnp.float32)))
    np.testing.assert_array_equal(table.free.ravel(), feasible)


def test_ant_maze_paths_go_round_the_u():
    table = envs.make("ant_maze").geodesic_table()
    across = float(table.distance(jnp.array([0.0, 0.0]), jnp.array([0.0, 16.0])))
    # 16 through the wall; the taut path round the inner wall's corners (12, 4), (12, 12):
    taut = [(0.0, 0.0), (12.0, 4.0), (12.0, 12.0), (0.0, 16.0)]
    taut_length = sum(math.dist(p, q) for p, q in itertools.pairwise(taut))
    assert taut_length <= across <= 1.15 * taut_length
    assert float(table.distance(jnp.array([0.0, 0.0]), jnp.array([8.0, 0.0]))) <= 8.0 * 1.1


def test_free_envs_have_no_table():
    assert envs.make("point_nd", n_dims=2).geodesic_table() is None


def test_bad_cell_and_all_walls_are_errors():
    with pytest.raises(ValueError, match="cell must be > 0"):
        geodesic.build(np.zeros(2), np.ones(2), 0.0, np.zeros((0, 2)), np.zeros((0, 2)))
    with pytest.raises(ValueError, match="no free cell"):
        geodesic.build(np.zeros(2), np.ones(2), 0.5, np.array([[0.5, 0.5]]),
                       np.array([[1.0, 1.0]]))


# --------------------------------------------------------------------------------------------
# Eq. 9–11 with the path length as the distance to g*


def maze_inputs(rng, inputs):
    """Move a random region's states and targets into the maze's box [0, 6]²."""
    for key in ("achieved", "target_goal", "target_goals"):
        if key in inputs:
            inputs[key] = np.float32(rng.uniform(0.0, 6.0, inputs[key].shape))
    return inputs


def ref_distance(table):
    def dist(a, b):
        ia, ib = (int(np.clip(np.floor(p[0] / table.cell), 0, table.shape[0] - 1))
                  * table.shape[1] + int(np.clip(np.floor(p[1] / table.cell), 0,
                                                 table.shape[1] - 1)) for p in (a, b))
        return max(np.linalg.norm(a - b), float(table.table[ia, ib]))
    return dist


def test_generate_goal_with_path_length_matches_reference():
    rng = np.random.default_rng(10)
    hp = dict(alpha=1.0, beta=2.0, lipschitz=5.0, num_regions=4.0)
    differs = False
    for layout in range(24):
        if layout % 8 == 0:  # three random mazes, eight regions each
            table = geodesic.build(np.zeros(2), np.array([6.0, 6.0]), 0.5, *random_walls(rng))
            run = jax.jit(functools.partial(goals.generate_goal, **hp, top_z=4,
                                            target_distance=table.distance))
        inputs = maze_inputs(rng, random_region(rng))
        goal, z, t = run(*(inputs[k] for k in ARG_ORDER))
        args = [np.asarray(inputs[k], np.float64) if inputs[k].dtype != bool else inputs[k]
                for k in ARG_ORDER]
        want = ref_goal(*args, **hp, top_z=4, to_target=ref_distance(table))
        assert (int(z), int(t)) == want[1:]
        np.testing.assert_array_equal(goal, np.float32(want[0]))
        differs |= ref_goal(*args, **hp, top_z=4)[1:] != want[1:]
    assert differs  # the walls changed some choice (the test has power)


@pytest.mark.parametrize("strategy", ["by_region", "gather"])
def test_generate_goals_batched_with_path_length_equals_vmapped_kernel(strategy):
    rng = np.random.default_rng(21)
    table = geodesic.build(np.zeros(2), np.array([6.0, 6.0]), 0.5, *random_walls(rng))
    inp = maze_inputs(rng, batched_inputs(rng))
    hp = dict(alpha=1.5, beta=1.0, lipschitz=2.0, num_regions=3.0, top_z=3, active_z=None,
              target_distance=table.distance)
    assert_batched_equals_vmapped(inp, hp, strategy)


# --------------------------------------------------------------------------------------------
# The proposer with rerl.goal_distance = geodesic on point_maze


def _pocket_and_frontier_memory():
    """One region, two stored trajectories of 4 states: one along the start pocket's top wall
    (y = 0.8, 3.2 below the top corridor through the wall), one up the left corridor to
    (−4, 1) (the frontier, ≈ 5.7 from (0, 4) round the corner (−3, 3))."""
    memory = mem.RegionMemory.create(1, 2, 3, obs_size=4, action_size=2, goal_size=2)
    wall = np.array([[0.0, 0.0], [0.5, 0.8], [0.0, 0.8], [-0.5, 0.8]])
    frontier = np.array([[-4.0, -4.0], [-4.0, -2.0], [-4.0, 0.0], [-4.0, 1.0]])
    achieved = jnp.asarray(np.stack([wall, frontier])[None], jnp.float32)  # (1, 2, 4, 2)
    return memory.replace(achieved=achieved, valid=jnp.ones((1, 2), bool))


@pytest.mark.parametrize("distance, want", [("euclidean", [[0.0, 0.8], [-0.5, 0.8]]),
                                            ("geodesic", [[-4.0, 1.0], [-4.0, 1.0]])])
def test_point_maze_goal_for_a_top_corridor_target_leaves_the_dead_end(distance, want):
    cfg = TrainConfig(env="point_maze", method="rerl", num_envs=2, num_regions=1,
                      region_capacity=2, top_z=2, rerl=RERLConfig(goal_distance=distance),
                      hp=HParams().set(**{"rerl.beta": float("inf")}))
    method = rerl.configure(methods.get("rerl"), cfg)
    assert (method.propose is rerl.propose) == (distance == "euclidean")
    ctx = ProposerContext(cfg=cfg, num_regions=1, threshold=0.5, key_resolution=0.5)
    tasks = Tasks(targets=jnp.array([[0.0, 4.0], [-1.0, 4.5]]), starts=jnp.zeros((2, 2)))
    proposal, _, _ = jax.jit(lambda m: method.propose(
        ctx, m, GoalState.create(1, 2), tasks, jax.random.PRNGKey(0), cfg.hp, 0.5,
        jnp.bool_(False), lambda o, g, a: jnp.zeros(o.shape[:-1])))(
            _pocket_and_frontier_memory())
    np.testing.assert_allclose(proposal.goals, np.array(want, np.float32))


def test_geodesic_on_an_env_without_walls_is_the_straight_line():
    cfg = TrainConfig(env="point_nd", method="rerl", rerl=RERLConfig(goal_distance="geodesic"))
    assert rerl.configure(methods.get("rerl"), cfg).propose is rerl.propose


def test_goal_distance_unknown_is_a_one_line_error():
    with pytest.raises(ConfigError, match="rerl.goal_distance must be euclidean or geodesic") as e:
        make_train(TrainConfig(env="point_nd", method="rerl",
                               rerl=RERLConfig(goal_distance="graph")))
    assert "\n" not in str(e.value)


# --------------------------------------------------------------------------------------------
# Eq. 2 with rerl.reward_distance = geodesic on point_maze


def ref_eq2(achieved, goal, anti_goal, threshold, distance):
    """Eq. 2 for one step in plain Python: the δ-ball is Euclidean, d is `distance`."""
    if math.dist(achieved, goal) <= threshold:
        return 1.0
    return min(0.0, -distance(achieved, goal) + distance(achieved, anti_goal))


def ref_dense(achieved, goal, anti_goal, threshold, distance):
    """The paper's §2 reward for one step in plain Python: 1 in the δ-ball, else −d(φ, g)."""
    del anti_goal
    return 1.0 if math.dist(achieved, goal) <= threshold else -distance(achieved, goal)


@pytest.mark.parametrize("reward, offset", [("eq2", 0.0), ("shifted", -1.0), ("dense", 0.0)])
def test_geodesic_reward_matches_reference_on_random_points(reward, offset):
    env = envs.make("point_maze")
    table = env.geodesic_table()
    cfg = TrainConfig(env="point_maze", method="rerl",
                      rerl=RERLConfig(reward=reward, reward_distance="geodesic"))
    method = rerl.configure(methods.get("rerl"), cfg)
    rng = np.random.default_rng(0)
    points = rng.uniform(-5, 5, (3, 200, 2)).astype(np.float32)
    points[0, :20] = points[1, :20] + rng.uniform(-0.3, 0.3, (20, 2))  # some successes
    got = np.asarray(jax.jit(jax.vmap(method.reward, in_axes=(0, 0, 0, None)))(
        *map(jnp.asarray, points), jnp.float32(0.5)))
    path = lambda a, b: float(table.distance(jnp.asarray(a), jnp.asarray(b)))  # noqa: E731
    ref = ref_dense if reward == "dense" else ref_eq2
    want = [ref(a, g, ag, 0.5, path) + offset for a, g, ag in zip(*points, strict=True)]
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    assert (got == 1.0 + offset).sum() >= 20


def test_geodesic_reward_tells_the_wall_from_the_way_round():
    """A goal in the top corridor, ḡ at the start: pressing against the start pocket's top wall
    (3.2 below g, ≈ 30 round the maze) costs Euclidean Eq. 2 only 1.5 more than the left
    corridor's top (−4, 1), which is on the way; along the path it costs ≥ 20 more."""
    goal, anti = jnp.array([0.0, 4.0]), jnp.zeros(2)
    wall, frontier = jnp.array([0.0, 0.8]), jnp.array([-4.0, 1.0])
    margin = {}
    for distance in ("euclidean", "geodesic"):
        cfg = TrainConfig(env="point_maze", method="rerl",
                          rerl=RERLConfig(reward_distance=distance))
        fn = rerl.configure(methods.get("rerl"), cfg).reward
        at_wall, on_the_way = (float(fn(s, goal, anti, jnp.float32(0.5))) for s in (wall, frontier))
        margin[distance] = on_the_way - at_wall
    np.testing.assert_allclose(margin["euclidean"], -(5 - 17 ** 0.5) + 2.4, rtol=1e-5)
    assert margin["geodesic"] > 20


def test_reward_distance_config():
    """Free envs keep the Euclidean Eq. 2 (no table); the sparse reward has no distance term, so
    asking for its geodesic distance is a one-line error."""
    cfg = TrainConfig(env="point_nd", method="rerl", rerl=RERLConfig(reward_distance="geodesic"))
    assert rerl.configure(methods.get("rerl"), cfg).reward is goals.intrinsic_reward
    refusal = "reward_distance=geodesic needs rerl.reward eq2, shifted or dense"
    with pytest.raises(ConfigError, match=refusal) as e:
        make_train(TrainConfig(env="point_nd", method="rerl", rerl=RERLConfig(
            reward="sparse", reward_distance="geodesic")))
    assert "\n" not in str(e.value)
