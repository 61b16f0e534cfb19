"""HGG (issue 15): the on-device assignment against scipy, the matching cost against a numpy
loop, the proposer's goals, and HGG + DDPG learning point_nd (N = 2)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

import envs
from rerl_jax import methods
from rerl_jax.assignment import auction_assignment
from rerl_jax.config import ConfigError, DDPGConfig, HGGConfig, TrainConfig
from rerl_jax.methods import hgg
from rerl_jax.methods.base import ProposerContext, Tasks
from rerl_jax.train import make_train

auction = jax.jit(auction_assignment,
                  static_argnames=("rel_eps_min", "max_rounds", "rounds_per_check"))


def _problems(rng):
    """(name, cost) of random square and rectangular problems, with ties and with structure."""
    out = []
    for rows, cols in [(1, 2), (5, 5), (20, 20), (20, 37), (64, 128), (50, 51)]:
        out.append((f"uniform{rows}x{cols}", rng.random((rows, cols)) * 10))
        out.append((f"ties{rows}x{cols}", np.round(rng.random((rows, cols)) * 4)))
    # HGG-like: every task wants the trajectories nearest one far target (heavy competition).
    tasks, pool = rng.random((48, 2)), rng.random((96, 2))
    out.append(("structured48x96", np.linalg.norm(tasks[:, None] - pool[None], axis=-1)
                + 3 * np.linalg.norm(pool - 0.9, axis=-1)[None]))
    out.append(("constant6x9", np.ones((6, 9))))
    return [(name, np.float32(cost)) for name, cost in out]


@pytest.mark.parametrize("name, cost", _problems(np.random.default_rng(0)),
                         ids=lambda x: x if isinstance(x, str) else "")
def test_auction_equals_scipy(name, cost):
    result = auction(cost)
    rows, cols = linear_sum_assignment(cost)
    optimum = float(cost[rows, cols].sum())
    columns = np.asarray(result.columns)
    assert len(set(columns.tolist())) == cost.shape[0], "columns must be distinct"
    assert bool(result.converged)
    total = float(cost[np.arange(cost.shape[0]), columns].sum())
    np.testing.assert_allclose(float(result.total_cost), total, rtol=1e-6)
    # Exact up to float32 sums (K·1e-6·range is below these problems' smallest gaps).
    span = float(cost.max() - cost.min())
    assert abs(total - optimum) <= 1e-4 * max(1.0, abs(optimum)) + cost.shape[0] * 1e-6 * span


def test_auction_approximate_mode_is_within_its_bound_and_faster():
    rng = np.random.default_rng(3)
    tasks, pool = rng.random((64, 2)), rng.random((128, 2))
    cost = np.float32(np.linalg.norm(tasks[:, None] - pool[None], axis=-1)
                      + 3 * np.linalg.norm(pool - 0.9, axis=-1)[None])
    exact, rough = auction(cost), auction(cost, rel_eps_min=1e-2)
    rows, cols = linear_sum_assignment(cost)
    optimum = cost[rows, cols].sum()
    bound = 64 * 1e-2 * float(cost.max() - cost.min())
    assert float(rough.total_cost) - optimum <= bound + 1e-4
    assert int(rough.rounds) < int(exact.rounds)


@pytest.mark.parametrize("rounds_per_check", [3, 8])
def test_several_rounds_per_check_give_the_same_assignment_and_rounds(rounds_per_check):
    """Rounds past a loop's stop are masked: the columns and the round count are those of one
    round per check, on structured, random and capped problems."""
    rng = np.random.default_rng(8)
    tasks, pool = rng.random((48, 2)), rng.random((96, 2))
    problems = [np.float32(np.linalg.norm(tasks[:, None] - pool[None], axis=-1)
                           + 3 * np.linalg.norm(pool - 0.9, axis=-1)[None]),
                np.float32(rng.random((20, 37)) * 10), np.float32(np.round(rng.random((9, 9))))]
    for cost in problems:
        for max_rounds in (100_000, 7):
            one = auction(cost, max_rounds=max_rounds)
            many = auction(cost, max_rounds=max_rounds, rounds_per_check=rounds_per_check)
            np.testing.assert_array_equal(many.columns, one.columns)
            assert int(many.rounds) == int(one.rounds)
            assert bool(many.converged) == bool(one.converged)


def test_top2_against_numpy_with_ties_broken_from_each_rows_start():
    """_top2: the best and second-best values and, of equal best values, the first at or after
    the row's start column (cyclically), against a Python loop on random inputs with ties."""
    from rerl_jax.assignment import _top2  # noqa: PLC0415

    rng = np.random.default_rng(6)
    values = np.float32(np.round(rng.random((40, 9)) * 3))  # many ties
    start = rng.integers(0, 9, 40).astype(np.int32)
    best, second, first = jax.jit(_top2)(values, start)
    for r in range(40):
        order = [(start[r] + k) % 9 for k in range(9)]
        want = next(j for j in order if values[r, j] == values[r].max())
        assert int(first[r]) == want
        assert float(best[r]) == values[r].max()
        assert float(second[r]) == np.sort(values[r])[-2]


