"""Region memory kernels against Python models of ring buffers, returns and key cells."""

import functools
import warnings
from collections import defaultdict

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rerl_jax import goals, memory
from rerl_jax.types import Trajectory

N, C, T, O, A, G = 3, 4, 5, 3, 2, 2
GAMMA, DELTA = 0.9, 0.5


def make_trajectories(rng, num, first_id=0, grid=False):
    """Trajectories identifiable by obs[..., 0] = id. With grid=True achieved goals sit on a
    coarse lattice of cell side δ, and goals on a few values, so key cells collide."""
    if grid:
        achieved = rng.integers(-2, 2, (num, T + 1, G)) * DELTA + rng.uniform(
            0.05, 0.95, (num, T + 1, G)) * DELTA
        goal = rng.integers(0, 2, (num, G)) * DELTA + 0.2
        anti = rng.integers(0, 2, (num, G)) * DELTA + 0.1
    else:
        achieved = rng.normal(size=(num, T + 1, G))
        goal, anti = rng.normal(size=(num, G)), rng.normal(size=(num, G))
    obs = rng.normal(size=(num, T + 1, O))
    obs[..., 0] = np.arange(first_id, first_id + num)[:, None]
    f32 = lambda x: np.asarray(x, np.float32)  # noqa: E731
    return Trajectory(
        obs=f32(obs), actions=f32(rng.normal(size=(num, T, A))), achieved=f32(achieved),
        goal=f32(goal), anti_goal=f32(anti), target=f32(rng.normal(size=(num, G))),
        start=f32(achieved[:, 0]), bootstrap_value=f32(rng.normal(size=num) * 3))


def ref_returns(traj, i, gamma=GAMMA, monte_carlo=False, goal=None, anti=None,
                reward=None, bootstrap=None):
    """Python loop: Eq. 2 rewards of trajectory i, discounted return-to-go bootstrapped at T."""
    goal = traj.goal[i] if goal is None else goal
    anti = traj.anti_goal[i] if anti is None else anti
    reward = reward or (lambda a, g, b: ref_reward(a, g, b))
    future = 0.0 if monte_carlo else float(traj.bootstrap_value[i] if bootstrap is None
                                             else bootstrap)
    out = np.zeros(T)
    for t in reversed(range(T)):
        future = reward(np.float64(traj.achieved[i, t + 1]), goal, anti) + gamma * future
        out[t] = future
    return out


def ref_reward(a, g, b):
    d = np.linalg.norm(a - g)
    return 1.0 if d <= DELTA else min(0.0, -d + np.linalg.norm(a - b))


class RingModel:
    """Python model: per region a list of C slots and a pointer, written one at a time."""

    def __init__(self):
        self.slots = [[None] * C for _ in range(N)]
        self.pointer, self.count = [0] * N, [0] * N

    def insert(self, region_ids, ids):
        for n, i in zip(region_ids, ids, strict=True):
            self.slots[n][self.pointer[n]] = i
            self.pointer[n] = (self.pointer[n] + 1) % C
            self.count[n] += 1


def ref_cell_values(mem):
    """Dict reference of Eq. 12: per region, cell -> max return over valid stored steps."""
    values = np.zeros((N, C, T))
    res = np.float32(DELTA)
    for n in range(N):
        best, cells = defaultdict(lambda: -np.inf), {}
        for c in range(C):
            if not mem.valid[n, c]:
                continue
            for t in range(T):
                key = np.concatenate([mem.achieved[n, c, t], mem.goal[n, c], mem.anti_goal[n, c]])
                cell = tuple(np.floor(np.float32(key) / res).astype(int))
                cells[c, t] = cell
                best[cell] = max(best[cell], float(mem.returns[n, c, t]))
        for (c, t), cell in cells.items():
            values[n, c, t] = best[cell]
    return values


insert = jax.jit(functools.partial(memory.insert, gamma=GAMMA, threshold=DELTA))


