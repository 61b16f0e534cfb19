"""Terminals (an env's latched done) in the memory, TD3 against a hand-computed reference, the
interleaved update cadence, goal statistics from trained goals, the learner override, and
pinned metrics of today's methods (behaviour kept while the trainer changes)."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rerl_jax import goals, memory
from rerl_jax.agents import ddpg, td3
from rerl_jax.config import (
    ConfigError,
    DDPGConfig,
    DDPGHParams,
    HParams,
    PPOConfig,
    TD3Config,
    TD3HParams,
    TrainConfig,
)
from rerl_jax.train import make_train
from rerl_jax.types import Trajectory, Transition

N, C, T, O, A, G = 2, 3, 6, 3, 2, 2
GAMMA, DELTA = 0.9, 0.5


def _trajectories(rng, num, terminal_at):
    """`num` trajectories; trajectory i's s_{terminal_at[i]} is its first done state (None:
    never done). obs[..., 0] = id, obs[..., 1] = t, to read samples back."""
    obs = rng.normal(size=(num, T + 1, O)).astype(np.float32)
    obs[..., 0] = np.arange(num)[:, None]
    obs[..., 1] = np.arange(T + 1)[None]
    done = np.zeros((num, T + 1), np.float32)
    for i, k in enumerate(terminal_at):
        if k is not None:
            done[i, k:] = 1.0
    f32 = lambda x: np.asarray(x, np.float32)  # noqa: E731
    achieved = rng.normal(size=(num, T + 1, G))
    return Trajectory(
        obs=obs, actions=f32(rng.normal(size=(num, T, A))), achieved=f32(achieved),
        goal=f32(rng.normal(size=(num, G))), anti_goal=f32(rng.normal(size=(num, G))),
        target=f32(rng.normal(size=(num, G))), start=f32(achieved[:, 0]),
        bootstrap_value=f32(rng.normal(size=num) * 3), done=done)


def _ref_reward(a, g, b, threshold=DELTA):
    d = np.linalg.norm(a - g)
    return 1.0 if d <= threshold else min(0.0, -d + np.linalg.norm(a - b))


def _ref_fail(a, g, b, terminal_value, penalty=0.0):
    """r_fail by hand: 'floor' −‖g − ḡ‖ (Eq. 2 at φ = ḡ), 'state' Eq. 2 at φ = a, never a
    success; minus the terminal penalty."""
    if terminal_value == "floor":
        return -float(np.linalg.norm(np.float64(g) - b)) - penalty
    return _ref_reward(a, g, b, threshold=-1.0) - penalty


def _ref_returns(traj, i, terminal_value="floor", penalty=0.0):
    """Python loop: returns cut at the terminal with V_fail = r_fail/(1 − γ)."""
    done = traj.done[i]
    future = float(traj.bootstrap_value[i])
    out = np.zeros(T)
    for t in reversed(range(T)):
        a = np.float64(traj.achieved[i, t + 1])
        r = _ref_reward(a, traj.goal[i], traj.anti_goal[i])
        if done[t] == 0 and done[t + 1] > 0:  # terminal transition
            fail = _ref_fail(a, traj.goal[i], traj.anti_goal[i], terminal_value,
                             penalty) / (1 - GAMMA)
            future = r + GAMMA * fail
        else:
            future = r + GAMMA * future
        out[t] = future
    return out


def test_live_steps_of_a_latched_done():
    done = jnp.array([[0, 0, 0, 1, 1], [0, 0, 0, 0, 0], [0, 1, 1, 1, 1]], jnp.float32)
    live, terminal = memory.live_steps(done)
    np.testing.assert_array_equal(live, [[1, 1, 1, 0], [1, 1, 1, 1], [1, 0, 0, 0]])
    np.testing.assert_array_equal(terminal, [[0, 0, 1, 0], [0, 0, 0, 0], [1, 0, 0, 0]])


@pytest.mark.parametrize("reward_fn", [goals.intrinsic_reward, goals.shifted_intrinsic_reward,
                                       goals.sparse_reward])
def test_the_floor_is_below_every_reward_so_a_terminal_never_pays(reward_fn):
    """r_fail 'floor' ≤ r(φ, g, ḡ) for every φ (Eq. 2 by the triangle inequality); 'state' is
    above the floor wherever the agent fell nearer g than ḡ is: a flip that keeps it."""
    key = jax.random.split(jax.random.PRNGKey(7), 3)
    a, g, b = (3.0 * jax.random.normal(k, (4000, G)) for k in key)
    fail = lambda at: jax.vmap(memory.failure_reward, in_axes=(0, 0, 0, None, None))(  # noqa
        a, g, b, reward_fn, at)
    floor, state = np.asarray(fail("floor")), np.asarray(fail("state"))
    for threshold in (DELTA, 2.0):
        r = np.asarray(jax.vmap(reward_fn, in_axes=(0, 0, 0, None))(a, g, b, threshold))
        assert np.all(r >= floor - 1e-5)
    assert np.all(state >= floor - 1e-5)
    if reward_fn is not goals.sparse_reward:
        assert np.mean(state > floor + 1e-3) > 0.5  # what 'state' pays for flipping
    else:
        np.testing.assert_array_equal(state, floor)  # HER: the same −1 either way
    with pytest.raises(ValueError, match="terminal_value='stay' unknown; use floor or state"):
        memory.failure_reward(a[0], g[0], b[0], reward_fn, "stay")


@pytest.mark.parametrize("terminal_value, penalty", [("floor", 0.0), ("state", 0.0),
                                                     ("floor", 2.5)])
def test_insert_cuts_returns_at_the_terminal_and_masks_values(terminal_value, penalty):
    rng = np.random.default_rng(0)
    traj = _trajectories(rng, 4, terminal_at=[3, None, 1, 6])
    mem = memory.RegionMemory.create(N, C, T, O, A, G)
    mem = jax.jit(functools.partial(memory.insert, gamma=GAMMA, threshold=DELTA,
                                    terminal_value=terminal_value,
                                    terminal_penalty=penalty))(
        mem, traj, jnp.array([0, 0, 1, 1]))
    slots = {0: (0, 0), 1: (0, 1), 2: (1, 0), 3: (1, 1)}
    for i, (n, c) in slots.items():
        live = traj.done[i, :-1] == 0
        np.testing.assert_allclose(mem.returns[n, c][live],
                                   _ref_returns(traj, i, terminal_value, penalty)[live],
                                   rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(mem.done[n, c], traj.done[i] > 0)
        # No value after the terminal; live steps' values are at least their own return.
        np.testing.assert_array_equal(np.asarray(mem.values[n, c])[~live], 0.0)
        assert np.all(mem.values[n, c][live] >= mem.returns[n, c][live] - 1e-5)
    # Eq. 5's region maximum ignores the dead steps (their 0 would beat negative returns).
    max_values, _ = memory.region_max_values(mem)
    for n in range(N):
        live_values = [mem.values[n, c][traj.done[i, :-1] == 0]
                       for i, (m, c) in slots.items() if m == n]
        np.testing.assert_allclose(max_values[n], max(v.max() for v in live_values), rtol=1e-6)


@pytest.mark.parametrize("penalty", [0.0, 1.5])
def test_sample_stays_before_the_terminal_with_pessimistic_targets(penalty):
    rng = np.random.default_rng(1)
    traj = _trajectories(rng, 3, terminal_at=[2, 4, None])
    mem = memory.RegionMemory.create(1, C, T, O, A, G)
    mem = memory.insert(mem, traj, jnp.zeros(3, jnp.int32), gamma=GAMMA, threshold=DELTA,
                        reward_fn=goals.sparse_reward)
    batch = 3000
    tx = jax.tree.map(np.asarray, jax.jit(functools.partial(
        memory.sample, batch_size=batch, threshold=DELTA, reward_fn=goals.sparse_reward,
        gamma=GAMMA, terminal_penalty=penalty))(
        mem, jax.random.PRNGKey(0), region_weights=jnp.ones(1), her_prob=0.5))
    i, t = tx.obs[:, 0].astype(int), tx.obs[:, 1].astype(int)
    num_live = np.array([2, 4, T])[i]
    assert np.all(t < num_live)  # never a step after the terminal
    assert {(a, b) for a, b in zip(i, t, strict=True)} == {(a, b) for a in range(3) for b in range(
        [2, 4, T][a])}  # every live step is drawn
    # Slots ∝ their live steps (2 : 4 : 6): every live transition equally likely.
    np.testing.assert_allclose(np.bincount(i, minlength=3) / batch, [2 / 12, 4 / 12, 6 / 12],
                               atol=0.03)
    terminal = t == num_live - 1
    terminal &= i < 2
    np.testing.assert_array_equal(tx.discount, np.where(terminal, 0.0, 1.0))
    # HER's sparse reward: a terminal transition's target is r − γ(1 + p)/(1 − γ), never above
    # HER's worst return −1/(1 − γ) + 1.
    fail = -GAMMA * (1 + penalty) / (1 - GAMMA)
    success = np.linalg.norm(traj.achieved[i, t + 1] - tx.goal, axis=-1) <= DELTA
    want = np.where(success, 0.0, -1.0) + np.where(terminal, fail, 0.0)
    np.testing.assert_allclose(tx.reward, want, rtol=1e-6)
    # HER futures come from the live part too: t' ≤ the terminal state's index.
    for k in np.flatnonzero(tx.relabelled)[:300]:
        future = np.flatnonzero(np.all(traj.achieved[i[k]] == tx.goal[k], -1))
        assert future.min() > t[k] and future.min() <= num_live[k]


@pytest.mark.parametrize("n_step, terminal_value, penalty",
                         [(2, "floor", 0.0), (4, "floor", 0.0), (4, "state", 0.0),
                          (3, "state", 0.7)])
def test_n_step_targets_against_a_python_loop(n_step, terminal_value, penalty):
    rng = np.random.default_rng(2)
    traj = _trajectories(rng, 3, terminal_at=[3, None, 5])
    mem = memory.RegionMemory.create(1, C, T, O, A, G)
    mem = memory.insert(mem, traj, jnp.zeros(3, jnp.int32), gamma=GAMMA, threshold=DELTA)
    tx = jax.tree.map(np.asarray, jax.jit(functools.partial(
        memory.sample, batch_size=600, threshold=DELTA, gamma=GAMMA, n_step=n_step,
        terminal_value=terminal_value, terminal_penalty=penalty))(
        mem, jax.random.PRNGKey(3), region_weights=jnp.ones(1), her_prob=0.5))
    i, t = tx.obs[:, 0].astype(int), tx.obs[:, 1].astype(int)
    for k in range(600):
        done = traj.done[i[k]]
        reward, power, discount = 0.0, 1.0, None
        for s in range(t[k], t[k] + n_step):  # Python loop over the n steps from t
            a = np.float64(traj.achieved[i[k], s + 1])
            r = _ref_reward(a, tx.goal[k], tx.anti_goal[k])
            if done[s + 1] > 0:  # the terminal: V_fail, no bootstrap
                r += GAMMA * _ref_fail(a, tx.goal[k], tx.anti_goal[k],
                                       terminal_value, penalty) / (1 - GAMMA)
                reward += power * r
                discount, last = 0.0, s
                break
            reward += power * r
            last = s
            if s + 1 == T:  # the episode's end: bootstrap from s_T
                break
            power *= GAMMA
        if discount is None:
            discount = GAMMA ** (last - t[k])
        np.testing.assert_allclose(tx.reward[k], reward, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(tx.discount[k], discount, rtol=1e-5, atol=1e-7)
        np.testing.assert_array_equal(tx.next_obs[k, 1], last + 1)


# ----------------------------------------------------------------------------- TD3

TINY_TD3 = TD3Config(actor_hidden=(4,), critic_hidden=(4,), reward_min=-1.0, reward_max=0.0,
                     input_clip=50.0, policy_delay=2, normalise=False)


def _batch(key, m) -> Transition:
    k = jax.random.split(key, 7)
    return Transition(
        obs=jax.random.normal(k[0], (m, 3)), action=jax.random.uniform(k[1], (m, 2), minval=-1),
        reward=-jax.random.uniform(k[2], (m,)), next_obs=jax.random.normal(k[3], (m, 3)),
        discount=(jax.random.uniform(k[4], (m,)) > 0.3).astype(jnp.float32),
        goal=jax.random.normal(k[5], (m, 2)), anti_goal=jax.random.normal(k[6], (m, 2)),
        episodic_value=jnp.zeros(m), episodic_mask=jnp.zeros(m), relabelled=jnp.zeros(m, bool))


def _np_mlp(params, x, out_tanh=False):
    p = params["params"]["mlp"]
    h = np.maximum(x @ np.asarray(p["hidden_0"]["kernel"]) + np.asarray(p["hidden_0"]["bias"]), 0)
    y = h @ np.asarray(p["out"]["kernel"]) + np.asarray(p["out"]["bias"])
    return np.tanh(y) if out_tanh else y


def test_td3_target_twin_min_smoothing_and_clip():
    hp = HParams(gamma=0.9, td3=TD3HParams(policy_noise=0.3, noise_clip=0.2))
    state = td3.init(jax.random.PRNGKey(0), 3, 2, 2, TINY_TD3, hp)
    batch = _batch(jax.random.PRNGKey(1), 16)
    key = jax.random.PRNGKey(2)
    got = np.asarray(td3.td_target(state, batch, hp, key))
    b = jax.tree.map(np.asarray, batch)
    a_next = _np_mlp(state.target_actor_params, np.concatenate(
        [b.next_obs, b.goal, b.anti_goal], -1), out_tanh=True)
    noise = np.clip(0.3 * np.asarray(jax.random.normal(key, a_next.shape)), -0.2, 0.2)
    a_next = np.clip(a_next + noise, -1, 1)
    x = np.concatenate([b.next_obs, b.goal, b.anti_goal, a_next], -1)
    q = [_np_mlp(jax.tree.map(lambda p, i=i: p[i], state.target_critic_params), x)[:, 0]
         for i in range(2)]
    assert not np.allclose(q[0], q[1])  # two independently initialised critics
    want = np.clip(b.reward + 0.9 * b.discount * np.minimum(q[0], q[1]), -1 / 0.1, 0.0)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    # The value bootstrap is the twin minimum without noise.
    v = td3.value(state, b.obs[0], b.goal[0], b.anti_goal[0])
    a = _np_mlp(state.target_actor_params, np.concatenate([b.obs[0], b.goal[0],
                                                            b.anti_goal[0]]), out_tanh=True)
    xs = np.concatenate([b.obs[0], b.goal[0], b.anti_goal[0], a])
    qs = [_np_mlp(jax.tree.map(lambda p, i=i: p[i], state.target_critic_params), xs)[0]
          for i in range(2)]
    np.testing.assert_allclose(v, min(qs), rtol=1e-5)


def test_td3_critics_regress_to_one_target_and_actor_is_delayed():
    hp = HParams(gamma=0.9, ddpg=DDPGHParams(tau=0.5))
    state = td3.init(jax.random.PRNGKey(0), 3, 2, 2, TINY_TD3, hp)
    batch = _batch(jax.random.PRNGKey(1), 32)
    key = jax.random.PRNGKey(3)
    target = td3.td_target(state, batch, hp, key)
    # The critic loss is Σ_i mean((Q_i − y)²) for the one shared y.
    loss, aux = td3.critic_loss(state.critic_params, state, batch, target, hp)
    b = jax.tree.map(np.asarray, batch)
    x = np.concatenate([b.obs, b.goal, b.anti_goal, b.action], -1)
    q = [_np_mlp(jax.tree.map(lambda p, i=i: p[i], state.critic_params), x)[:, 0]
         for i in range(2)]
    want = sum(np.mean((qi - np.asarray(target)) ** 2) for qi in q)
    np.testing.assert_allclose(loss, want, rtol=1e-5)
    update = jax.jit(td3.update)
    s1, _ = update(state, batch, hp, key)  # step 0: critic, actor and targets move
    s2, _ = update(s1, batch, hp, key)  # step 1: the critic only
    s3, _ = update(s2, batch, hp, key)  # step 2: all again
    moved = lambda a, b: any(not np.allclose(x, y) for x, y in zip(  # noqa: E731
        jax.tree.leaves(a), jax.tree.leaves(b), strict=True))
    assert moved(state.critic_params, s1.critic_params) and moved(s1.critic_params,
                                                                  s2.critic_params)
    assert moved(state.actor_params, s1.actor_params)
    for name in ("actor_params", "actor_opt_state", "target_actor_params",
                 "target_critic_params"):
        for x, y in zip(jax.tree.leaves(getattr(s1, name)), jax.tree.leaves(getattr(s2, name)),
                        strict=True):
            np.testing.assert_array_equal(x, y)
    assert moved(s2.actor_params, s3.actor_params)
    assert moved(s2.target_critic_params, s3.target_critic_params)
    # Polyak on a delayed step: target ← (1 − τ)·target + τ·online.
    for tgt0, online, tgt1 in zip(jax.tree.leaves(state.target_critic_params),
                                  jax.tree.leaves(s1.critic_params),
                                  jax.tree.leaves(s1.target_critic_params), strict=True):
        np.testing.assert_allclose(tgt1, 0.5 * tgt0 + 0.5 * online, rtol=1e-6, atol=1e-7)


def test_goal_statistics_from_trained_goals_include_relabelled():
    state = ddpg.init(jax.random.PRNGKey(0), 3, 2, 2, TINY_TD3, HParams())
    state = ddpg.observe(state, jnp.ones((5, 3)), None)
    np.testing.assert_array_equal(state.goal_stats.count, 0.0)  # obs only
    goals_ = jnp.array([[0.0, 10.0], [4.0, -2.0]])
    state = ddpg.observe_goals(state, goals_)
    np.testing.assert_allclose(state.goal_stats.mean, [2.0, 4.0])
    np.testing.assert_allclose(state.goal_stats.var, [4.0, 36.0])


def test_relative_goals_are_taken_at_each_state():
    cfg = dataclasses.replace(TINY_TD3, relative_goals=True, goal_stats_from="trained")
    state = td3.init(jax.random.PRNGKey(0), 3, 2, 2, cfg, HParams())
    batch = _batch(jax.random.PRNGKey(1), 8)
    obs, goal, anti = ddpg._inputs(state, batch.obs, batch.goal, batch.anti_goal)
    np.testing.assert_allclose(goal, batch.goal - batch.obs[:, :2], rtol=1e-6)
    np.testing.assert_allclose(anti, batch.anti_goal - batch.obs[:, :2], rtol=1e-6)
    # The TD target's next action and Q see the goal relative to s′, not s: equal to an absolute
    # learner's target on goals shifted by φ(s′).
    absolute = state.replace(cfg=TINY_TD3)
    shifted = batch._replace(goal=batch.goal - batch.next_obs[:, :2],
                             anti_goal=batch.anti_goal - batch.next_obs[:, :2])
    key = jax.random.PRNGKey(2)
    np.testing.assert_allclose(td3.td_target(state, batch, HParams(), key),
                               td3.td_target(absolute, shifted, HParams(), key), rtol=1e-5)
    with pytest.raises(ConfigError, match="relative_goals needs goal_stats_from"):
        TD3Config(relative_goals=True, goal_stats_from="achieved")


# ----------------------------------------------------------------------------- the trainer

TINY = TrainConfig(
    env="point_nd", method="her", num_envs=8, total_env_steps=8 * 100 * 4, region_capacity=6,
    top_z=3, updates_per_env_step=0.004, batch_size=16, iterations_per_chunk=2,
    ddpg=DDPGConfig(actor_hidden=(16,), critic_hidden=(16,)),
    td3=TD3Config(actor_hidden=(16,), critic_hidden=(16,)),
    ppo=PPOConfig(policy_hidden=(16,), value_hidden=(16,), unrolls_per_update=2,
                  num_minibatches=4))


def test_interleaved_updates_wait_for_a_stored_episode():
    # T = 100, period 25: 4 phases of round(0.004·8·25) = 1 step; the first iteration's first
    # three phases find the memory empty and leave the learner as it was.
    cfg = dataclasses.replace(TINY, update_period=25, iterations_per_chunk=1)
    trainer = make_train(cfg)
    assert trainer.updates_per_iteration == 4 and trainer.update_period == 25
    assert trainer.samples_per_env_step == pytest.approx(4 * 16 / 800)
    runner = trainer.init(jax.random.PRNGKey(0), cfg.hp)
    runner, metrics = trainer.train_chunk(runner, cfg.hp)
    assert int(runner.learner.step) == 1
    assert np.isfinite(metrics["critic_loss"]).all()  # the NaN of skipped phases is left out
    runner, _ = trainer.train_chunk(runner, cfg.hp)
    assert int(runner.learner.step) == 5


def test_terminal_penalty_moves_the_critics_lower_clip():
    """V_fail = (r_fail − p)/(1 − γ) must not be clipped back to HER's floor −1/(1 − γ)."""
    for penalty, low in [(0.0, -1.0), (1.5, -2.5)]:
        trainer = make_train(dataclasses.replace(TINY, terminal_penalty=penalty))
        learner = jax.eval_shape(trainer.init, jax.random.PRNGKey(0), TINY.hp).learner
        assert (learner.cfg.reward_min, learner.cfg.reward_max) == (low, 0.0)


