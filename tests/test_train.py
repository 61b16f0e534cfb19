"""Trainer tests on the point envs (CPU): compile once, smoke per method, rollout vs a Python
loop, and learning on point_nd (N = 2)."""

import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rerl_jax import methods
from rerl_jax.config import DDPGConfig, TrainConfig
from rerl_jax.rollout import reset_envs, run_episode
from rerl_jax.train import make_train

TINY = TrainConfig(
    env="point_nd", method="rerl", num_envs=8, total_env_steps=8 * 100 * 4, region_capacity=6,
    top_z=3, updates_per_env_step=0.004, batch_size=16, iterations_per_chunk=2,
    ddpg=DDPGConfig(actor_hidden=(16,), critic_hidden=(16,)),
)


def _finite(tree):
    return all(bool(np.all(np.isfinite(np.asarray(x)))) for x in jax.tree.leaves(tree))


@pytest.fixture(scope="module")
def tiny_rerl():
    trainer = make_train(TINY)
    runner = trainer.init(jax.random.PRNGKey(0), TINY.hp)
    return trainer, runner


def test_train_chunk_compiles_once_and_keeps_shapes(tiny_rerl):
    trainer, runner = tiny_rerl
    shapes = jax.tree.map(jnp.shape, runner)
    train_chunk = jax.jit(chex.assert_max_traces(trainer.train_chunk_fn, n=1))
    for _ in range(2):  # a second trace would raise
        runner, metrics = train_chunk(runner, TINY.hp)
    assert jax.tree.map(jnp.shape, runner) == shapes
    assert int(runner.iteration) == 2 * TINY.iterations_per_chunk
    for name, values in metrics.items():
        assert values.shape == (TINY.iterations_per_chunk,), name
    # Every region was seeded in the first iteration (env e -> region e mod N).
    assert bool(jnp.all(runner.memory.valid.any(axis=1)))


@pytest.mark.parametrize(
    "overrides",
    [dict(method="rerl", goal_mode="per_region"), dict(method="rerl", goal_mode="per_env"),
     dict(method="her"), dict(method="rerl", env="point_maze", num_envs=6, num_regions=3)],
    ids=["rerl-per_region", "rerl-per_env", "her", "rerl-point_maze"],
)
def test_smoke_per_method(overrides):
    cfg = dataclasses.replace(TINY, **overrides)
    trainer = make_train(cfg)
    runner = trainer.init(jax.random.PRNGKey(1), cfg.hp)
    runner, metrics = trainer.train_chunk(runner, cfg.hp)
    region_metrics = {k: v for k, v in metrics.items() if not k.startswith("region")}
    assert _finite(region_metrics), region_metrics
    assert _finite(runner.learner)
    result = trainer.evaluate(runner, jax.random.PRNGKey(2))
    assert result.success_per_goal.shape == (trainer.env.eval_goals().shape[0],)
    assert 0.0 <= float(result.success_rate) <= 1.0
    expected_regions = 1 if cfg.method == "her" else cfg.num_regions
    assert runner.memory.valid.shape[0] == expected_regions


def test_budget_is_rounded_up_to_whole_chunks():
    cfg = dataclasses.replace(TINY, total_env_steps=8 * 100 * 3, iterations_per_chunk=2)
    assert make_train(cfg).num_iterations == 4
    cfg = dataclasses.replace(TINY, total_env_steps=8 * 100 * 3 + 1, iterations_per_chunk=1)
    assert make_train(cfg).num_iterations == 4


def test_her_uses_target_goals_and_no_anti_goal():
    cfg = dataclasses.replace(TINY, method="her")
    ctx_tasks = methods.Tasks(targets=jnp.ones((4, 2)), starts=jnp.zeros((4, 2)))
    proposal, _, _ = methods.get("her").propose(None, None, None, ctx_tasks, None, cfg.hp, 0.0,
                                                jnp.bool_(False), None)
    np.testing.assert_array_equal(proposal.goals, ctx_tasks.targets)
    np.testing.assert_array_equal(proposal.anti_goals, 0.0)
    np.testing.assert_array_equal(proposal.region_ids, 0)
    assert methods.get("her").eval_anti_goal == "zero"  # evaluated as trained: ḡ = 0


def test_rollout_scan_equals_python_loop(tiny_rerl):
    trainer, _ = tiny_rerl
    env = trainer.env
    weights = jax.random.normal(jax.random.PRNGKey(3), (env.observation_size + 4,
                                                        env.action_size))

    def policy(obs, goals, anti_goals, key):
        noise = 0.3 * jax.random.normal(key, (obs.shape[0], env.action_size))
        return jnp.tanh(jnp.concatenate([obs, goals, anti_goals], -1) @ weights + noise)

    state = jax.jit(lambda key: reset_envs(env, key, 3))(jax.random.PRNGKey(4))
    goals = jax.random.uniform(jax.random.PRNGKey(5), (3, 2), minval=-1, maxval=1)
    anti = state.info["start"]
    key = jax.random.PRNGKey(6)
    episode = jax.jit(lambda s, k: run_episode(env, s, goals, anti, policy, k))(state, key)

    step = jax.jit(jax.vmap(env.step))
    loop_state, obs, achieved = state, [state.obs], [jax.vmap(env.achieved_goal)(state)]
    for step_key in jax.random.split(key, env.episode_length):
        loop_state = step(loop_state, policy(loop_state.obs, goals, anti, step_key))
        obs.append(loop_state.obs)
        achieved.append(jax.vmap(env.achieved_goal)(loop_state))
    np.testing.assert_allclose(episode.trajectory.obs, np.stack(obs, 1), atol=1e-4)
    np.testing.assert_allclose(episode.trajectory.achieved, np.stack(achieved, 1), atol=1e-4)
    dist = np.linalg.norm(np.stack(achieved, 1)[:, 1:] - np.asarray(state.info["target"])[:, None],
                          axis=-1)
    np.testing.assert_array_equal(episode.success, (dist <= env.goal_threshold).any(1))


@pytest.mark.slow
def test_rerl_learns_point_nd():
    """Learning, not running: RERL + DDPG reaches the eval goals of point_nd (N = 2).

    128 k env steps, about a minute on 2 CPU cores. An untrained policy succeeds on ~1/4 of
    the eval goals (those near the start); trained, 5 seeds reached 0.9–1.0 at this budget.
    """
    cfg = dataclasses.replace(
        TINY, num_envs=32, total_env_steps=32 * 100 * 40, region_capacity=32, top_z=10,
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