@pytest.fixture(scope="module")
def filled():
    """Four insert calls: collisions in one region, wrap-around, and 9 > C for region 0."""
    rng = np.random.default_rng(0)
    mem, model, pool = memory.RegionMemory.create(N, C, T, O, A, G), RingModel(), []
    calls = [[0, 1, 0, 0, 2, 0], [1, 1, 1, 0, 0, 1], [0] * 9 + [2], [2, 1, 0, 2, 2, 1]]
    for ids in calls:
        traj = make_trajectories(rng, len(ids), first_id=len(pool), grid=True)
        mem = insert(mem, traj, jnp.array(ids, jnp.int32))
        model.insert(ids, range(len(pool), len(pool) + len(ids)))
        pool.extend(jax.tree.map(lambda x, k=k: x[k], traj) for k in range(len(ids)))
    pool = jax.tree.map(lambda *x: np.stack(x), *pool)
    return jax.tree.map(np.asarray, mem), model, pool


def test_insert_matches_ring_buffer_model(filled):
    mem, model, pool = filled
    np.testing.assert_array_equal(mem.pointer, model.pointer)
    np.testing.assert_array_equal(mem.count, model.count)
    for n in range(N):
        for c in range(C):
            i = model.slots[n][c]
            assert mem.valid[n, c] == (i is not None)
            if i is None:
                continue
            for field in ("obs", "actions", "achieved"):
                np.testing.assert_array_equal(getattr(mem, field)[n, c], getattr(pool, field)[i])
            np.testing.assert_array_equal(mem.goal[n, c], pool.goal[i])
            np.testing.assert_array_equal(mem.anti_goal[n, c], pool.anti_goal[i])
            np.testing.assert_array_equal(mem.target[n, c], pool.target[i])
            np.testing.assert_array_equal(mem.bootstrap[n, c], pool.bootstrap_value[i])
            np.testing.assert_allclose(mem.returns[n, c], ref_returns(pool, i), rtol=1e-5,
                                       atol=1e-5)


def test_write_plan_has_unique_slots_and_keeps_the_last():
    """The written (region, slot) pairs are unique (no reliance on the order XLA applies
    duplicate scatter indices in) and each is the last writer of the sequential model."""
    rng = np.random.default_rng(5)
    for _ in range(5):
        pointer = rng.integers(0, C, N).astype(np.int32)
        ids = rng.choice(N, size=14, p=[0.7, 0.2, 0.1]).astype(np.int32)
        row, slot, arrivals = map(np.asarray, memory.plan_writes(pointer, ids, C))
        model = RingModel()
        model.pointer = list(pointer)
        model.insert(ids, range(len(ids)))
        written = {(r, s): b for b, (r, s) in enumerate(zip(row, slot, strict=True)) if r < N}
        assert len(written) == np.sum(row < N) == sum(min(a, C) for a in arrivals)
        last = {(n, c): model.slots[n][c] for n in range(N) for c in range(C)
                if model.slots[n][c] is not None}
        assert written == last


def test_values_are_key_cell_max_of_returns(filled):
    mem, _, _ = filled
    want = ref_cell_values(mem)
    np.testing.assert_allclose(mem.values, want, rtol=1e-6, atol=1e-6)
    # Power check: cells do collide, so the max is not just the step's own return.
    assert np.any(mem.valid[..., None] & (np.abs(mem.values - mem.returns) > 1e-3))
    np.testing.assert_array_equal(memory.RegionMemory.trajectory_values.fget(mem),
                                  mem.values[:, :, 0])


def test_cell_max_against_dict():
    rng = np.random.default_rng(1)
    cells = rng.integers(-2, 2, (200, 3)).astype(np.int32)
    values = np.float32(rng.normal(size=200))
    valid = rng.random(200) < 0.8
    best = defaultdict(lambda: -np.inf)
    for k, v, m in zip(map(tuple, cells), values, valid, strict=True):
        if m:
            best[k] = max(best[k], v)
    got = jax.jit(memory.cell_max)(cells, values, valid)
    np.testing.assert_array_equal(got, [best[tuple(k)] for k in cells])


def test_monte_carlo_switch():
    rng = np.random.default_rng(2)
    traj = make_trajectories(rng, 2)
    mem = jax.jit(functools.partial(memory.insert, gamma=GAMMA, threshold=DELTA,
                                    monte_carlo=True))(
        memory.RegionMemory.create(N, C, T, O, A, G), traj, jnp.array([0, 1]))
    for i in range(2):
        np.testing.assert_allclose(mem.returns[i, 0], ref_returns(traj, i, monte_carlo=True),
                                   rtol=1e-5, atol=1e-5)
        assert abs(ref_returns(traj, i)[-1] - ref_returns(traj, i, monte_carlo=True)[-1]) > 1e-3