def test_learner_override_and_bad_pairs():
    trainer = make_train(dataclasses.replace(TINY, learner="td3", update_period=50, td3=TD3Config(
        actor_hidden=(16,), critic_hidden=(16,), relative_goals=True)))
    assert trainer.learner_name == "td3"
    runner = trainer.init(jax.random.PRNGKey(0), TINY.hp)
    runner, metrics = trainer.train_chunk(runner, TINY.hp)
    assert np.isfinite(metrics["td_loss"]).all()
    assert jax.tree.leaves(runner.learner.critic_params)[0].shape[0] == 2  # twin critics
    for overrides, words in [
        (dict(learner="sac"), "unknown learner 'sac'"),
        (dict(method="sr", learner="td3"), "proposer sr runs with the learners ppo; --learner"),
        (dict(method="her", learner="ppo"), "proposer her runs with the learners ddpg, td3"),
        (dict(update_period=30), "must divide the episode length"),
        (dict(method="rerl_ppo", update_period=20), "update_period is for off-policy"),
        (dict(update_period=-1), "update_period must be >= 0"),
    ]:
        with pytest.raises(ConfigError, match=words):
            make_train(dataclasses.replace(TINY, **overrides))
    with pytest.raises(ConfigError, match="td3.policy_delay must be an integer >= 1"):
        TD3Config(policy_delay=0)


