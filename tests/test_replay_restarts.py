"""Off-policy restarts (TrainConfig.restart_on_terminal, docs/ALGORITHM.md §8a): the memory's
sampler over every life of a restarted episode against a Python loop, and the DDPG trainer on a
free ant that falls on every step."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rerl_jax import goals, memory
from rerl_jax.config import ConfigError, DDPGConfig, TrainConfig
from rerl_jax.train import make_train
from rerl_jax.types import Trajectory

C, T, O, A, G = 4, 8, 3, 2, 2
GAMMA, DELTA = 0.9, 0.5
# Per slot: the transitions that end in a fall followed by a restart, and (without restarts)
# the first done state. Slot 0 falls twice, slot 1 never, slot 2 falls once without a restart
# (the episode ends there: today's rule), slot 3 falls on its last step.
RESTARTS = [[1, 4], [], [], [T - 1]]
DONE_AT = [2, None, 3, T]


def _restarted_trajectories(rng):
    num = len(RESTARTS)
    obs = rng.normal(size=(num, T + 1, O)).astype(np.float32)
    obs[..., 0] = np.arange(num)[:, None]
    obs[..., 1] = np.arange(T + 1)[None]
    done = np.zeros((num, T + 1), np.float32)
    restarted = np.zeros((num, T), bool)
    for i, (falls, k) in enumerate(zip(RESTARTS, DONE_AT, strict=True)):
        restarted[i, falls] = True
        if k is not None:
            done[i, k:] = 1.0  # the latch: from the first fall's state on
    # Achieved goals on a coarse grid, so that sparse rewards are sometimes successes.
    achieved = rng.integers(-1, 2, size=(num, T + 1, G)).astype(np.float32)
    f32 = lambda x: np.asarray(x, np.float32)  # noqa: E731
    return Trajectory(
        obs=obs, actions=f32(rng.normal(size=(num, T, A))), achieved=achieved,
        goal=f32(rng.integers(-1, 2, size=(num, G))), anti_goal=f32(rng.normal(size=(num, G))),
        target=f32(rng.normal(size=(num, G))), start=achieved[:, 0],
        bootstrap_value=f32(rng.normal(size=num)), done=done, restarted=restarted)


def _replayable(i):
    """The transitions slot i's samples may be: every one once the env restarted, else the
    live prefix."""
    if RESTARTS[i]:
        return T
    return T if DONE_AT[i] is None else DONE_AT[i]


def _life_end(i, t):
    """The last transition of t's life: the next fall at or after t, else the last replayable."""
    falls = sorted(RESTARTS[i] + ([DONE_AT[i] - 1] if DONE_AT[i] and not RESTARTS[i] else []))
    return next((k for k in falls if k >= t), _replayable(i) - 1)


def _is_terminal(i, s):
    return s in RESTARTS[i] or (not RESTARTS[i] and DONE_AT[i] is not None
                                and s == DONE_AT[i] - 1)


def test_replay_steps_and_life_ends():
    traj = _restarted_trajectories(np.random.default_rng(0))
    length, terminal = memory.replay_steps(traj.done, traj.restarted)
    np.testing.assert_array_equal(length, [_replayable(i) for i in range(len(RESTARTS))])
    for i in range(len(RESTARTS)):
        np.testing.assert_array_equal(terminal[i], [_is_terminal(i, s) for s in range(T)])
        t = jnp.arange(_replayable(i))
        ends = memory.life_ends(t, jnp.broadcast_to(terminal[i], (len(t), T)),
                                jnp.full(len(t), length[i]))
        np.testing.assert_array_equal(ends, [_life_end(i, int(s)) for s in t])


