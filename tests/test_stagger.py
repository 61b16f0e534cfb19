"""Staggered proposal groups (`proposal_groups`, rerl_jax/stagger.py; issue 13).

The ring buffer's gather against a Python loop; the trajectories a staggered run stores are
whole, continuous episodes of one env each (physics: each step moves the point as its stored
action drives point_nd's velocity servo); the counts of stored and counted episodes; the metrics
against the stored episodes; exact resume through a checkpoint; and the config errors.
S = 1 is the synchronous trainer: its pinned metrics are tests/test_terminals_td3.py's.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rerl_jax.checkpoint import Checkpointer
from rerl_jax.config import ConfigError, TrainConfig
from rerl_jax.rollout import Steps
from rerl_jax.stagger import group_episode_steps
from rerl_jax.train import make_train

T, B, S = 20, 8, 4
CFG = TrainConfig(env="point_nd", method="rerl", env_kwargs=("episode_length=20",),
                  num_envs=B, num_regions=2, region_capacity=40, total_env_steps=6 * B * T,
                  iterations_per_chunk=2, batch_size=8, updates_per_env_step=0.02,
                  proposal_groups=S)
CFG = dataclasses.replace(CFG, ddpg=dataclasses.replace(CFG.ddpg, actor_hidden=(16,),
                                                        critic_hidden=(16,)))


def test_group_episode_steps_match_a_loop():
    rng = np.random.default_rng(0)
    num_groups, period, envs, size = 3, 4, 6, 2
    obs = rng.normal(size=(num_groups, period, envs, 5)).astype(np.float32)
    done = rng.integers(0, 2, size=(num_groups, period, envs)).astype(np.float32)
    buffer = Steps(obs=jnp.asarray(obs), actions=jnp.asarray(obs[..., :2]), extras=(),
                   achieved=jnp.asarray(obs[..., :3]), done=jnp.asarray(done))
    for group in range(num_groups):
        got = group_episode_steps(buffer, jnp.int32(group), num_groups, size)
        rows = []
        for j in range(num_groups):  # slots group+1, ..., S-1, 0, ..., group
            slot = (group + 1 + j) % num_groups
            for t in range(period):
                rows.append(obs[slot, t, group * size:(group + 1) * size])
        want = np.stack(rows)  # (T, M, 5)
        np.testing.assert_array_equal(np.asarray(got.obs), want)
        np.testing.assert_array_equal(np.asarray(got.achieved), want[..., :3])
        assert got.done.shape == (num_groups * period, size)


@pytest.fixture(scope="module")
def staggered():
    trainer = make_train(CFG)
    runner = trainer.init(jax.random.PRNGKey(0), CFG.hp)
    chunks = []
    for _ in range(3):
        runner, metrics = trainer.train_chunk(runner, CFG.hp)
        chunks.append(jax.tree.map(np.asarray, metrics))
    return trainer, runner, chunks


def test_stored_episodes_are_whole_and_continuous(staggered):
    """point_nd's dead-beat velocity servo moves the point by 0.2·a per step (away from its
    soft joint limits): a stored episode whose steps came from the wrong period or env, or
    that holds a reset, breaks that. Every stored trajectory has T steps of one env."""
    _, runner, _ = staggered
    memory = jax.tree.map(np.asarray, runner.memory)
    iterations = 3 * CFG.iterations_per_chunk
    # Every group's episode ends once per iteration; the S-1 partial ones of iteration 0 are
    # not stored: (I·S − (S−1))·M episodes.
    assert memory.count.sum() == (iterations * S - (S - 1)) * (B // S)
    achieved = memory.achieved[memory.valid]  # (K, T+1, G)
    actions = memory.actions[memory.valid]  # (K, T, A)
    np.testing.assert_allclose(memory.obs[memory.valid][..., :2], achieved, atol=1e-6)
    moves = np.diff(achieved, axis=1)
    servo = np.abs(moves - 0.2 * actions).max(axis=-1) < 1e-3
    shifted = np.abs(moves[:, 1:] - 0.2 * actions[:, :-1]).max(axis=-1) < 1e-3
    assert servo.mean() > 0.6 and shifted.mean() < 0.1, (servo.mean(), shifted.mean())
    assert servo.any(axis=0).all()  # every step index t holds followed moves somewhere


def test_iteration_metrics_count_whole_episodes(staggered):
    _, runner, chunks = staggered
    success = np.concatenate([c["success"] for c in chunks])
    assert success.shape == (3 * CFG.iterations_per_chunk,)
    for name in ("success", "intrinsic_success", "final_distance", "critic_loss",
                 "dropped_episodes", "temperature", "goal_to_target"):
        values = np.concatenate([c[name] for c in chunks])
        assert np.isfinite(values).all(), name
    assert np.all((0 <= success) & (success <= 1))
    assert int(runner.iteration) == 3 * CFG.iterations_per_chunk
    np.testing.assert_array_equal(np.asarray(runner.stagger.whole), np.ones(S, bool))


def test_staggered_success_matches_the_episodes_it_stored():
    """One iteration at S = 2 with room for every episode: its success metric is the success
    of the whole episodes stored in it, recomputed from their achieved goals and targets."""
    cfg = dataclasses.replace(CFG, proposal_groups=2, num_regions=1, region_capacity=64,
                              iterations_per_chunk=3)
    trainer = make_train(cfg)
    runner = trainer.init(jax.random.PRNGKey(3), cfg.hp)
    runner, metrics = trainer.train_chunk(runner, cfg.hp)
    memory = jax.tree.map(np.asarray, runner.memory)
    size = B // 2
    # Stored in order: iteration 0 group 1, then groups 0, 1 of iterations 1 and 2.
    valid = np.nonzero(memory.valid[0])[0]
    assert len(valid) == (3 * 2 - 1) * size
    reached = np.linalg.norm(memory.achieved[0, :, 1:] - memory.target[0, :, None], axis=-1)
    success = (reached <= trainer.env.goal_threshold).any(axis=1)
    first = success[:size].mean()
    later = [success[size + k * 2 * size: size + (k + 1) * 2 * size].mean() for k in range(2)]
    np.testing.assert_allclose(np.asarray(metrics["success"]), [first, *later], atol=1e-6)


def test_resume_through_a_checkpoint_is_exact(staggered, tmp_path):
    trainer, reference, _ = staggered
    runner = trainer.init(jax.random.PRNGKey(0), CFG.hp)
    runner, _ = trainer.train_chunk(runner, CFG.hp)
    ckpt = Checkpointer(tmp_path / "ckpt")
    ckpt.save(1, runner, {"chunk": 1})
    ckpt.close()
    template = jax.eval_shape(trainer.init_fn, jax.random.PRNGKey(0), CFG.hp)
    restored, host = Checkpointer(tmp_path / "ckpt", read_only=True).restore(template)
    assert host["chunk"] == 1
    for _ in range(2):
        restored, _ = trainer.train_chunk(restored, CFG.hp)
    for x, y in zip(jax.tree.leaves(reference), jax.tree.leaves(restored), strict=True):
        assert np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)


@pytest.mark.parametrize("changes,message", [
    ({"proposal_groups": 3}, "proposal_groups (3) must divide the episode length T = 20"),
    ({"proposal_groups": 0}, "proposal_groups must be an integer >= 1, got 0"),
    ({"update_period": 10}, "update_period must be 0 or 5, got 10"),
    ({"num_regions": 3}, "a proposal group of num_envs/proposal_groups = 2 envs must be >= "
                         "num_regions (3)"),
    ({"method": "rerl_ppo"}, "proposal_groups=4 needs an off-policy learner"),
    ({"method": "goalgan_ddpg"}, "method goalgan_ddpg proposes for all B envs at once"),
])
def test_bad_group_settings_are_config_errors(changes, message):
    with pytest.raises(ConfigError) as err:
        make_train(dataclasses.replace(CFG, **changes))
    assert message in str(err.value), str(err.value)
    assert "\n" not in str(err.value)