# Metrics of 2 chunks × 2 iterations on point_nd, seed 0, written down from the trainer before
# terminals, the update cadence and TD3 existed (commit 7a09918): behaviour is unchanged.
# `rerl` and `her` were pinned again in session 9, from the once-per-episode loop
# (update_period 0), when the minibatch sampler drew its slots by one searchsorted instead of a
# categorical per sample: the same distribution (tests/test_memory.py), other draws.
PINNED = {
    "rerl": {"q_mean": [0.45524418354034424, 0.8675204515457153], "success": [0.0, 0.25],
             "td_loss": [0.6229066848754883, 0.2957102060317993],
             "eval_final_distance": 4.238073825836182},
    "her": {"q_mean": [0.4275997281074524, 0.36823195219039917], "success": [0.0, 0.0],
            "td_loss": [0.8262662887573242, 0.641866147518158],
            "eval_final_distance": 4.907410621643066},
    "rerl_ppo": {"success": [0.25, 0.125], "eval_final_distance": 3.471331834793091},
    "sr": {"success": [0.5, 0.0], "eval_final_distance": 2.6437017917633057},
}


@pytest.mark.parametrize("method", sorted(PINNED))
def test_metrics_pinned_from_before_the_change(method):
    """Also: an update period of T (point_nd: 100) is exactly the once-per-episode loop."""
    period = 100 if method in ("her", "rerl") else 0
    cfg = dataclasses.replace(TINY, method=method, region_capacity=6, update_period=period)
    trainer = make_train(cfg)
    runner = trainer.init(jax.random.PRNGKey(0), cfg.hp)
    for _ in range(2):
        runner, metrics = trainer.train_chunk(runner, cfg.hp)
    result = trainer.evaluate(runner, jax.random.PRNGKey(1))
    got = {name: np.asarray(values) for name, values in metrics.items()}
    got["eval_final_distance"] = np.asarray(result.final_distance)
    # rtol 1e-3: XLA's CPU code differs between CPU generations (AVX2 / AVX-512), and after two
    # chunks of training that moves these figures by ~1e-4 (her's eval distance by 1.3e-4 on
    # the session-13 machine). Changes of behaviour stay well outside it: for her, another init
    # key moves the eval distance by 63%, her_prob 0.8 → 0.7 by 0.8% (and q_mean by 10%).
    for name, want in PINNED[method].items():
        np.testing.assert_allclose(got[name], want, rtol=1e-3, atol=1e-6, err_msg=name)


