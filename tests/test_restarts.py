"""Restarts within an episode (PPOConfig.restart_on_terminal, docs/ALGORITHM.md §14):
`rollout.unroll(restart=...)` against a Python loop on a toy env that terminates, and the
PPO trainer on a free ant that is unhealthy from its first step."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import State

from rerl_jax import rollout
from rerl_jax.config import PPOConfig, TrainConfig
from rerl_jax.train import make_train


class _LineEnv:
    """x' = x + a on a line; the env is unhealthy (done latches, physics frozen) once |x| > 1."""

    goal_threshold = 0.1

    def step(self, state: State, action):
        x = jnp.where(state.done > 0, state.pipeline_state, state.pipeline_state + action[0])
        done = jnp.maximum(state.done, (jnp.abs(x) > 1.0).astype(jnp.float32))
        return state.replace(pipeline_state=x, obs=x[None], done=done)

    def achieved_goal(self, state: State):
        return state.pipeline_state[None]


def _line_states(x):
    x = jnp.asarray(x, jnp.float32)
    zeros = jnp.zeros_like(x)
    return State(pipeline_state=x, obs=x[:, None], reward=zeros, done=zeros, metrics={},
                 info={})


@pytest.mark.parametrize("with_restart", [True, False])
def test_unroll_restarts_against_a_python_loop(with_restart):
    env, num_envs, length = _LineEnv(), 6, 40
    start = _line_states(np.linspace(-0.5, 0.5, num_envs))
    goals = jnp.zeros((num_envs, 1))

    def policy(obs, goals, anti_goals, key):
        return 0.4 * jax.random.normal(key, obs.shape), ()

    _, steps = rollout.unroll(env, start, goals, goals, policy, jax.random.PRNGKey(3), length,
                              restart=start if with_restart else None)
    keys = jax.random.split(jax.random.PRNGKey(3), length)
    x, latched = np.asarray(start.pipeline_state).copy(), np.zeros(num_envs)
    for t in range(length):  # the reference: one env at a time, plain numpy
        actions = np.asarray(policy(jnp.asarray(x)[:, None], goals, goals, keys[t])[0])[:, 0]
        np.testing.assert_allclose(np.asarray(steps.obs[t, :, 0]), x, atol=1e-6)
        for b in range(num_envs):
            frozen = not with_restart and latched[b] > 0
            new = x[b] if frozen else x[b] + actions[b]
            terminal = abs(new) > 1.0 and not frozen
            assert float(steps.achieved[t, b, 0]) == pytest.approx(new, abs=1e-6)
            latched[b] = max(latched[b], float(terminal or frozen))
            if with_restart:
                assert bool(steps.restarted[t, b]) == terminal
                new = float(start.pipeline_state[b]) if terminal else new
            x[b] = new
        np.testing.assert_array_equal(np.asarray(steps.done[t]), latched)
    assert latched.sum() >= 2  # the case tests something: several envs terminated
    if with_restart:
        assert int(steps.restarted.sum()) > latched.sum()  # and some more than once
    else:
        assert steps.restarted is None


def test_unroll_goes_on_latching_from_the_given_done():
    env, start = _LineEnv(), _line_states([0.0, 0.0])
    goals = jnp.zeros((2, 1))
    zero = lambda obs, g, a, key: (jnp.zeros_like(obs), ())  # noqa: E731
    _, steps = rollout.unroll(env, start, goals, goals, zero, jax.random.PRNGKey(0), 3,
                              restart=start, latched=jnp.array([1.0, 0.0]))
    np.testing.assert_array_equal(np.asarray(steps.done), [[1.0, 0.0]] * 3)
    assert not bool(steps.restarted.any())