def test_relabel_recomputes_keys_rewards_returns_values(filled):
    mem, _, _ = filled
    new_goal, new_anti = np.float32([0.7, -0.2]), np.float32([0.1, 0.1])
    relabelled = jax.tree.map(np.asarray, jax.jit(functools.partial(
        memory.relabel, gamma=GAMMA, threshold=DELTA))(mem, 1, new_goal, new_anti))
    as_traj = Trajectory(obs=None, actions=None, achieved=mem.achieved[1], goal=None,
                         anti_goal=None, target=None, start=None,
                         bootstrap_value=mem.bootstrap[1])
    for c in range(C):
        np.testing.assert_array_equal(relabelled.goal[1, c], new_goal)
        np.testing.assert_array_equal(relabelled.anti_goal[1, c], new_anti)
        np.testing.assert_allclose(relabelled.returns[1, c],
                                   ref_returns(as_traj, c, goal=new_goal, anti=new_anti),
                                   rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(relabelled.values, ref_cell_values(relabelled), atol=1e-6)
    for field in ("goal", "returns", "values"):  # other regions untouched
        np.testing.assert_array_equal(getattr(relabelled, field)[[0, 2]],
                                      getattr(mem, field)[[0, 2]])
    fresh = jax.jit(functools.partial(memory.relabel, gamma=GAMMA, threshold=DELTA))(
        mem, 1, new_goal, new_anti, bootstrap=jnp.full(C, 2.0))
    np.testing.assert_allclose(fresh.returns[1, 0], ref_returns(
        as_traj, 0, goal=new_goal, anti=new_anti, bootstrap=2.0), rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(fresh.bootstrap[0], mem.bootstrap[0])


def test_region_max_values_and_anti_goals(filled):
    mem = filled[0]
    mem = mem.replace(valid=mem.valid.copy(), values=mem.values.copy())
    mem.valid[2] = False  # an empty region
    mem.valid[0, 1] = False
    mem.values[0, 1] = 1e3  # an invalid slot's value must not count
    best, valid = memory.region_max_values(mem)
    np.testing.assert_array_equal(valid, [True, True, False])
    for n in range(2):
        assert best[n] == mem.values[n][mem.valid[n]].max()
        assert memory.region_max_values(mem, over="start")[0][n] == (
            mem.values[n, :, 0][mem.valid[n]].max())
    assert best[2] == 0.0
    fallback = np.float32([[9, 9], [8, 8], [7, 7]])
    anti = memory.region_anti_goals(mem, fallback)
    for n in range(2):
        step_valid = np.broadcast_to(mem.valid[n][:, None], (C, T))
        np.testing.assert_array_equal(anti[n], goals.anti_goal(
            mem.achieved[n, :, :T], mem.values[n], step_valid))
        v = mem.values[n][step_valid]
        pick = np.abs(v - v.mean()).argmin()
        np.testing.assert_array_equal(anti[n], mem.achieved[n, :, :T][step_valid][pick])
    np.testing.assert_array_equal(anti[2], fallback[2])


def sampling_memory():
    """obs = (region, slot, t): every sample names its trajectory and step."""
    rng = np.random.default_rng(3)
    mem = jax.tree.map(np.asarray, memory.RegionMemory.create(N, C, T, O, A, G))
    n, c, t = np.meshgrid(np.arange(N), np.arange(C), np.arange(T + 1), indexing="ij")
    obs = np.stack([n, c, t], -1).astype(np.float32)
    valid = np.array([[True, False, True, True], [False, True, False, False], [False] * C])
    return mem.replace(
        obs=obs, actions=np.float32(rng.normal(size=(N, C, T, A))),
        achieved=np.float32(rng.normal(size=(N, C, T + 1, G))),
        goal=np.float32(rng.normal(size=(N, C, G))),
        anti_goal=np.float32(rng.normal(size=(N, C, G))),
        values=np.float32(rng.normal(size=(N, C, T))), valid=valid)


def test_sample_draws_every_live_transition_of_a_region_equally_often():
    """Random valid slots, terminal times and region weights: the frequency of each (region,
    slot, step) against a Python loop's probabilities, P(n) ∝ weight among filled regions
    times 1 / (the region's live transitions), within 4.5 binomial standard deviations."""
    rng = np.random.default_rng(7)
    n_reg, cap, steps = 4, 9, 6
    mem = jax.tree.map(np.asarray, memory.RegionMemory.create(n_reg, cap, steps, 3, A, G))
    n, c, t = np.meshgrid(np.arange(n_reg), np.arange(cap), np.arange(steps + 1), indexing="ij")
    valid = rng.random((n_reg, cap)) < 0.6
    valid[2] = False  # an empty region, given weight: never drawn
    first_done = rng.integers(1, steps + 2, (n_reg, cap))  # steps + 1: never terminated
    done = np.arange(steps + 1)[None, None] >= first_done[..., None]
    mem = mem.replace(obs=np.stack([n, c, t], -1).astype(np.float32), valid=valid, done=done,
                      achieved=np.float32(rng.normal(size=(n_reg, cap, steps + 1, G))))
    weights = np.array([1.0, 2.0, 5.0, 0.5])
    batch = 200_000
    tx = jax.jit(functools.partial(memory.sample, batch_size=batch, threshold=DELTA))(
        mem, jax.random.PRNGKey(0), region_weights=jnp.asarray(weights), her_prob=0.0)
    ids = np.asarray(tx.obs[:, :3]).astype(int)
    counts = defaultdict(int)
    for key in map(tuple, ids):
        counts[key] += 1
    want = {}
    filled = valid.any(axis=1)
    total_weight = weights[filled].sum()
    for region in range(n_reg):
        live = [(slot, step) for slot in range(cap) if valid[region, slot]
                for step in range(min(first_done[region, slot], steps))]
        for slot, step in live:
            want[(region, slot, step)] = weights[region] * filled[region] / total_weight / len(
                live)
    assert set(counts) <= {k for k, p in want.items() if p > 0}  # nothing outside the live set
    for key, prob in want.items():
        sd = np.sqrt(batch * prob * (1 - prob))
        assert abs(counts.get(key, 0) - batch * prob) <= 4.5 * sd + 1, (key, counts.get(key),
                                                                         batch * prob)


def test_replay_weights_against_a_loop_and_stored_mode_is_uniform_over_the_buffer():
    """`replay_weights`: used = the envs per region (a loop over region_ids); stored = each
    region's live stored transitions (a loop over slots), and `sample` under it draws every live
    transition of the whole buffer equally often (within 4.5 binomial sd)."""
    rng = np.random.default_rng(11)
    n_reg, cap, steps = 4, 7, 5
    mem = jax.tree.map(np.asarray, memory.RegionMemory.create(n_reg, cap, steps, 3, A, G))
    n, c, t = np.meshgrid(np.arange(n_reg), np.arange(cap), np.arange(steps + 1), indexing="ij")
    valid = rng.random((n_reg, cap)) < 0.6
    valid[1] = False
    first_done = rng.integers(1, steps + 2, (n_reg, cap))
    done = np.arange(steps + 1)[None, None] >= first_done[..., None]
    mem = mem.replace(obs=np.stack([n, c, t], -1).astype(np.float32), valid=valid, done=done)
    region_ids = rng.integers(0, n_reg, 37)

    used = np.zeros(n_reg)
    for region in region_ids:
        used[region] += 1
    stored = np.zeros(n_reg)
    for region in range(n_reg):
        for slot in range(cap):
            if valid[region, slot]:
                stored[region] += min(first_done[region, slot], steps)
    np.testing.assert_array_equal(memory.replay_weights(mem, region_ids, "used"), used)
    np.testing.assert_array_equal(memory.replay_weights(mem, region_ids, "stored"), stored)
    with pytest.raises(ValueError, match="used' or 'stored"):
        memory.replay_weights(mem, region_ids, "all")

    batch = 100_000
    tx = jax.jit(functools.partial(memory.sample, batch_size=batch, threshold=DELTA))(
        mem, jax.random.PRNGKey(3), region_weights=memory.replay_weights(mem, region_ids, "stored"),
        her_prob=0.0)
    counts = defaultdict(int)
    for key in map(tuple, np.asarray(tx.obs[:, :3]).astype(int)):
        counts[key] += 1
    live = [(r, s, k) for r in range(n_reg) for s in range(cap) if valid[r, s]
            for k in range(min(first_done[r, s], steps))]
    assert set(counts) <= set(live)
    prob = 1.0 / len(live)
    sd = np.sqrt(batch * prob * (1 - prob))
    for key in live:
        assert abs(counts.get(key, 0) - batch * prob) <= 4.5 * sd, key


def test_replay_weights_modes_draw_the_same_minibatch_from_one_buffer():
    """With one region (her, hgg, goalgan) used and stored give different weights but the same
    draws: replay_regions changes nothing for them."""
    mem = sampling_memory()
    one = jax.tree.map(lambda x: x[:1], mem)  # region 0 alone
    assert np.asarray(one.valid).any()
    draw = jax.jit(functools.partial(memory.sample, batch_size=512, threshold=DELTA))
    region_ids = jnp.zeros(8, jnp.int32)
    batches = [draw(one, jax.random.PRNGKey(5), region_weights=memory.replay_weights(
        one, region_ids, mode), her_prob=0.5) for mode in ("used", "stored")]
    assert memory.replay_weights(one, region_ids, "used")[0] != memory.replay_weights(
        one, region_ids, "stored")[0]
    chex.assert_trees_all_equal(*batches)


def test_sample_her_goals_are_future_achieved_goals():
    mem = sampling_memory()
    batch = 3000
    draw = jax.jit(functools.partial(memory.sample, batch_size=batch, threshold=DELTA))
    tx = jax.tree.map(np.asarray, draw(mem, jax.random.PRNGKey(0), region_weights=jnp.array(
        [1.0, 3.0, 5.0]), her_prob=0.8))
    n, c, t = tx.obs.astype(int).T
    assert np.all(mem.valid[n, c]) and np.all(n != 2)  # only valid slots; empty region skipped
    assert 0.2 < np.mean(n == 0) < 0.3  # weights 1 : 3 among the non-empty regions
    np.testing.assert_array_equal(tx.next_obs[:, 2], t + 1)
    np.testing.assert_array_equal(tx.next_obs[:, :2], tx.obs[:, :2])
    np.testing.assert_array_equal(tx.action, mem.actions[n, c, t])
    np.testing.assert_array_equal(tx.anti_goal, mem.anti_goal[n, c])
    assert 0.75 < tx.relabelled.mean() < 0.85
    hits_horizon, seen_from_start = False, set()
    for i in range(batch):
        if tx.relabelled[i]:
            future = np.flatnonzero(np.all(mem.achieved[n[i], c[i]] == tx.goal[i], -1))
            assert len(future) and future.min() > t[i], (i, future, t[i])
            hits_horizon |= future.max() == T
            if t[i] == 0:
                seen_from_start.add(int(future.min()))
        else:
            np.testing.assert_array_equal(tx.goal[i], mem.goal[n[i], c[i]])
        want = ref_reward(np.float64(mem.achieved[n[i], c[i], t[i] + 1]), tx.goal[i],
                          tx.anti_goal[i])
        np.testing.assert_allclose(tx.reward[i], want, rtol=1e-5, atol=1e-6)
    assert hits_horizon  # t' reaches φ(s_T)
    assert seen_from_start == set(range(1, T + 1))  # from t = 0, every t' in [1, T]
    np.testing.assert_array_equal(tx.episodic_mask, np.where(tx.relabelled, 0.0, 1.0))
    keep = ~tx.relabelled
    np.testing.assert_array_equal(tx.episodic_value[keep], mem.values[n, c, t][keep])
    np.testing.assert_array_equal(tx.discount, 1.0)


def test_sample_sparse_reward_and_recomputed_values():
    mem = sampling_memory()
    tx = jax.jit(functools.partial(
        memory.sample, batch_size=400, threshold=DELTA, reward_fn=goals.sparse_reward,
        relabelled_value="recompute", gamma=GAMMA))(
        mem, jax.random.PRNGKey(1), region_weights=jnp.array([0.0, 1.0, 0.0]), her_prob=0.5)
    n, c, t = np.asarray(tx.obs).astype(int).T
    assert np.all(n == 1)  # the only weighted region
    success = np.linalg.norm(mem.achieved[n, c, t + 1] - np.asarray(tx.goal), axis=-1) <= DELTA
    np.testing.assert_array_equal(tx.reward, np.where(success, 0.0, -1.0))
    np.testing.assert_array_equal(tx.episodic_mask, 1.0)
    sparse = lambda a, g, b: 0.0 if np.linalg.norm(a - g) <= DELTA else -1.0  # noqa: E731
    for i in np.flatnonzero(np.asarray(tx.relabelled))[:40]:
        traj = Trajectory(None, None, mem.achieved[n[i]], None, None, None, None,
                          np.zeros(C))
        want = ref_returns(traj, c[i], goal=np.asarray(tx.goal[i]), anti=np.zeros(G), reward=sparse,
                           monte_carlo=True)[t[i]]
        np.testing.assert_allclose(tx.episodic_value[i], want, rtol=1e-5)


def test_sample_rejects_unknown_mode():
    with pytest.raises(ValueError, match="mask"):
        memory.sample(sampling_memory(), jax.random.PRNGKey(0), 4, jnp.ones(N), 0.8,
                      threshold=DELTA, relabelled_value="exact")


def test_seed_regions():
    np.testing.assert_array_equal(memory.seed_regions(7, 3), [0, 1, 2, 0, 1, 2, 0])
    with pytest.raises(ValueError, match="num_envs=2 < num_regions=5"):
        memory.seed_regions(2, 5)


def test_create_warns_when_capacity_holds_few_iterations():
    with pytest.warns(UserWarning, match="C >= 10"):
        memory.RegionMemory.create(5, 100, 4, 3, 2, 2, num_envs=64)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        memory.RegionMemory.create(5, 200, 4, 3, 2, 2, num_envs=64)


def test_bytes():
    mem = memory.RegionMemory.create(N, C, T, O, A, G)
    per_traj = (4 * ((T + 1) * O + T * A + (T + 1) * G + 3 * G + 1 + 2 * T)
                + 1 + (T + 1) + T)  # bools: valid, done, restarted
    assert mem.nbytes == N * C * per_traj + 2 * N * 4
    assert memory.RegionMemory.size_bytes(N, C, T, O, A, G) == mem.nbytes
    paper = memory.RegionMemory.size_bytes(5, 2000, 500, 29, 8, 2)
    assert 7.5e8 < paper < 9e8  # 10⁴ ant trajectories of 500 steps: ~0.8 GB


def test_insert_compiles_once():
    def write(mem, traj, region_ids):
        return memory.insert(mem, traj, region_ids, gamma=GAMMA, threshold=DELTA)

    counted = jax.jit(chex.assert_max_traces(write, n=1))
    mem = memory.RegionMemory.create(N, C, T, O, A, G)
    rng = np.random.default_rng(4)
    for _ in range(3):
        mem = counted(mem, make_trajectories(rng, 2), jnp.array([0, 2], jnp.int32))
    assert int(mem.count.sum()) == 6


def test_sample_unchanged_by_appended_empty_regions():
    """A memory with empty regions appended (N swept by masking) gives the same minibatch."""
    mem = sampling_memory()
    pad = lambda x: np.concatenate([x, np.zeros((2, *x.shape[1:]), x.dtype)])  # noqa: E731
    big = jax.tree.map(pad, mem)
    draw = jax.jit(functools.partial(memory.sample, batch_size=64, threshold=DELTA))
    weights = jnp.array([1.0, 3.0, 0.0])
    small_tx = draw(mem, jax.random.PRNGKey(3), region_weights=weights, her_prob=0.5)
    big_tx = draw(big, jax.random.PRNGKey(3), region_weights=jnp.concatenate(
        [weights, jnp.ones(2)]), her_prob=0.5)  # weight on empty regions is ignored
    chex.assert_trees_all_equal(big_tx, small_tx)



def test_sample_with_a_precomputed_index_is_the_same():
    """`replay_index` computed once (train's update phase) gives the same minibatch as the one
    `sample` computes itself (its loop-free form: tests/test_loop_structure.py)."""
    mem = sampling_memory()
    draw = functools.partial(memory.sample, batch_size=64, threshold=DELTA, her_prob=0.5,
                             region_weights=jnp.array([1.0, 3.0, 0.0]), gamma=GAMMA)
    key = jax.random.PRNGKey(5)
    own = jax.jit(draw)(mem, key)
    given = jax.jit(lambda m, k: draw(m, k, index=memory.replay_index(m)))(mem, key)
    chex.assert_trees_all_equal(given, own)