@pytest.mark.parametrize("timing", ["final", "dense"])
def test_sibling_rivalry_ends_a_rollout_at_the_env_terminal(timing):
    from rerl_jax.methods import sr

    steps = 6
    achieved = jnp.stack([jnp.arange(steps + 1.0), jnp.zeros(steps + 1)], -1)  # x = t
    goal = jnp.array([10.0, 0.0])  # never reached
    done = jnp.zeros(steps + 1).at[4:].set(1.0)  # s_4 is the first done state
    terminal, succeeded, final = sr.episode_end(achieved, goal, 0.5, done)
    assert int(terminal) == 3 and not bool(succeeded)
    np.testing.assert_array_equal(final, achieved[4])
    # A success after the terminal does not count.
    late = achieved.at[5].set(goal)
    assert not bool(sr.episode_end(late, goal, 0.5, done)[1])
    reward, discount, alive = sr.rewards(achieved, goal, jnp.zeros(2), 0.5, terminal,
                                         succeeded, timing, cut=True, gamma=0.9)
    np.testing.assert_array_equal(alive, [1, 1, 1, 1, 0, 0])
    assert float(discount[3]) == 0.0
    shaped = min(0.0, -6.0 + 4.0)  # at φ(s_4) = (4, 0): −d(g) + d(ḡ = 0)
    if timing == "dense":  # the shaped reward there forever, no bootstrap past it
        np.testing.assert_allclose(reward[3], shaped + 0.9 * shaped / 0.1, rtol=1e-6)
    else:  # the authors' terminal mode: the shaped reward at the end, as at a time limit
        np.testing.assert_allclose(reward[3], shaped, rtol=1e-6)