@pytest.mark.parametrize("n_step", [1, 3])
def test_sampling_every_life_against_a_python_loop(n_step):
    rng = np.random.default_rng(1)
    traj = _restarted_trajectories(rng)
    num = len(RESTARTS)
    mem = memory.RegionMemory.create(1, C, T, O, A, G)
    mem = memory.insert(mem, traj, jnp.zeros(num, jnp.int32), gamma=GAMMA, threshold=DELTA,
                        reward_fn=goals.sparse_reward)
    np.testing.assert_array_equal(np.asarray(mem.restarted[0]), traj.restarted)
    batch = 4000
    tx = jax.tree.map(np.asarray, jax.jit(functools.partial(
        memory.sample, batch_size=batch, threshold=DELTA, gamma=GAMMA, n_step=n_step,
        reward_fn=goals.sparse_reward))(
        mem, jax.random.PRNGKey(3), region_weights=jnp.ones(1), her_prob=0.5))
    i, t = tx.obs[:, 0].astype(int), tx.obs[:, 1].astype(int)
    # Every replayable transition is drawn, uniformly over the region's; no other one.
    seen = {(a, b) for a, b in zip(i, t, strict=True)}
    want = {(a, b) for a in range(num) for b in range(_replayable(a))}
    assert seen == want
    counts = np.array([np.sum((i == a) & (t == b)) for a, b in sorted(want)])
    assert counts.min() > 0.5 * batch / len(want) and counts.max() < 1.5 * batch / len(want)
    fail = GAMMA * -1.0 / (1 - GAMMA)  # HER's floor forever after a fall
    for k in range(batch):
        end = _life_end(i[k], t[k])
        if tx.relabelled[k]:  # HER's future goals come from t's own life
            future = [s for s in range(t[k] + 1, end + 2)
                      if np.all(traj.achieved[i[k], s] == tx.goal[k])]
            assert future, (i[k], t[k], end)
        else:
            np.testing.assert_array_equal(tx.goal[k], traj.goal[i[k]])
        first_life = DONE_AT[i[k]] is None or t[k] < DONE_AT[i[k]]
        assert tx.episodic_mask[k] == float(first_life and not tx.relabelled[k])
        reward, power, discount = 0.0, 1.0, None
        for s in range(t[k], min(t[k] + n_step, end + 1)):  # a Python loop over the span
            a = traj.achieved[i[k], s + 1]
            reward += power * (0.0 if np.linalg.norm(a - tx.goal[k]) <= DELTA else -1.0)
            last = s
            if _is_terminal(i[k], s):
                reward += power * fail
                discount = 0.0
                break
            power *= GAMMA
        if discount is None:
            discount = GAMMA ** (last - t[k])
        np.testing.assert_allclose(tx.reward[k], reward, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(tx.discount[k], discount, rtol=1e-5, atol=1e-7)
        assert tx.next_obs[k, 1] == last + 1


def test_stored_weights_count_every_life():
    traj = _restarted_trajectories(np.random.default_rng(2))
    mem = memory.RegionMemory.create(2, C, T, O, A, G)
    mem = memory.insert(mem, traj, jnp.array([0, 0, 1, 1]), gamma=GAMMA, threshold=DELTA)
    np.testing.assert_allclose(memory.replay_weights(mem, jnp.zeros(4, jnp.int32), "stored"),
                               [_replayable(0) + _replayable(1), _replayable(2) + _replayable(3)])


def _falling_ant(method="her", **overrides) -> TrainConfig:
    # A torso height range no ant is in: every step ends in a fall.
    kwargs = dict(
        env="free_ant", method=method, num_envs=4, num_regions=2, total_env_steps=4 * 20 * 2,
        region_capacity=20, top_z=2, iterations_per_chunk=2, batch_size=16,
        updates_per_env_step=0.05, restart_on_terminal=True,
        ddpg=DDPGConfig(actor_hidden=(16,), critic_hidden=(16,)),
        env_kwargs=("episode_length=20", "healthy_z_min=4.0", "healthy_z_max=5.0"))
    kwargs.update(overrides)
    return TrainConfig(**kwargs)


@pytest.mark.parametrize("update_period", [0, 10])
def test_ddpg_restarts_store_every_life(update_period):
    cfg = _falling_ant(update_period=update_period)
    trainer = make_train(cfg)
    runner = trainer.init(jax.random.PRNGKey(0), cfg.hp)
    runner, metrics = trainer.train_chunk(runner, cfg.hp)
    metrics = jax.tree.map(np.asarray, metrics)
    np.testing.assert_allclose(metrics["restarts"], 20.0)  # a fall on every step
    # The first life ends at the first step (the memory's done, Eq. 12's values) ...
    np.testing.assert_allclose(metrics["terminated"], 1.0)
    np.testing.assert_allclose(metrics["done_fraction"], 19 / 20)
    stored = jax.tree.map(np.asarray, runner.memory)
    assert stored.restarted[stored.valid].all()
    # ... and every one of the T transitions is replayed, as its own one-step life.
    length, _ = memory.replay_steps(stored.done, stored.restarted)
    np.testing.assert_array_equal(np.asarray(length)[stored.valid], 20)
    assert np.all(np.isfinite(metrics["critic_loss"][1:]))


def test_restarts_change_nothing_where_no_env_falls():
    """With a torso range every ant stays in, restarts never fire: the same episode is stored
    (to float rounding: the two programs compile apart) and every step is live."""
    env_kwargs = ("episode_length=20", "healthy_z_min=0.0", "healthy_z_max=5.0")
    results = []
    for restart in (False, True):
        cfg = _falling_ant(restart_on_terminal=restart, env_kwargs=env_kwargs,
                           iterations_per_chunk=1, total_env_steps=4 * 20)
        trainer = make_train(cfg)
        runner = trainer.init(jax.random.PRNGKey(0), cfg.hp)
        runner, metrics = trainer.train_chunk(runner, cfg.hp)
        results.append((jax.tree.map(np.asarray, runner.memory), metrics))
    (a, ma), (b, mb) = results
    for field in ("obs", "actions", "achieved", "returns"):
        np.testing.assert_allclose(getattr(a, field), getattr(b, field), rtol=1e-4, atol=1e-5)
    np.testing.assert_array_equal(a.done, b.done)
    assert not a.done.any() and not b.restarted.any()
    np.testing.assert_array_equal(mb["restarts"], 0.0)
    np.testing.assert_allclose(ma["final_distance"], mb["final_distance"], rtol=1e-4)


@pytest.mark.parametrize("overrides, message", [
    (dict(method="rerl_ppo"), "ppo.restart_on_terminal"),
    (dict(env="point_maze", env_kwargs=()), "terminates"),
    (dict(proposal_groups=2, method="rerl"), "proposal_groups"),
])
def test_restart_config_errors(overrides, message):
    with pytest.raises(ConfigError, match=message):
        make_train(_falling_ant(**overrides))
