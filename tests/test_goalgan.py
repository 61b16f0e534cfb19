"""GoalGAN (rerl_jax/methods/goalgan.py): the LSGAN losses against hand-computed values, GOID
labels and the replay buffer against Python references, the rejection sampler, a round's
bookkeeping from a fixed batch of episodes, the pre-training's fit, the methods' runs, and
learning on point_nd (N = 2)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from rerl_jax.config import (
    ConfigError,
    DDPGConfig,
    GoalGANConfig,
    PPOConfig,
    TrainConfig,
    config_from_dict,
)
from rerl_jax.host import nonfinite_metric
from rerl_jax.methods import goalgan
from rerl_jax.methods.base import ProposerContext, Tasks
from rerl_jax.rollout import Episode
from rerl_jax.train import make_train
from rerl_jax.types import Trajectory

FAST_GAN = GoalGANConfig(outer_iters=2, discriminator_iters=10, generator_iters=2,
                         pretrain_outer_iters=2, gan_batch_size=32, generator_hidden=(32, 32),
                         discriminator_hidden=(32, 32), replay_size=64)
TINY = TrainConfig(
    env="point_nd", method="goalgan", num_envs=8, total_env_steps=8 * 100 * 3,
    iterations_per_chunk=3, goalgan=FAST_GAN,
    ppo=PPOConfig(policy_hidden=(16,), value_hidden=(16,), unroll_length=10,
                  unrolls_per_update=2, num_minibatches=4, num_updates_per_batch=1))


# --------------------------------------------------------------------------------------------
# Kernels


def test_lsgan_losses_match_hand_computed_values():
    real, labels, fake = jnp.array([0.5, -0.2]), jnp.array([1.0, 0.0]), jnp.array([0.1])
    # (1 − 0.5)², (−1 + 0.2)², (−1 − 0.1)² over the three samples together.
    np.testing.assert_allclose(goalgan.lsgan_discriminator_loss(real, labels, fake),
                               (0.25 + 0.64 + 1.21) / 3, rtol=1e-6)
    np.testing.assert_allclose(goalgan.lsgan_generator_loss(fake, 1.0), 0.81, rtol=1e-6)
    np.testing.assert_allclose(goalgan.lsgan_generator_loss(fake, 0.0), 0.01, rtol=1e-5)


def test_goid_labels_from_success_counts():
    attempts = jnp.array([0.0, 4.0, 4.0, 4.0, 4.0, 8.0])
    successes = jnp.array([0.0, 0.0, 1.0, 3.0, 4.0, 2.0])
    labels = goalgan.goid_labels(attempts, successes, 0.25, 0.75)
    # unattempted, 0 %, 25 % (in), 75 % (in), 100 %, 25 % (in)
    np.testing.assert_array_equal(labels, [0, 0, 1, 1, 0, 1])


def _replay_reference(replay, valid, pointer, goals, accept, min_distance):
    replay, valid = replay.copy(), valid.copy()
    added = []
    for goal, ok in zip(goals, accept, strict=True):
        held = replay[valid]
        far = len(held) == 0 or np.min(np.linalg.norm(held - goal, axis=1)) > min_distance
        take = bool(ok) and far
        if take:
            replay[pointer], valid[pointer] = goal, True
            pointer = (pointer + 1) % len(replay)
        added.append(take)
    return replay, valid, pointer, np.array(added)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_replay_append_equals_a_python_loop(seed):
    rng = np.random.default_rng(seed)
    size = 7  # small, so the ring wraps
    replay = rng.uniform(-2, 2, (size, 2)).astype(np.float32)
    valid = rng.random(size) < 0.5
    goals = rng.uniform(-2, 2, (12, 2)).astype(np.float32)
    goals[5] = goals[4] + 0.01  # a near-duplicate of a goal added in the same call
    accept = (rng.random(12) < 0.8).astype(np.float32)
    accept[4] = accept[5] = 1.0
    got = goalgan.replay_append(jnp.asarray(replay), jnp.asarray(valid), jnp.int32(3),
                                jnp.asarray(goals), jnp.asarray(accept), 0.5)
    want = _replay_reference(replay, valid, 3, goals, accept, 0.5)
    np.testing.assert_array_equal(got[1], want[1])
    np.testing.assert_allclose(np.asarray(got[0])[want[1]], want[0][want[1]])
    assert int(got[2]) == want[2]
    np.testing.assert_array_equal(got[3], want[3])
    assert not bool(got[3][5]), "the near-duplicate is refused"


def test_rejection_sampler_returns_accepted_goals_or_says_how_many_it_could_not_find():
    candidates = jnp.arange(20.0).reshape(10, 2)
    scores = jnp.array([-1.0, 0.5, -0.1, 2.0, 0.0, 0.3, -3.0, 0.9, -0.5, 0.2])
    goals, shortfall = goalgan.rejection_select(candidates, scores, 4)
    np.testing.assert_array_equal(goals, candidates[jnp.array([1, 3, 5, 7])])
    assert float(shortfall) == 0.0
    goals, shortfall = goalgan.rejection_select(candidates, scores, 8)  # only 5 have D > 0
    np.testing.assert_array_equal(goals, candidates[jnp.array([1, 3, 5, 7, 9, 0, 2, 4])])
    np.testing.assert_allclose(float(shortfall), 3 / 8)


@pytest.mark.parametrize("name", ["point_nd", "point_maze", "free_ant", "ant_maze"])
def test_goal_bounds_hold_every_target_and_eval_goal(name):
    env = envs.make(name)
    low, high = env.goal_bounds()
    assert low.shape == high.shape == (env.goal_size,) and np.all(low < high)
    targets = np.asarray(jax.jit(jax.vmap(env.sample_target))(
        jax.random.split(jax.random.PRNGKey(0), 2000)))
    goals = np.concatenate([targets, env.eval_goals()])
    assert np.all(goals >= low - 1e-5) and np.all(goals <= high + 1e-5)
    # The box is tight: the targets come near each of its faces.
    np.testing.assert_allclose(targets.min(0), low, atol=0.2 * (high - low).max())
    np.testing.assert_allclose(targets.max(0), high, atol=0.2 * (high - low).max())


# --------------------------------------------------------------------------------------------
# The proposer's state: a round from a fixed batch of episodes, and the pre-training


def _built(cfg):
    env = envs.make(cfg.env)
    low, high = env.goal_bounds()
    return goalgan.build(cfg, env.goal_size, low, high, env.is_feasible)


def _episode(reached, achieved):
    num_envs = reached.shape[0]
    traj = Trajectory(obs=None, actions=None, achieved=achieved, goal=None, anti_goal=None,
                      target=None, start=None, bootstrap_value=None,
                      done=jnp.zeros(achieved.shape[:2]))
    zeros = jnp.zeros(num_envs)
    return Episode(trajectory=traj, success=zeros, reached_goal=jnp.asarray(reached),
                   final_distance=zeros, terminated=zeros, done_fraction=zeros,
                   final_state=None)


def test_a_round_labels_its_goals_from_the_episodes_and_replays_the_goid_ones():
    cfg = dataclasses.replace(TINY, goalgan=dataclasses.replace(
        FAST_GAN, attempts_per_goal=2, iterations_per_round=2, replay_min_distance=0.0))
    init_state, _, observe = _built(cfg)
    ctx = ProposerContext(cfg=cfg, num_regions=1, threshold=0.5, key_resolution=0.5)
    observe = jax.jit(observe, static_argnums=0)
    state = init_state(ctx, 2, jax.random.PRNGKey(0))
    goals = jnp.array([[1.0, 1.0], [-1.0, 2.0], [2.0, -2.0], [0.5, 0.0]])  # M = 8 // 2
    state = state.replace(ready=jnp.bool_(True), goals=goals)
    achieved = jnp.zeros((8, 5, 2))
    # Env b acts on goal b mod 4. Two iterations, 4 attempts per goal:
    # goal 0: 0/4, goal 1: 1/4, goal 2: 3/4, goal 3: 4/4.
    first = jnp.array([0, 1, 1, 1, 0, 0, 1, 1], bool)
    second = jnp.array([0, 0, 1, 1, 0, 0, 0, 1], bool)
    state = observe(ctx, state, _episode(first, achieved), None, cfg.hp)
    np.testing.assert_array_equal(state.attempts, [2, 2, 2, 2])
    np.testing.assert_array_equal(state.successes, [0, 1, 2, 2])
    assert int(state.round_step) == 1 and float(state.stats["rounds"]) == 0
    np.testing.assert_array_equal(state.goals, goals)  # mid-round: the same goal set
    state = observe(ctx, state, _episode(second, achieved), None, cfg.hp)
    # Round over: rates 0, .25, .75, 1 -> GOID (in [0.1, 0.9]) goals 1 and 2 enter the replay.
    assert float(state.stats["rounds"]) == 1 and int(state.round_step) == 0
    np.testing.assert_allclose(float(state.stats["goid_fraction"]), 0.5)
    held = np.asarray(state.replay)[np.asarray(state.replay_valid)]
    np.testing.assert_array_equal(held, goals[1:3])
    np.testing.assert_array_equal(state.attempts, 0.0)
    assert not np.allclose(state.goals, goals), "a new goal set was drawn"
    assert np.isfinite(float(state.stats["discriminator_loss"]))


def test_pretraining_fits_the_generator_to_the_first_episodes_states():
    """Power: the untrained generator's goals sit at the box's centre (0, 0); after the
    pre-training on states around c = (2, −0.5) they sit around c."""
    cfg = dataclasses.replace(TINY, num_envs=64, goalgan=dataclasses.replace(
        GoalGANConfig(), attempts_per_goal=1, old_goal_fraction=0.0, goal_noise=0.0,
        pretrain_outer_iters=10))
    init_state, _, observe = _built(cfg)
    ctx = ProposerContext(cfg=cfg, num_regions=1, threshold=0.5, key_resolution=0.5)
    state = init_state(ctx, 2, jax.random.PRNGKey(0))
    centre = jnp.array([2.0, -0.5])
    achieved = centre + 0.1 * jax.random.normal(jax.random.PRNGKey(1), (64, 11, 2))
    state = jax.jit(lambda s, e: observe(ctx, s, e, None, cfg.hp))(
        state, _episode(jnp.zeros(64, bool), achieved))
    assert bool(state.ready) and int(state.round_step) == 0
    goals = np.asarray(state.goals)
    assert np.linalg.norm(goals.mean(0) - np.asarray(centre)) < 0.5, goals.mean(0)
    assert np.all(goals.std(0) < 1.0), goals.std(0)


# --------------------------------------------------------------------------------------------
# The methods


@pytest.mark.parametrize("method, sampler", [("goalgan", "generator"),
                                             ("goalgan_ddpg", "rejection")])
def test_goalgan_runs_and_proposes_goals_in_the_goal_box(method, sampler):
    cfg = dataclasses.replace(
        TINY, method=method, goalgan=dataclasses.replace(FAST_GAN, sampler=sampler),
        region_capacity=4, batch_size=16, updates_per_env_step=0.004,
        ddpg=DDPGConfig(actor_hidden=(16,), critic_hidden=(16,)))
    trainer = make_train(cfg)
    runner = trainer.init(jax.random.PRNGKey(0), cfg.hp)
    runner, metrics = trainer.train_chunk(runner, cfg.hp)
    np.testing.assert_array_equal(metrics["goalgan/rounds"], [0, 1, 2])
    # `rerl-jax train` stops a run whose metrics go NaN/inf: none may be NaN by design.
    assert nonfinite_metric(jax.device_get(metrics)) is None, nonfinite_metric(metrics)
    assert float(metrics["goal_to_target"][0]) == 0.0, "first iteration: g = g*"
    assert float(metrics["goal_to_target"][1]) > 0.0, "then the GAN's goals"
    for name in ("success", "goalgan/discriminator_loss", "goalgan/generator_loss",
                 "goalgan/feasible_goals"):
        assert np.all(np.isfinite(np.asarray(metrics[name]))), name
    low, high = trainer.env.goal_bounds()
    goals = np.asarray(runner.proposal.goals)
    assert np.all(goals >= low - 1e-6) and np.all(goals <= high + 1e-6)
    np.testing.assert_array_equal(runner.proposal.anti_goals, 0.0)
    assert 0.0 <= float(trainer.evaluate(runner, jax.random.PRNGKey(2)).success_rate) <= 1.0


def test_goalgan_train_chunk_vmaps_over_seeds_and_goid_bounds():
    trainer = make_train(TINY)
    hps = jax.tree.map(lambda *x: jnp.stack(x), TINY.hp,
                       TINY.hp.set(**{"goalgan.r_min": 0.2, "goalgan.r_max": 0.8}))
    runners = jax.eval_shape(jax.vmap(trainer.init_fn),
                             jax.random.split(jax.random.PRNGKey(0), 2), hps)
    runners, metrics = jax.eval_shape(jax.vmap(trainer.train_chunk_fn), runners, hps)
    assert metrics["goalgan/goid_fraction"].shape == (2, TINY.iterations_per_chunk)
    assert runners.goals.goals.shape == (2, 2, 2)  # M = 8 // 4 goals of G = 2 per seed


@pytest.mark.parametrize("values, message", [
    ({"goalgan": {"sampler": "uniform"}}, "goalgan.sampler must be generator or rejection"),
    ({"goalgan": {"attempts_per_goal": 0}}, "goalgan.attempts_per_goal must be an integer"),
    ({"method": "her", "goalgan": {"replay_size": 5}}, "read by goalgan and goalgan_ddpg only"),
    ({"hp": {"goalgan": {"r_min": 0.8, "r_max": 0.5}}}, "hp.goalgan.r_max must be in"),
])
def test_goalgan_config_errors_are_one_line(values, message):
    with pytest.raises(ConfigError, match=message) as err:
        make_train(config_from_dict(values, TINY))
    assert "\n" not in str(err.value)


def test_an_unconfigured_proposer_says_how_to_build_it():
    with pytest.raises(RuntimeError, match="Method.configure"):
        goalgan.GOALGAN.propose(None, None, None, Tasks(None, None), None, None, 0.0, True, None)


@pytest.mark.slow
def test_goalgan_ddpg_learns_point_nd():
    """Learning, not running: GoalGAN + DDPG reaches the eval goals of point_nd (N = 2).

    192 k env steps at the HGG test's settings, the authors' GAN settings (5 × (200 D, 10 G)
    steps per round), M = 8 goals. On the CPU eval success was 0.68 / 1.00 / 0.70 at 64 k
    steps and 1.00 / 1.00 / — at 192 k (seeds 0 / 1 / 2); HER at these settings: 0.65 at
    128 k. Untrained 0.0–0.2."""
    cfg = dataclasses.replace(
        TINY, method="goalgan_ddpg", goalgan=GoalGANConfig(), num_envs=32,
        total_env_steps=32 * 100 * 60, region_capacity=32, num_regions=5,
        updates_per_env_step=0.02, batch_size=128, iterations_per_chunk=20,
        eval_episodes_per_goal=2, ddpg=DDPGConfig(actor_hidden=(64, 64), critic_hidden=(64, 64)))
    trainer = make_train(cfg)
    runner = trainer.init(jax.random.PRNGKey(0), cfg.hp)
    before = float(trainer.evaluate(runner, jax.random.PRNGKey(1)).success_rate)
    for _ in range(trainer.num_iterations // cfg.iterations_per_chunk):
        runner, metrics = trainer.train_chunk(runner, cfg.hp)
    after = float(trainer.evaluate(runner, jax.random.PRNGKey(1)).success_rate)
    assert before < 0.5
    assert after >= 0.8, (before, after)
    assert float(metrics["goalgan/replay_size"][-1]) > 0, "GOID goals were found and replayed"