def test_equal_costs_are_assigned_in_one_round():
    """K persons facing equal objects (HGG's first iteration, no trajectory in the pool yet)
    spread over them at once, instead of winning one object a round (K rounds)."""
    result = auction(np.ones((64, 128), np.float32))
    assert int(result.rounds) == 1 and bool(result.converged)
    assert len(set(np.asarray(result.columns).tolist())) == 64


def test_a_mostly_invalid_pool_keeps_its_pairs_across_phases():
    """With 1% of the pool valid (an early HGG pool) the pairs still ε-fit at each new ε are
    kept: 26 rounds at K = 64, P = 128 where every person bidding anew each phase took 664
    (session 21). The bound leaves room for float noise, not for the old behaviour."""
    rng = np.random.default_rng(0)
    cost = rng.uniform(0, 10, (64, 128)).astype(np.float32)
    valid = rng.uniform(size=128) < 0.01
    valid[0] = True
    cost[:, ~valid] = cost[:, valid].max() + 1.0
    result = auction(cost)
    rows, cols = linear_sum_assignment(cost)
    assert bool(result.converged) and int(result.rounds) <= 100
    np.testing.assert_allclose(float(result.total_cost), cost[rows, cols].sum(), rtol=1e-6)


def test_auction_under_vmap_equals_one_by_one():
    costs = np.float32(np.random.default_rng(4).random((3, 12, 20)))
    batched = jax.jit(jax.vmap(auction_assignment))(costs)
    for i in range(3):
        one = auction(costs[i])
        np.testing.assert_array_equal(batched.columns[i], one.columns)


def test_auction_cap_still_returns_distinct_columns():
    cost = np.float32(np.random.default_rng(5).random((30, 40)))
    result = auction(cost, max_rounds=3)
    assert not bool(result.converged)
    assert len(set(np.asarray(result.columns).tolist())) == 30


def test_hgg_unknown_pool_fill_is_refused():
    with pytest.raises(ConfigError, match="hgg.pool_fill must be mask or repeat, got 'pad'"):
        HGGConfig(pool_fill="pad")


def test_hgg_rounds_per_check_below_zero_is_refused_and_zero_is_per_backend():
    with pytest.raises(ConfigError, match="hgg.rounds_per_check must be >= 1, or 0 for 8 on a "
                                          "GPU and 1 elsewhere; got -1"):
        HGGConfig(rounds_per_check=-1)
    expected = 8 if jax.default_backend() == "gpu" else 1
    assert hgg.rounds_per_check(TrainConfig(method="hgg")) == expected
    assert hgg.rounds_per_check(TrainConfig(method="hgg", hgg=HGGConfig(rounds_per_check=3))) == 3


def test_auction_rejects_more_rows_than_columns():
    with pytest.raises(ValueError, match="K <= P"):
        auction_assignment(jnp.zeros((4, 3)))


# --------------------------------------------------------------------------------------------
# The matching cost