def test_masked_normaliser_fold_equals_the_fold_of_the_kept_rows():
    from rerl_jax.normalise import fold, init_stats

    x = jax.random.normal(jax.random.PRNGKey(0), (4, 7, 3)) * 3 + 1
    mask = jax.random.uniform(jax.random.PRNGKey(1), (4, 7)) < 0.6
    stats = fold(init_stats(3), jax.random.normal(jax.random.PRNGKey(2), (20, 3)), 200.0)
    kept = np.asarray(x).reshape(-1, 3)[np.asarray(mask).reshape(-1)]
    want, got = fold(stats, jnp.asarray(kept), 200.0), fold(stats, x, 200.0, mask)
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    unchanged = fold(stats, x, 200.0, jnp.zeros((4, 7), bool))  # nothing kept: no change
    for a, b in zip(jax.tree.leaves(unchanged), jax.tree.leaves(stats), strict=True):
        np.testing.assert_array_equal(a, b)



def test_eval_action_saturation_against_numpy():
    """The share of |a| ≥ 0.95 over live steps only (a flipped ant's frozen steps left out)."""
    from rerl_jax.evaluate import SATURATED, action_saturation  # noqa: PLC0415

    rng = np.random.default_rng(5)
    actions = np.tanh(2 * rng.normal(size=(6, 9, 3))).astype(np.float32)
    done = np.zeros((6, 10), np.float32)
    for i, k in enumerate([None, 3, 1, None, 9, 5]):
        if k is not None:
            done[i, k:] = 1.0
    want = np.mean([abs(a) >= SATURATED for i in range(6) for t in range(9) if done[i, t] == 0
                    for a in actions[i, t]])
    assert 0.1 < want < 0.9
    np.testing.assert_allclose(jax.jit(action_saturation)(actions, done), want, rtol=1e-6)