def _free_ant(restart: bool, z_range=(4.0, 5.0)) -> TrainConfig:
    # The default z_range is a torso height range no ant is in: every step ends in a terminal.
    ppo = PPOConfig(policy_hidden=(16,), value_hidden=(16,), unroll_length=5,
                    unrolls_per_update=2, num_minibatches=2, num_updates_per_batch=1,
                    restart_on_terminal=restart)
    return TrainConfig(
        env="free_ant", method="rerl_ppo", num_envs=4, num_regions=2, total_env_steps=4 * 20 * 2,
        region_capacity=8, top_z=2, iterations_per_chunk=1, ppo=ppo,
        env_kwargs=("episode_length=20", f"healthy_z_min={z_range[0]}",
                    f"healthy_z_max={z_range[1]}"))


def test_ppo_restarts_keep_every_step_in_the_batch_and_the_memory_the_first_life():
    cfg = _free_ant(restart=True)
    trainer = make_train(cfg)
    runner = trainer.init(jax.random.PRNGKey(0), cfg.hp)
    _, metrics = trainer.train_chunk(runner, cfg.hp)
    metrics = jax.tree.map(np.asarray, metrics)
    # Every step of every env ends a life: 20 restarts per env per episode, and PPO learns on
    # every step (without restarts it would learn on the first step of 20: the rest are masked).
    np.testing.assert_allclose(metrics["restarts"], 20.0)
    np.testing.assert_allclose(metrics["live_fraction"], 1.0)
    # The memory's episode is the first life: it ends at the first step.
    np.testing.assert_allclose(metrics["terminated"], 1.0)
    np.testing.assert_allclose(metrics["done_fraction"], 19 / 20)
    assert np.all(np.isfinite(metrics["approx_kl"]))



def test_the_stored_episode_stays_done_across_update_periods():
    """The latch is carried from one update period to the next: a restarted life that is
    healthy when a period begins must not turn the stored episode live again. A narrow torso
    height range (the reset's z is 0.55; actions move it by a few hundredths a step) makes
    lives a few steps long, healthy or not at the period boundary (step 10 of 20)."""
    cfg = _free_ant(restart=True, z_range=(0.53, 0.58))
    trainer = make_train(cfg)
    runner = trainer.init(jax.random.PRNGKey(1), cfg.hp)
    runner, metrics = trainer.train_chunk(runner, cfg.hp)
    memory = jax.tree.map(np.asarray, runner.memory)
    done = memory.done[memory.valid]  # (stored episodes, T+1)
    assert float(metrics["restarts"][0]) > 1.0  # lives were short: the case tests something
    assert done[:, -1].all()  # every stored episode ended in a terminal ...
    assert (np.diff(done.astype(int), axis=1) >= 0).all()  # ... and stayed done after it
    # The final distance is the first life's, at its terminal (achieved frozen there before
    # restarts): the eval of a restarted life must not leak into the training metric.
    first = done.argmax(axis=1)
    achieved = memory.achieved[memory.valid]
    target = memory.target[memory.valid]
    at_terminal = np.linalg.norm(achieved[np.arange(len(first)), first] - target, axis=-1)
    np.testing.assert_allclose(float(metrics["final_distance"][0]), at_terminal.mean(),
                               rtol=1e-5)


@pytest.mark.parametrize("with_restart", [True, False])
def test_retarget_is_per_life_with_restarts(with_restart):
    """`unroll(retarget=...)`: an env acts on the retarget once it has reached g. With restarts
    a new life starts on g again: x = 0.3, 0.6 (g reached), 0.9, 1.2 (fall: back to 0), ..."""
    env, start = _LineEnv(), _line_states([0.0])
    goals, retarget = jnp.full((1, 1), 0.6), jnp.full((1, 1), -5.0)
    step = lambda obs, g, a, key: (jnp.full_like(obs, 0.3), ())  # noqa: E731
    _, steps = rollout.unroll(env, start, goals, goals, step, jax.random.PRNGKey(0), 8,
                              retarget=retarget, restart=start if with_restart else None)
    want = ([0, 1, 1, 0, 0, 1, 1, 0] if with_restart else [0, 1, 1, 1, 1, 1, 1, 1])
    np.testing.assert_array_equal(np.asarray(steps.reached[:, 0]), np.asarray(want, bool))