def test_match_costs_equal_a_numpy_loop():
    rng = np.random.default_rng(6)
    tasks, pool, steps, size = 5, 7, 4, 2
    f32 = np.float32
    starts, targets = f32(rng.normal(size=(tasks, size))), f32(rng.normal(size=(tasks, size)))
    achieved = f32(rng.normal(size=(pool, steps, size)))
    step_valid = rng.random((pool, steps)) < 0.8
    step_valid[:, 0] = True
    pool_valid = np.array([True] * 5 + [False] * 2)
    values = f32(rng.normal(size=(pool, steps)))
    c = 3.0
    cost, best_t = hgg.match_costs(starts, targets, achieved[:, 0], achieved, step_valid,
                                   pool_valid, values, c, chunk_size=2)
    want = np.zeros((tasks, pool))
    want_t = np.zeros((tasks, pool), int)
    for i in range(tasks):
        for j in range(pool):
            res = [np.linalg.norm(targets[i] - achieved[j, t]) - values[j, t]
                   if step_valid[j, t] else np.inf for t in range(steps)]
            want_t[i, j] = int(np.argmin(res))
            want[i, j] = min(res) + c * np.linalg.norm(starts[i] - achieved[j, 0])
    real = want[:, pool_valid]
    np.testing.assert_allclose(np.asarray(cost)[:, pool_valid], real, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(np.asarray(best_t)[:, pool_valid], want_t[:, pool_valid])
    # Trajectories outside the pool cost 1 more than the dearest real pair.
    np.testing.assert_allclose(np.asarray(cost)[:, ~pool_valid], real.max() + 1.0, rtol=1e-6)


# --------------------------------------------------------------------------------------------
# The proposer and the method

TINY = TrainConfig(
    env="point_nd", method="hgg", num_envs=8, total_env_steps=8 * 100 * 3, region_capacity=4,
    num_regions=5, updates_per_env_step=0.004, batch_size=16, iterations_per_chunk=3,
    ddpg=DDPGConfig(actor_hidden=(16,), critic_hidden=(16,)),
)


@pytest.fixture(scope="module")
def trained():
    trainer = make_train(TINY)
    runner = trainer.init(jax.random.PRNGKey(0), TINY.hp)
    runner, metrics = trainer.train_chunk(runner, TINY.hp)
    return trainer, runner, metrics


def test_hgg_trains_and_matches_distinct_visited_states(trained):
    trainer, runner, metrics = trained
    assert trainer.method.name == "hgg" and trainer.method.reward_range == (-1.0, 0.0)
    for name in ("success", "critic_loss", "goal_to_target"):
        assert np.all(np.isfinite(np.asarray(metrics[name]))), name
    assert float(metrics["goal_to_target"][0]) == 0.0  # first iteration: g = g*
    ctx = ProposerContext(cfg=TINY, num_regions=1, threshold=0.5, key_resolution=0.5)
    starts = jax.vmap(trainer.env.achieved_goal)(
        jax.vmap(trainer.env.reset)(jax.random.split(jax.random.PRNGKey(3), 8)))
    tasks = Tasks(targets=starts + 4.0, starts=starts)
    value = lambda obs, goal, anti: -jnp.sum(jnp.abs(goal), axis=-1)  # noqa: E731
    propose = hgg.make_propose(8.0)
    proposal, goal_state, _ = propose(ctx, runner.memory, hgg.init_state(ctx, 2, None), tasks,
                                      None, TINY.hp, 0.5, jnp.bool_(False), value)
    achieved = np.asarray(runner.memory.achieved[0]).reshape(-1, 2)
    found = [np.flatnonzero(np.all(achieved == g, axis=1)) // achieved.shape[0]
             for g in np.asarray(proposal.goals)]
    assert all(len(f) for f in found), "every goal is a visited state of the buffer"
    trajectories = {int(np.flatnonzero(np.all(np.asarray(runner.memory.achieved[0]) == g,
                                              axis=-1).any(axis=1))[0])
                    for g in np.asarray(proposal.goals)}
    assert len(trajectories) == 8, "each env got its own trajectory"
    np.testing.assert_array_equal(proposal.anti_goals, 0.0)
    # The state is the assignment's diagnostics. The pool is the newest min(2·B, N·C) = 16
    # slots of the buffer; valid are those holding an episode that moved.
    memory, size = runner.memory, hgg.pool_size(TINY, 20)
    slots = (int(memory.pointer[0]) - 1 - np.arange(size)) % 20
    achieved = np.asarray(memory.achieved[0])[slots]
    moved = np.linalg.norm(achieved[:, -1] - achieved[:, 0], axis=-1) > hgg.MOVED
    assert float(goal_state.pool_valid) == pytest.approx(
        np.mean(np.asarray(memory.valid[0])[slots] & moved))
    assert int(goal_state.auction_rounds) > 0 and float(goal_state.auction_converged) == 1.0
    # ... logged every iteration as hgg/<name>: iteration k proposes on the 8·(k − 1)
    # episodes stored before it.
    np.testing.assert_allclose(metrics["hgg/pool_valid"], [0.0, 0.5, 1.0], atol=1 / 16)
    np.testing.assert_array_equal(metrics["hgg/auction_converged"], 1.0)


@pytest.mark.parametrize("pool_fill", ["mask", "repeat"])
def test_a_short_pool_is_masked_or_filled_by_repetition(trained, pool_fill):
    """5 real trajectories in the pool of 16 for 8 tasks: `mask` gives 5 tasks a visited state
    and the other 3 g*; `repeat` gives every task a visited state of those 5."""
    trainer, runner, _ = trained
    cfg = dataclasses.replace(TINY, hgg=HGGConfig(pool_fill=pool_fill))
    ctx = ProposerContext(cfg=cfg, num_regions=1, threshold=0.5, key_resolution=0.5)
    memory = runner.memory
    slots = (int(memory.pointer[0]) - 1 - np.arange(hgg.pool_size(cfg, 20))) % 20
    achieved = np.asarray(memory.achieved[0])
    moved = np.linalg.norm(achieved[slots, -1] - achieved[slots, 0], axis=-1) > hgg.MOVED
    keep = slots[moved][:5]
    assert len(keep) == 5
    valid = np.zeros(20, bool)
    valid[keep] = True
    memory = memory.replace(valid=memory.valid.at[0].set(jnp.asarray(valid)))
    starts = jax.vmap(trainer.env.achieved_goal)(
        jax.vmap(trainer.env.reset)(jax.random.split(jax.random.PRNGKey(3), 8)))
    tasks = Tasks(targets=starts + 4.0, starts=starts)
    value = lambda obs, goal, anti: -jnp.sum(jnp.abs(goal), axis=-1)  # noqa: E731
    proposal, state, _ = hgg.make_propose(8.0)(ctx, memory, hgg.init_state(ctx, 2, None), tasks,
                                               None, cfg.hp, 0.5, jnp.bool_(False), value)
    goals, targets = np.asarray(proposal.goals), np.asarray(tasks.targets)
    real_states = achieved[keep].reshape(-1, 2)
    visited = np.array([np.all(real_states == g, axis=1).any() for g in goals])
    if pool_fill == "mask":
        assert visited.sum() == 5
        np.testing.assert_array_equal(goals[~visited], targets[~visited])
    else:
        assert visited.all()
    assert float(state.pool_valid) == pytest.approx(5 / 16)
    assert float(state.auction_converged) == 1.0


@pytest.mark.parametrize("overrides, message", [
    (dict(hgg=HGGConfig(pool_size=4)), r"hgg.pool_size must be in \[num_envs, N·C\] = \[8, 20\]"),
    (dict(method="her", hgg=HGGConfig(pool_size=9)), "read by hgg only"),
])
def test_hgg_config_errors_are_one_line(overrides, message):
    """make_train refuses an HGG setting it cannot run with one line."""
    with pytest.raises(ConfigError, match=message) as err:
        make_train(dataclasses.replace(TINY, **overrides))
    assert "\n" not in str(err.value)


@pytest.mark.slow
def test_hgg_learns_point_nd():
    """Learning, not running: HGG + DDPG reaches the eval goals of point_nd (N = 2).

    256 k env steps (twice RERL's test; about 70 s on 2 CPU cores). Untrained ~0.2; on the
    CPU (seed 0) eval success was 0.48 at 128 k steps (HER at these settings: 0.65), 0.8 at
    192 k and 1.0 at 224 k and 256 k."""
    cfg = dataclasses.replace(
        TINY, num_envs=32, total_env_steps=32 * 100 * 80, region_capacity=32, num_regions=5,
        updates_per_env_step=0.02, batch_size=128, iterations_per_chunk=20,
        eval_episodes_per_goal=2, ddpg=DDPGConfig(actor_hidden=(64, 64), critic_hidden=(64, 64)))
    trainer = make_train(cfg)
    runner = trainer.init(jax.random.PRNGKey(0), cfg.hp)
    before = float(trainer.evaluate(runner, jax.random.PRNGKey(1)).success_rate)
    for _ in range(trainer.num_iterations // cfg.iterations_per_chunk):
        runner, _ = trainer.train_chunk(runner, cfg.hp)
    after = float(trainer.evaluate(runner, jax.random.PRNGKey(1)).success_rate)
    assert before < 0.5
    assert after >= 0.8, (before, after)


def test_match_costs_with_path_lengths_equal_a_loop_on_point_maze():
    """hgg.goal_distance = geodesic: the cost's distance to g* is point_maze's path length (the
    start gap stays Euclidean); a target in the top corridor prefers the left corridor's end
    to the start pocket's top wall, which the Euclidean cost prefers."""
    table = envs.make("point_maze").geodesic_table()
    f32 = np.float32
    rng = np.random.default_rng(3)
    achieved = f32(np.stack([[[0.0, 0.0], [0.0, 0.8]], [[-4.0, -4.0], [-4.0, 1.0]]]))  # (2, 2, 2)
    starts, targets = f32(np.zeros((2, 2))), f32([[0.0, 4.0], [2.0, 4.0]])
    values = f32(rng.normal(size=(2, 2)) * 0.1)
    ok = np.ones((2, 2), bool)
    cost, best_t = hgg.match_costs(starts, targets, achieved[:, 0], achieved, ok, ok[:, 0],
                                   values, 3.0, target_distance=table.distance)
    for i in range(2):
        for j in range(2):
            res = [float(table.distance(jnp.asarray(targets[i]), jnp.asarray(achieved[j, t])))
                   - values[j, t] for t in range(2)]
            np.testing.assert_allclose(cost[i, j], min(res) + 3.0 * np.linalg.norm(
                starts[i] - achieved[j, 0]), rtol=1e-5)
            assert int(best_t[i, j]) == int(np.argmin(res))
    straight, _ = hgg.match_costs(starts, targets, achieved[:, 0], achieved, ok, ok[:, 0],
                                  values, 0.0)
    path, _ = hgg.match_costs(starts, targets, achieved[:, 0], achieved, ok, ok[:, 0], values,
                              0.0, target_distance=table.distance)
    assert np.all(np.argmin(np.asarray(straight), axis=1) == 0)  # the pocket's wall
    assert np.all(np.argmin(np.asarray(path), axis=1) == 1)  # the corridor's end


def test_hgg_geodesic_diameter_is_measured_along_the_maze():
    cfg = dataclasses.replace(TINY, env="point_maze", hgg=HGGConfig(goal_distance="geodesic"))
    env = envs.make("point_maze")
    straight = hgg.estimate_diameter(env, num_resets=200)
    path = hgg.estimate_diameter(env, num_resets=200, distance=env.geodesic_table().distance)
    assert 20.0 < path and straight < 10.0  # far corners: ≈ 20+ round the walls, ≤ 7.1 across
    assert hgg.configure(methods.get("hgg"), cfg).propose is not None
    with pytest.raises(ConfigError, match="hgg.goal_distance must be euclidean or geodesic"):
        HGGConfig(goal_distance="graph")


def _run_bench(script, *args):
    """Run experiments/bench/<script> with args in a subprocess; its completed process."""
    import subprocess  # noqa: PLC0415
    import sys  # noqa: PLC0415
    from pathlib import Path  # noqa: PLC0415

    bench = Path(__file__).resolve().parents[1] / "experiments" / "bench" / script
    done = subprocess.run([sys.executable, str(bench), *args], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    return done


def test_assignment_bench_is_exact_on_its_cases():
    """experiments/bench/assignment.py (issue 15's timing): on every one of its cost structures
    the exact auction's total equals scipy's and converges."""
    done = _run_bench("assignment.py", "--tasks", "16", "--pool", "64", "--repeats", "1",
                      "--rel-eps", "1e-6")
    rows = [line.split(" | ") for line in done.stdout.splitlines() if "this tree" in line]
    assert len(rows) == 6
    for row in rows:
        assert row[5] == "+0.0e+00" and row[6].startswith("True"), row


def test_kernels_bench_hgg_only_matches_scipy():
    """experiments/bench/kernels.py --hgg-only (the GPU plan's first step, so a broken bench
    does not spend device time): the exact row's total is scipy's, every row converges."""
    import re  # noqa: PLC0415

    done = _run_bench("kernels.py", "--hgg-only", "--tasks", "16", "--pool", "32", "--steps",
                      "10", "--repeats", "1", "--rel-eps", "1e-6,1e-2", "--rounds-per-check",
                      "1,4")
    totals = {line.split(" | ")[0].lstrip("| "): float(re.search(r"total ([\d.]+)", line)[1])
              for line in done.stdout.splitlines() if line.startswith("|") and "total" in line}
    assert len(totals) == 5, done.stdout  # scipy + 2 rel_eps × 2 rounds per check
    scipy_total = totals.pop("scipy linear_sum_assignment (host, reference)")
    for name, total in totals.items():
        if "exact" in name:
            assert total == pytest.approx(scipy_total, rel=1e-5), name
        else:
            assert scipy_total <= total + 1e-4, name
    assert done.stdout.count("converged True") == 4 * 2  # each row printed twice (as it goes)