def test_eval_fall_stats_against_a_python_loop():
    """Falls before and after reaching g*, the fall's time and distance, on random episodes;
    success (rollout's rule: within δ before any fall) + falls before it + upright failures = 1."""
    from rerl_jax.evaluate import fall_stats, fell_before_success  # noqa: PLC0415

    rng = np.random.default_rng(11)
    num, steps, delta = 40, 12, 0.5
    achieved = rng.uniform(-1.5, 1.5, size=(num, steps + 1, 2)).astype(np.float32)
    targets = rng.uniform(-1, 1, size=(num, 2)).astype(np.float32)
    done = np.zeros((num, steps + 1), np.float32)
    first = [None if rng.uniform() < 0.3 else int(rng.integers(1, steps + 1)) for _ in range(num)]
    for i, k in enumerate(first):
        if k is not None:
            done[i, k:] = 1.0
    before, after, times, where, success = [], [], [], [], []
    for i, k in enumerate(first):
        live = range(1, steps + 1) if k is None else range(1, k)
        reached = any(np.linalg.norm(achieved[i, t] - targets[i]) <= delta for t in live)
        success.append(reached)
        before.append(k is not None and not reached)
        after.append(k is not None and reached)
        if k is not None:
            times.append(k / steps)
            if not reached:
                where.append(np.linalg.norm(achieved[i, k] - targets[i]))
    assert 0 < sum(before) < num and 0 < sum(after) < num  # the random draw covers both cases
    got = jax.jit(fall_stats, static_argnums=3)(achieved, done, targets, delta)
    np.testing.assert_allclose(got["fell_before_success"], np.mean(before), rtol=1e-6)
    # Per episode (the eval's fell_per_goal averages it over each goal's episodes).
    per_episode = jax.jit(fell_before_success, static_argnums=3)(achieved, done, targets, delta)
    np.testing.assert_array_equal(np.asarray(per_episode), np.asarray(before))
    np.testing.assert_allclose(got["fell_after_success"], np.mean(after), rtol=1e-6)
    np.testing.assert_allclose(got["fall_time"], np.mean(times), rtol=1e-5)
    np.testing.assert_allclose(got["fall_distance"], np.mean(where), rtol=1e-5)
    upright_failures = np.mean([k is None and not s for k, s in zip(first, success, strict=True)])
    np.testing.assert_allclose(np.mean(success) + got["fell_before_success"] + upright_failures,
                               1.0, rtol=1e-6)
    # Nothing fell (a point env): shares 0, the means NaN (written as null / empty).
    none = fall_stats(achieved, np.zeros_like(done), targets, delta)
    assert float(none["fell_before_success"]) == 0 and float(none["fell_after_success"]) == 0
    assert np.isnan(none["fall_time"]) and np.isnan(none["fall_distance"])


