"""RERL's readings of issue 13 (`TrainConfig.rerl`, docs/ALGORITHM.md §17) against plain numpy /
Python-loop references: acting on g* once g is reached, V per candidate state, the per-env
anti-goal, the shifted and sparse rewards, and the dropped-episode count."""

import dataclasses
import functools
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from rerl_jax import goals
from rerl_jax import memory as mem
from rerl_jax.config import ConfigError, DDPGConfig, RERLConfig, TrainConfig
from rerl_jax.methods import rerl
from rerl_jax.methods.base import ProposerContext, Tasks
from rerl_jax.rollout import reset_envs, unroll
from rerl_jax.train import make_train
from tests.test_goals import (
    assert_batched_equals_vmapped,
    batched_inputs,
    call_ref,
    jit_goal,
    random_region,
    ref_reward,
)

ALL_ON = RERLConfig(after_goal="target", anti_goal="start", candidate_value="state",
                    reward="shifted")
TINY = TrainConfig(
    env="point_nd", method="rerl", num_envs=8, total_env_steps=8 * 100 * 2, region_capacity=8,
    top_z=3, updates_per_env_step=0.004, batch_size=16, iterations_per_chunk=2,
    update_period=20, ddpg=DDPGConfig(actor_hidden=(16,), critic_hidden=(16,)), rerl=ALL_ON,
)


# --------------------------------------------------------------------------------------------
# after_goal = target: the rollout


def _greedy(obs, acting_goals, anti_goals, key):
    """Steps toward the goal it is given and returns that goal as its extras."""
    del anti_goals, key
    return jnp.clip(2.0 * (acting_goals - obs[:, :2]), -1.0, 1.0), acting_goals