def test_eval_fall_causes_against_a_python_loop():
    """The share of the fallen episodes whose first fallen state s_k fails each condition, and
    the share failing none, on random episodes and a random condition per state."""
    from rerl_jax.evaluate import fall_causes  # noqa: PLC0415

    rng = np.random.default_rng(12)
    num, steps, obs_size = 50, 10, 4
    obs = rng.normal(size=(num, steps + 1, obs_size)).astype(np.float32)
    done = np.zeros((num, steps + 1), np.float32)
    first = [None if rng.uniform() < 0.3 else int(rng.integers(1, steps + 1)) for _ in range(num)]
    for i, k in enumerate(first):
        if k is not None:
            done[i, k:] = 1.0

    def conditions(o):  # any pure (O,) -> (3,) bool; states may fail several or none
        return jnp.stack([o[0] > 0.0, o[1] > 0.5, o[2] < -0.5])

    fallen = [np.asarray(conditions(obs[i, k])) for i, k in enumerate(first) if k is not None]
    want = np.mean(fallen, axis=0)
    none = np.mean([not f.any() for f in fallen])
    assert 0 < none < 1 and np.all((want > 0) & (want < 1))  # the draw covers every case
    got = jax.jit(fall_causes, static_argnums=2)(obs, done, conditions)
    for c, name in enumerate(("fall_upside_down", "fall_too_low", "fall_too_high")):
        np.testing.assert_allclose(got[name], want[c], rtol=1e-6)
    np.testing.assert_allclose(got["fall_diverged"], none, rtol=1e-6)
    nothing = fall_causes(obs, np.zeros_like(done), conditions)  # nothing fell: NaN
    assert all(np.isnan(v) for v in nothing.values())