def test_unroll_retarget_acts_on_the_target_after_the_first_reach():
    env = envs.make("point_nd", n_dims=2)
    num_envs, length = 16, 60
    state = jax.jit(lambda key: reset_envs(env, key, num_envs))(jax.random.PRNGKey(3))
    start = jax.vmap(env.achieved_goal)(state)
    # Goals near the start (reached soon), a few far ones (never reached in 60 steps).
    offsets = jax.random.uniform(jax.random.PRNGKey(4), (num_envs, 2), minval=-1.5, maxval=1.5)
    goals_ = start + offsets.at[:3].set(40.0)
    targets = state.info["target"]
    anti = jnp.zeros_like(goals_)
    # The episode in two periods of one compiled unroll, the reached flag carried between them
    # (as the trainer's update periods do); the reference runs over the whole episode.
    half = jax.jit(functools.partial(unroll, env, policy=_greedy, length=length // 2))
    keys = jax.random.split(jax.random.PRNGKey(5), 2)
    mid, first = half(state, goals_, anti, key=keys[0], retarget=targets,
                      reached=jnp.zeros(num_envs, bool))
    _, second = half(mid, goals_, anti, key=keys[1], retarget=targets,
                     reached=first.reached[-1])
    steps = jax.tree.map(lambda x, y: jnp.concatenate([x, y]), first, second)

    goals_, targets = np.asarray(goals_), np.asarray(targets)
    achieved = np.asarray(steps.achieved)  # (L, B, G) φ(s_{t+1})
    acting = np.asarray(steps.extras)  # (L, B, G) the goal a_t was taken on
    reach_t = np.full(num_envs, length)
    for b in range(num_envs):  # the reference: a Python loop over the steps
        for t in range(length):
            if np.linalg.norm(achieved[t, b] - goals_[b]) <= env.goal_threshold:
                reach_t[b] = t
                break
    for b in range(num_envs):
        for t in range(length):
            want = targets[b] if t > reach_t[b] else goals_[b]
            np.testing.assert_array_equal(acting[t, b], want)
        np.testing.assert_array_equal(np.asarray(steps.reached)[:, b],
                                      np.arange(length) >= reach_t[b])
    assert (reach_t < length // 2).sum() >= 8 and (reach_t[:3] == length).all()  # power


# --------------------------------------------------------------------------------------------
# candidate_value = state: V per candidate state in Eq. 9–11


@pytest.mark.parametrize("beta", [1.0, np.inf])
def test_generate_goal_with_per_state_values_matches_reference(beta):
    rng = np.random.default_rng(21)
    changed = False
    for _ in range(10):
        inputs = random_region(rng)
        per_traj = inputs["traj_values"]
        inputs["traj_values"] = np.float32(rng.normal(size=inputs["step_valid"].shape) * 3)
        hp = dict(alpha=1.0, beta=beta, lipschitz=2.0, num_regions=5.0)
        goal, z, t = jit_goal(inputs, **hp, active_z=4, top_z=4)
        want_goal, want_z, want_t = call_ref(inputs, **hp, top_z=4)
        assert (int(z), int(t)) == (want_z, want_t)
        np.testing.assert_array_equal(goal, np.float32(want_goal))
        changed |= call_ref({**inputs, "traj_values": per_traj}, **hp, top_z=4)[2] != want_t
    assert changed  # per-state values pick other states than V(x_z) in some of these cases


@pytest.mark.parametrize("strategy", ["by_region", "gather"])
def test_batched_goals_with_per_state_values_equal_the_vmapped_kernel(strategy):
    inp = batched_inputs(np.random.default_rng(5))
    inp["traj_values"] = np.float32(np.random.default_rng(6).normal(size=inp["step_valid"].shape))
    hp = dict(alpha=1.5, beta=1.0, lipschitz=2.0, num_regions=3.0, top_z=3)
    assert_batched_equals_vmapped(inp, hp, strategy)


# --------------------------------------------------------------------------------------------
# reward = shifted


def test_shifted_reward_is_eq2_minus_one():
    rng = np.random.default_rng(2)
    ach, goal, anti = (np.float32(rng.normal(size=(64, 2))) for _ in range(3))
    goal[:16] = ach[:16] + 0.1
    got = jax.jit(jax.vmap(goals.shifted_intrinsic_reward, (0, 0, 0, None)))(ach, goal, anti, 0.5)
    want = [ref_reward(a, g, b, 0.5) - 1.0 for a, g, b in zip(ach, goal, anti, strict=True)]
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    success = np.linalg.norm(ach - goal, axis=1) <= 0.5
    assert success.sum() >= 16
    assert (np.asarray(got)[success] == 0.0).all() and (np.asarray(got)[~success] <= -1.0).all()


def test_sparse_reward_is_hers_with_the_critic_clip_of_hers():
    trainer = make_train(dataclasses.replace(TINY, rerl=RERLConfig(reward="sparse")))
    assert trainer.method.reward is goals.sparse_reward
    assert trainer.method.reward_range == (-1.0, 0.0)
    rng = np.random.default_rng(3)
    ach, goal, anti = (np.float32(rng.normal(size=(64, 2))) for _ in range(3))
    goal[:16] = ach[:16] + 0.1
    got = jax.jit(jax.vmap(trainer.method.reward, (0, 0, 0, None)))(ach, goal, anti, 0.5)
    want = [0.0 if np.linalg.norm(a - g) <= 0.5 else -1.0 for a, g in zip(ach, goal, strict=True)]
    np.testing.assert_array_equal(got, want)
    assert 16 <= (np.asarray(got) == 0.0).sum() < 64


# --------------------------------------------------------------------------------------------
# The whole loop with every reading switched on; the proposer's pieces on its memory


@pytest.fixture(scope="module")
def trained_all_on():
    trainer = make_train(TINY)
    runner = trainer.init(jax.random.PRNGKey(0), TINY.hp)
    runner, metrics = trainer.train_chunk(runner, TINY.hp)
    return trainer, runner, metrics


def test_every_reading_on_trains_finite(trained_all_on):
    trainer, runner, metrics = trained_all_on
    assert trainer.method.reward is goals.shifted_intrinsic_reward
    assert trainer.method.reward_range == (None, 0.0)
    for name, values in metrics.items():
        if not name.startswith("region"):
            assert np.all(np.isfinite(np.asarray(values))), name
    # Shifted rewards: every stored return is ≤ 0 (success pays 0, anything else ≤ −1).
    returns = np.asarray(runner.memory.returns)[np.asarray(runner.memory.valid)]
    assert returns.max() <= 1e-5 and returns.min() < -1.0


def _fake_value(obs, goal, anti):
    """A value that depends on all three inputs, to check the candidates' wiring."""
    return obs[..., 0] * goal[..., 0] - 0.5 * goal[..., 1] + anti[..., 1]


def test_candidate_values_per_state_match_a_loop(trained_all_on):
    _, runner, _ = trained_all_on
    memory = runner.memory
    ctx = ProposerContext(cfg=TINY, num_regions=TINY.num_regions, threshold=0.5,
                          key_resolution=0.5)
    got = np.asarray(rerl._candidate_values(ctx, memory, _fake_value, 0.02))
    obs, ach, anti = (np.asarray(x) for x in (memory.obs, memory.achieved, memory.anti_goal))
    n, c, t = ach.shape[0], ach.shape[1], ach.shape[2] - 1
    assert got.shape == (n, c, t)
    for i in range(n):
        for j in range(c):
            for k in range(t):
                want = 0.02 * (obs[i, j, 0, 0] * ach[i, j, k + 1, 0] - 0.5 * ach[i, j, k + 1, 1]
                               + anti[i, j, 1])
                np.testing.assert_allclose(got[i, j, k], want, rtol=1e-5, atol=1e-6)
    # The paper's reading: V(x_z) of each stored trajectory.
    ctx_traj = dataclasses.replace(ctx, cfg=dataclasses.replace(TINY, rerl=RERLConfig()))
    np.testing.assert_allclose(rerl._candidate_values(ctx_traj, memory, _fake_value, 0.02),
                               0.02 * np.asarray(memory.values)[:, :, 0], rtol=1e-6)


def test_anti_goal_start_gives_each_env_its_own_start(trained_all_on):
    _, runner, _ = trained_all_on
    key = jax.random.PRNGKey(9)
    starts = jax.random.normal(key, (TINY.num_envs, 2))
    tasks = Tasks(targets=starts + 3.0, starts=starts)
    out = {}
    for name, cfg in (("start", TINY), ("region", dataclasses.replace(
            TINY, rerl=dataclasses.replace(ALL_ON, anti_goal="region")))):
        ctx = ProposerContext(cfg=cfg, num_regions=cfg.num_regions, threshold=0.5,
                              key_resolution=0.5)
        proposal, _, _ = rerl.propose(ctx, runner.memory, runner.goals, tasks, key, cfg.hp, 0.5,
                                      jnp.bool_(False), _fake_value)
        out[name] = proposal
    np.testing.assert_array_equal(out["start"].anti_goals, starts)
    want = np.asarray(mem.region_anti_goals(runner.memory, starts[0]))[
        np.asarray(out["region"].region_ids)]
    np.testing.assert_array_equal(out["region"].anti_goals, want)
    assert not np.allclose(want, starts)


# --------------------------------------------------------------------------------------------
# Dropped episodes and the configuration's one-line errors


def test_dropped_episodes_warned_and_counted():
    cfg = dataclasses.replace(TINY, num_regions=1, region_capacity=6, rerl=RERLConfig(),
                              update_period=0)
    with pytest.warns(UserWarning, match=r"num_envs B=8 > region_capacity C=6.*>= 8"):
        trainer = make_train(cfg)
    runner = trainer.init(jax.random.PRNGKey(0), cfg.hp)
    _, metrics = trainer.train_chunk(runner, cfg.hp)
    # One region of capacity 6 takes all 8 envs: the first 2 writes are lost every iteration.
    np.testing.assert_allclose(metrics["dropped_episodes"], 2 / 8)
    with warnings.catch_warnings(record=True) as caught:  # C >= B: no such warning
        warnings.simplefilter("always")
        make_train(dataclasses.replace(cfg, region_capacity=8))
    assert not [w for w in caught if "region_capacity C=" in str(w.message)]


@pytest.mark.parametrize("overrides, message", [
    (dict(method="rerl_ppo", update_period=0), "after_goal=target needs an off-policy learner"),
    (dict(goal_mode="per_region"), "anti_goal=start needs goal_mode=per_env"),
    (dict(goal_mode="per_region", rerl=RERLConfig(region_score="target_distance")),
     "region_score=target_distance needs goal_mode=per_env"),
    (dict(method="her"), "read by rerl and rerl_ppo only"),
    (dict(rerl=RERLConfig(reward="eq3")),
     "rerl.reward must be eq2, shifted, dense or sparse, got 'eq3'"),
    (dict(replay_regions="all"), "replay_regions must be used or stored, got 'all'"),
    (dict(terminal_value="stay"), "terminal_value must be floor or state, got 'stay'"),
    (dict(terminal_penalty=-1.0), "terminal_penalty must be a finite number >= 0, got -1.0"),
    (dict(method="rerl_ppo", update_period=0, rerl=RERLConfig(), replay_regions="stored"),
     "replay_regions is for off-policy learners"),
])
def test_config_errors_are_one_line(overrides, message):
    with pytest.raises(ConfigError, match=message) as err:
        make_train(dataclasses.replace(TINY, **overrides))
    assert "\n" not in str(err.value)


# --------------------------------------------------------------------------------------------
# region_score = target_distance: Eq. 5 per env


def test_sample_categorical_rows_equals_the_shared_draw_on_equal_rows():
    key = jax.random.PRNGKey(4)
    logits = jnp.log(jnp.array([0.2, 0.5, 0.3]))
    shared = goals.sample_categorical(key, logits, 64)
    rows = goals.sample_categorical_rows(key, jnp.tile(logits, (64, 1)))
    np.testing.assert_array_equal(rows, shared)
    # Per-row logits: a row that puts all mass on one category always draws it.
    peaked = jnp.full((64, 3), -jnp.inf).at[jnp.arange(64), jnp.arange(64) % 3].set(0.0)
    np.testing.assert_array_equal(goals.sample_categorical_rows(key, peaked), np.arange(64) % 3)


def test_target_distances_match_a_loop(trained_all_on):
    _, runner, _ = trained_all_on
    memory = runner.memory
    targets = jax.random.normal(jax.random.PRNGKey(2), (5, 2)) * 3
    got = np.asarray(rerl.target_distances(memory, targets, chunk_size=2))
    ach, valid, done = (np.asarray(x) for x in (memory.achieved, memory.valid, memory.done))
    for b in range(5):
        for n in range(ach.shape[0]):
            best = np.inf
            for c in range(ach.shape[1]):
                for t in range(1, ach.shape[2]):
                    if valid[n, c] and not done[n, c, t]:
                        best = min(best, np.linalg.norm(ach[n, c, t] - targets[b]))
            np.testing.assert_allclose(got[b, n], best, rtol=1e-5)


def test_region_score_target_distance_draws_the_closest_region_when_sharp(trained_all_on):
    _, runner, _ = trained_all_on
    rerl_cfg = dataclasses.replace(ALL_ON, region_score="target_distance")
    cfg = dataclasses.replace(TINY, rerl=rerl_cfg,
                              hp=TINY.hp.replace(rerl=TINY.hp.rerl.replace(
                                  temperature_start=1e-4, temperature_end=1e-4)))
    ctx = ProposerContext(cfg=cfg, num_regions=cfg.num_regions, threshold=0.5, key_resolution=0.5)
    starts = jax.random.normal(jax.random.PRNGKey(9), (cfg.num_envs, 2))
    tasks = Tasks(targets=starts * 4.0, starts=starts)
    proposal, _, _ = rerl.propose(ctx, runner.memory, runner.goals, tasks, jax.random.PRNGKey(1),
                                  cfg.hp, 0.5, jnp.bool_(False), _fake_value)
    closest = np.argmin(np.asarray(rerl.target_distances(runner.memory, tasks.targets)), axis=1)
    np.testing.assert_array_equal(proposal.region_ids, closest)
    np.testing.assert_allclose(float(proposal.region_probs.sum()), 1.0, rtol=1e-5)


# --------------------------------------------------------------------------------------------
# hp.rerl.target_share: a share of the envs on their own task


@pytest.mark.parametrize("share", [0.0, 0.5, 1.0])
def test_target_share_puts_that_share_of_envs_on_their_own_task(trained_all_on, share):
    _, runner, _ = trained_all_on
    cfg = dataclasses.replace(TINY, num_envs=400, rerl=RERLConfig())
    ctx = ProposerContext(cfg=cfg, num_regions=cfg.num_regions, threshold=0.5, key_resolution=0.5)
    starts = jax.random.normal(jax.random.PRNGKey(9), (cfg.num_envs, 2))
    tasks = Tasks(targets=starts + 3.0, starts=starts)

    def propose(hp):
        proposal, goal_state, _ = rerl.propose(ctx, runner.memory, runner.goals, tasks,
                                               jax.random.PRNGKey(1), hp, 0.5, jnp.bool_(False),
                                               _fake_value)
        return proposal, goal_state

    base, base_state = propose(cfg.hp)
    got, got_state = propose(cfg.hp.set(**{"rerl.target_share": share}))
    on_task = np.all(np.asarray(got.goals) == np.asarray(tasks.targets), axis=1)
    # The paper's proposals are never the task itself here (targets are 3 away from the
    # memories' states), so on_task marks exactly the envs the share moved.
    assert not np.any(np.all(np.asarray(base.goals) == np.asarray(tasks.targets), axis=1))
    share_seen = on_task.mean()
    assert abs(share_seen - share) <= 4.5 * np.sqrt(share * (1 - share) / cfg.num_envs) + 1e-9
    np.testing.assert_array_equal(np.asarray(got.anti_goals)[on_task], starts[on_task])
    np.testing.assert_array_equal(np.asarray(got.targets), tasks.targets)
    # Every other env, the region draw and the region goals ĝ_j are the share-0 proposal's.
    np.testing.assert_array_equal(np.asarray(got.goals)[~on_task], np.asarray(base.goals)[~on_task])
    np.testing.assert_array_equal(np.asarray(got.anti_goals)[~on_task],
                                  np.asarray(base.anti_goals)[~on_task])
    np.testing.assert_array_equal(got.region_ids, base.region_ids)
    np.testing.assert_array_equal(got_state.region_goals, base_state.region_goals)


def test_target_share_out_of_range_is_one_line():
    cfg = dataclasses.replace(TINY, hp=TINY.hp.set(**{"rerl.target_share": 1.5}))
    with pytest.raises(ConfigError, match=r"hp.rerl.target_share must be in \[0, 1\], got 1.5"):
        make_train(cfg)


# --------------------------------------------------------------------------------------------
# replay_regions: which regions the minibatches come from
# --------------------------------------------------------------------------------------------


def test_replay_regions_stored_changes_rerl(trained_all_on):
    """stored draws ∝ each region's data instead of its use this iteration: the same run up to
    the first gradient step, different after it (one buffer: tests/test_memory.py)."""
    cfg = dataclasses.replace(TINY, replay_regions="stored")
    trainer = make_train(cfg)
    _, metrics = trainer.train_chunk(trainer.init(jax.random.PRNGKey(0), cfg.hp), cfg.hp)
    stored = {name: np.asarray(values) for name, values in metrics.items()}
    used = {name: np.asarray(values) for name, values in trained_all_on[2].items()}
    for name, values in stored.items():
        if not name.startswith("region"):
            assert np.all(np.isfinite(values)), name
    assert not np.allclose(stored["critic_loss"], used["critic_loss"])
    np.testing.assert_array_equal(stored["success"][0], used["success"][0])  # before updates


# --------------------------------------------------------------------------------------------
# reward = dense (the paper's §2 reward, before Eq. 2 adds the anti-goal)


def test_dense_reward_matches_a_python_loop_and_ignores_the_anti_goal():
    trainer = make_train(dataclasses.replace(TINY, rerl=RERLConfig(reward="dense")))
    assert trainer.method.reward is goals.dense_reward
    assert trainer.method.reward_range == (None, 1.0)
    rng = np.random.default_rng(4)
    ach, goal, anti = (np.float32(rng.normal(size=(64, 2))) for _ in range(3))
    goal[:16] = ach[:16] + 0.1
    fn = jax.jit(jax.vmap(trainer.method.reward, (0, 0, 0, None)))
    got = np.asarray(fn(ach, goal, anti, 0.5))
    want = [1.0 if np.linalg.norm(a - g) <= 0.5 else -float(np.linalg.norm(a - g))
            for a, g in zip(ach, goal, strict=True)]
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    assert 16 <= (got == 1.0).sum() < 64
    np.testing.assert_array_equal(fn(ach, goal, -anti, 0.5), got)  # ḡ plays no part
    # Where Eq. 2 is flat (nearer g than ḡ, no success) the dense reward still ranks states.
    eq2 = np.asarray(jax.vmap(goals.intrinsic_reward, (0, 0, 0, None))(ach, goal, anti, 0.5))
    flat = eq2 == 0.0
    assert flat.sum() >= 5 and len(np.unique(got[flat])) == flat.sum()


def test_every_reward_choice_has_a_reward_function():
    from typing import get_args  # noqa: PLC0415

    from rerl_jax.config import RERLReward  # noqa: PLC0415
    from rerl_jax.methods import rerl  # noqa: PLC0415

    assert set(rerl.REWARDS) == set(get_args(RERLReward))
