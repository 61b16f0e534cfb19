"""PPO side: GAE against a Python loop, the tanh-Gaussian, the update (compile once, lr = 0,
masks, vmap over hyperparameters), unroll cutting, Sibling Rivalry's pairing and inclusion on a
hand-made batch, config errors, a smoke run per PPO method, and rerl_ppo learning point_nd."""

import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from rerl_jax import methods
from rerl_jax.agents import ppo
from rerl_jax.config import (
    ConfigError,
    DDPGConfig,
    HParams,
    PPOConfig,
    PPOHParams,
    SRConfig,
    SRHParams,
    TrainConfig,
)
from rerl_jax.methods import sr
from rerl_jax.methods.base import ProposerContext
from rerl_jax.rollout import reset_envs
from rerl_jax.train import _unrolls, make_train
from rerl_jax.types import Trajectory, Unrolls

TINY_PPO = PPOConfig(policy_hidden=(16,), value_hidden=(16,), unroll_length=10,
                     unrolls_per_update=2, num_minibatches=4, num_updates_per_batch=2)
TINY = TrainConfig(
    env="point_nd", method="rerl_ppo", num_envs=8, total_env_steps=8 * 100 * 4, region_capacity=16,
    top_z=3, iterations_per_chunk=2, ddpg=DDPGConfig(actor_hidden=(16,), critic_hidden=(16,)),
    ppo=TINY_PPO,
)
O, G, A, U = 3, 2, 2, 5


def _finite(tree):
    return all(bool(np.all(np.isfinite(np.asarray(x)))) for x in jax.tree.leaves(tree))


# ----------------------------------------------------------------------------- GAE


def _gae_reference(rewards, values, discounts, bootstrap, gamma, lam):
    """Plain Python loop over t, per batch column (Schulman et al., 2016, Eq. 16)."""
    steps, batch = rewards.shape
    adv = np.zeros((steps, batch))
    for b in range(batch):
        future = 0.0
        for t in reversed(range(steps)):
            next_value = bootstrap[b] if t == steps - 1 else values[t + 1, b]
            delta = rewards[t, b] + gamma * discounts[t, b] * next_value - values[t, b]
            future = delta + gamma * lam * discounts[t, b] * future
            adv[t, b] = future
    return adv, adv + values


def test_gae_matches_python_loop():
    rng = np.random.default_rng(0)
    steps, batch = 9, 4
    rewards = rng.normal(size=(steps, batch)).astype(np.float32)
    values = rng.normal(size=(steps, batch)).astype(np.float32)
    discounts = (rng.uniform(size=(steps, batch)) > 0.25).astype(np.float32)  # terminals
    bootstrap = rng.normal(size=batch).astype(np.float32)
    for gamma, lam in [(0.9, 0.8), (0.99, 1.0), (0.5, 0.0)]:
        adv, targets = jax.jit(ppo.gae)(rewards, values, discounts, bootstrap, gamma, lam)
        ref_adv, ref_targets = _gae_reference(rewards, values, discounts, bootstrap, gamma, lam)
        np.testing.assert_allclose(adv, ref_adv, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(targets, ref_targets, rtol=1e-5, atol=1e-5)


# ----------------------------------------------------------------------------- the learner


def _state(cfg=PPOConfig(policy_hidden=(8,), value_hidden=(8,), num_minibatches=2,
                         num_updates_per_batch=2)):
    return ppo.init(jax.random.PRNGKey(0), O, G, A, cfg, HParams())


def _batch(key, m=8) -> Unrolls:
    k = jax.random.split(key, 6)
    return Unrolls(
        obs=jax.random.normal(k[0], (m, U + 1, O)), goal=jax.random.normal(k[1], (m, G)),
        anti_goal=jax.random.normal(k[2], (m, G)),
        raw_action=jax.random.normal(k[3], (m, U, A)), log_prob=-jnp.ones((m, U)),
        reward=jax.random.normal(k[4], (m, U)), discount=jnp.ones((m, U)),
        mask=(jax.random.uniform(k[5], (m, U)) > 0.3).astype(jnp.float32),
        episodic_value=jnp.zeros((m, U)), episodic_mask=jnp.zeros((m, U)))


def test_act_log_prob_and_mode():
    state = _state()
    obs, goal = jnp.ones(O), jnp.zeros(G)
    out = ppo.act(state, obs, goal, goal, jax.random.PRNGKey(1), HParams())
    np.testing.assert_allclose(out.action, np.tanh(out.raw_action), rtol=1e-6)
    policy, _ = ppo._networks(state.cfg, A)
    params = np.asarray(policy.apply(state.params.policy,
                                     *ppo._inputs(state, obs, goal, goal)[:2], jnp.zeros(G)))
    loc, raw_scale = params[:A], params[A:]  # brax's NormalTanhDistribution parameters
    scale = np.log1p(np.exp(raw_scale)) + state.cfg.min_std
    u = np.asarray(out.raw_action)
    ref = np.sum(-0.5 * ((u - loc) / scale) ** 2 - np.log(scale) - 0.5 * np.log(2 * np.pi)
                 - np.log(1 - np.tanh(u) ** 2))
    np.testing.assert_allclose(out.log_prob, ref, rtol=1e-4)
    mode = ppo.act(state, obs, goal, goal, jax.random.PRNGKey(1), HParams(), deterministic=True)
    np.testing.assert_allclose(mode.action, np.tanh(loc), rtol=1e-6)


def test_init_std_sets_the_initial_policy_std():
    """ppo.init_std moves only the raw-scale half of the output bias, to softplus⁻¹(s − min_std);
    0 keeps brax's init exactly."""
    base = ppo.init(jax.random.PRNGKey(3), O, G, A, PPOConfig(), HParams())
    small = ppo.init(jax.random.PRNGKey(3), O, G, A, PPOConfig(init_std=0.2), HParams())
    plain, _ = ppo._networks(PPOConfig(), A)
    policy_key = jax.random.split(jax.random.PRNGKey(3))[0]  # as ppo.init splits its key
    chex.assert_trees_all_equal(base.params.policy,
                                plain.init(policy_key, jnp.zeros(O), jnp.zeros(G), jnp.zeros(G)))
    out_base = base.params.policy["params"]["mlp"]["out"]
    out_small = small.params.policy["params"]["mlp"]["out"]
    np.testing.assert_array_equal(out_small["kernel"], out_base["kernel"])
    np.testing.assert_array_equal(out_small["bias"][:A], out_base["bias"][:A])
    np.testing.assert_allclose(np.log1p(np.exp(np.asarray(out_small["bias"][A:]))) + 1e-3, 0.2,
                               rtol=1e-5)
    obs = jax.random.normal(jax.random.PRNGKey(4), (512, O))
    goal = jax.random.normal(jax.random.PRNGKey(5), (512, G))
    raw = plain.apply(small.params.policy, obs, goal, goal)[:, A:]
    assert 0.1 < float(jnp.mean(jax.nn.softplus(raw))) < 0.35  # the weights add a small part
    with pytest.raises(ConfigError, match=r"ppo.init_std must be 0 \(brax's init\) or > "):
        PPOConfig(init_std=0.0005)
    # init_loc_scale scales only the loc half of the output kernel.
    tiny = ppo.init(jax.random.PRNGKey(3), O, G, A, PPOConfig(init_loc_scale=0.01), HParams())
    out_tiny = tiny.params.policy["params"]["mlp"]["out"]
    np.testing.assert_allclose(out_tiny["kernel"][:, :A], 0.01 * out_base["kernel"][:, :A],
                               rtol=1e-6)
    np.testing.assert_array_equal(out_tiny["kernel"][:, A:], out_base["kernel"][:, A:])
    np.testing.assert_array_equal(out_tiny["bias"], out_base["bias"])
    with pytest.raises(ConfigError, match=r"ppo.init_loc_scale must be in \[0, 1\], got 2"):
        PPOConfig(init_loc_scale=2.0)


def test_observe_folds_only_the_live_samples():
    """With masks, ppo.observe's statistics are those of the live samples alone (the trainer
    passes the states before a terminal: a flipped ant's steps after it are left out)."""
    state = _state()
    live = jax.random.normal(jax.random.PRNGKey(6), (4, 6, O))
    frozen = jnp.full((4, 6, O), 3.0)  # a fallen ant's identical states
    mask = jnp.arange(6)[None, :] < jnp.array([6, 2, 4, 1])[:, None]
    obs = jnp.where(mask[..., None], live, frozen)
    goals = obs[..., :G]
    folded = ppo.observe(state, obs, goals, mask, mask)
    ref = ppo.observe(state, live[mask], live[mask][..., :G])
    np.testing.assert_allclose(folded.obs_stats.mean, ref.obs_stats.mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(folded.obs_stats.var, ref.obs_stats.var, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(folded.goal_stats.mean, ref.goal_stats.mean, rtol=1e-5,
                               atol=1e-6)
    unmasked = ppo.observe(state, obs, goals)
    assert not np.allclose(unmasked.obs_stats.mean, ref.obs_stats.mean, atol=1e-3)


def test_policy_ignores_anti_goal_when_conditioned_on_g_only():
    state = _state(PPOConfig(policy_hidden=(8,), value_hidden=(8,), policy_anti_goal=False))
    obs, goal, key = jnp.ones(O), jnp.zeros(G), jax.random.PRNGKey(2)
    a = ppo.act(state, obs, goal, jnp.ones(G), key, HParams())
    b = ppo.act(state, obs, goal, -3 * jnp.ones(G), key, HParams())
    np.testing.assert_array_equal(a.action, b.action)
    assert ppo.value(state, obs, goal, jnp.ones(G)) != ppo.value(state, obs, goal, -jnp.ones(G))


def test_update_compiles_once_and_lr_zero_keeps_params():
    state, hp = _state(), HParams()
    update = jax.jit(chex.assert_max_traces(ppo.update, n=1))
    new, metrics = update(state, _batch(jax.random.PRNGKey(3)), hp, jax.random.PRNGKey(4))
    new, metrics = update(new, _batch(jax.random.PRNGKey(5)), hp, jax.random.PRNGKey(6))
    assert set(metrics) == set(ppo.METRICS)
    assert _finite(metrics) and int(new.step) == 2
    moved = jax.tree.map(lambda a, b: float(jnp.abs(a - b).max()), state.params, new.params)
    assert max(jax.tree.leaves(moved)) > 0
    frozen, _ = update(state, _batch(jax.random.PRNGKey(3)), hp.set(**{"ppo.lr": 0.0}),
                       jax.random.PRNGKey(4))
    chex.assert_trees_all_equal(frozen.params, state.params)


def test_masked_steps_do_not_change_the_update():
    """Steps after an episode's end (mask 0, the step before them terminal) may hold anything."""
    state, hp = _state(), HParams()
    batch = _batch(jax.random.PRNGKey(7))
    off = jnp.cumsum(batch.mask == 0, axis=1) > 0  # from the first masked step on
    next_off = jnp.concatenate([off[:, 1:], jnp.zeros_like(off[:, :1])], axis=1)
    batch = batch._replace(mask=(~off).astype(jnp.float32),
                           discount=jnp.where(next_off & ~off, 0.0, 1.0))
    # A behaviour log-prob of -1e3 would overflow exp(log-ratio) if it were not masked first.
    noisy = batch._replace(reward=jnp.where(off, 1e3, batch.reward),
                           raw_action=jnp.where(off[..., None], 5.0, batch.raw_action),
                           log_prob=jnp.where(off, -1e3, batch.log_prob))

    def grad(b):
        return jax.grad(lambda p: ppo.loss(p, state, b, hp, jax.random.PRNGKey(0))[0])(
            state.params)

    assert bool(off.any())
    chex.assert_trees_all_close(grad(batch), grad(noisy), atol=1e-5)


def test_fully_masked_minibatches_make_no_step():
    """A batch with no live step leaves parameters and Adam state exactly as they were."""
    state, hp = _state(), HParams(ppo=PPOHParams(lr=1e-3))
    batch = _batch(jax.random.PRNGKey(11))
    dead = batch._replace(mask=jnp.zeros_like(batch.mask))
    new, _ = ppo.update(state, dead, hp, jax.random.PRNGKey(12))
    chex.assert_trees_all_equal(new.params, state.params)
    chex.assert_trees_all_equal(new.opt_state, state.opt_state)


def _adapt_reference(scale, kl, lr, desired):
    """rsl_rl's adaptive schedule on the rate lr·scale, written out (ppo.lr_schedule)."""
    if lr == 0:
        return scale
    rate = lr * scale
    if kl > 2 * desired:
        rate = max(rate / 1.5, min(1e-5, lr))
    elif kl < desired / 2:
        rate = min(rate * 1.5, max(1e-2, lr))
    return rate / lr


def test_adapt_lr_scale_matches_the_rule_on_random_inputs():
    rng = np.random.default_rng(0)
    for _ in range(300):
        kl = float(np.exp(rng.uniform(-9, 1)))
        lr = float(rng.choice([0.0, 1e-6, 3e-4, 1e-3, 5e-2]))
        desired = float(rng.choice([1e-3, 1e-2, 0.05]))
        # A rate inside its range, where the rule keeps it from the first update (scale 1) on.
        low, high = min(1e-5, lr), max(1e-2, lr)
        scale = float(np.exp(rng.uniform(np.log(low), np.log(high)))) / lr if lr else 1.0
        got = float(ppo.adapt_lr_scale(jnp.float32(scale), jnp.float32(kl), jnp.float32(lr),
                                       jnp.float32(desired)))
        want = _adapt_reference(scale, kl, lr, desired)
        # Inside the range a step is exactly ×1.5 or ÷1.5; clipped at its edge where it leaves.
        np.testing.assert_allclose(got, want, rtol=1e-5, err_msg=str((scale, kl, lr, desired)))


def test_adaptive_lr_follows_the_steps_kl_and_is_carried_between_updates():
    """Under adaptive_kl the KL is measured from the update's starting policy, so the first
    step always sees 0 (×1.5) whatever the behaviour log-probs (here −1, far from the policy's);
    a desired KL far below the steps' then divides the rate by 1.5 a step, one far above raises
    it by 1.5 a step up to 1e-2; the scale is carried across updates, kept by a dead batch, and
    `fixed` stays at hp.ppo.lr."""
    cfg = PPOConfig(policy_hidden=(8,), value_hidden=(8,), num_minibatches=2,
                    num_updates_per_batch=2, lr_schedule="adaptive_kl")
    batch = _batch(jax.random.PRNGKey(13))

    def run(cfg, desired, n=2, state=None, data=batch):
        hp = HParams(ppo=PPOHParams(lr=1e-3, desired_kl=desired))
        s, lrs = (_state(cfg) if state is None else state), []
        for i in range(n):
            s, metrics = jax.jit(ppo.update)(s, data, hp, jax.random.PRNGKey(20 + i))
            lrs.append(float(metrics["lr"]))
        return s, lrs

    fixed, lrs = run(dataclasses.replace(cfg, lr_schedule="fixed"), 1e-9)
    assert float(fixed.lr_scale) == 1.0 and lrs == [pytest.approx(1e-3, rel=1e-6)] * 2
    low, lrs = run(cfg, 1e-9)  # per update of 4 steps: ×1.5, then ÷1.5 three times
    np.testing.assert_allclose(float(low.lr_scale), 1.5 ** (-2 * 2), rtol=1e-5)
    np.testing.assert_allclose(lrs[0], 1e-3 * (1.5 + 1 + 1 / 1.5 + 1 / 1.5 ** 2) / 4, rtol=1e-5)
    high, lrs = run(cfg, 1e6)
    np.testing.assert_allclose(float(high.lr_scale), 10.0, rtol=1e-5)  # 1e-2 / 1e-3, the cap
    np.testing.assert_allclose(lrs[0], 1e-3 * sum(1.5 ** k for k in range(1, 5)) / 4, rtol=1e-5)
    dead = batch._replace(mask=jnp.zeros_like(batch.mask))
    kept, _ = run(cfg, 1e-9, n=1, state=low, data=dead)
    assert float(kept.lr_scale) == float(low.lr_scale)


def test_update_vmaps_over_hyperparameters():
    state = _state()
    hps = jax.tree.map(lambda *x: jnp.stack(x), HParams(ppo=PPOHParams(lr=0.0)),
                       HParams(ppo=PPOHParams(lr=1e-3)))
    batch = _batch(jax.random.PRNGKey(8))
    new, _ = jax.vmap(ppo.update, in_axes=(None, None, 0, None))(
        state, batch, hps, jax.random.PRNGKey(9))
    first = jax.tree.map(lambda x: x[0], new.params)
    chex.assert_trees_all_equal(first, state.params)
    assert not np.allclose(jax.tree.leaves(new.params)[0][1], jax.tree.leaves(state.params)[0])


def test_unrolls_cut_each_env_into_consecutive_pieces():
    num_envs, length, unroll = 2, 6, 3
    obs = jnp.arange(num_envs * (length + 1), dtype=jnp.float32).reshape(num_envs, length + 1, 1)
    per_step = jnp.arange(num_envs * length, dtype=jnp.float32).reshape(num_envs, length)
    goals = jnp.array([[1.0, 1.0], [2.0, 2.0]])
    batch = _unrolls(obs, goals, -goals, per_step[..., None], per_step, per_step, per_step,
                     per_step, per_step, per_step, unroll)
    assert batch.obs.shape == (4, unroll + 1, 1)
    for b in range(num_envs):
        for k in range(length // unroll):
            row = b * (length // unroll) + k
            np.testing.assert_array_equal(batch.obs[row, :, 0], obs[b, k * unroll:(k + 1) * unroll
                                                                   + 1, 0])
            np.testing.assert_array_equal(batch.reward[row], per_step[b, k * unroll:(k + 1)
                                                                      * unroll])
            np.testing.assert_array_equal(batch.goal[row], goals[b])


# ----------------------------------------------------------------------------- Sibling Rivalry


def _hand_made_pairs():
    """Two sibling pairs, T = 3, G = 2, δ = 0.5. Pair 0 (g = 0): nobody succeeds, env 0 ends
    closer. Pair 1 (g = (10, 0)): env 2 succeeds at t = 1 (φ(s_2) = (9.8, 0))."""
    achieved = jnp.array([
        [[5, 0], [4, 0], [3, 0], [2, 0]],
        [[5, 0], [5, 1], [5, 2], [5, 3]],
        [[5, 0], [7, 0], [9.8, 0], [6, 0]],
        [[5, 0], [6, 0], [6, 1], [6, 2]],
    ], jnp.float32)
    goals = jnp.array([[0, 0], [0, 0], [10, 0], [10, 0]], jnp.float32)
    num_envs, steps = achieved.shape[0], achieved.shape[1] - 1
    return Trajectory(obs=jnp.zeros((num_envs, steps + 1, 2)), actions=jnp.zeros((num_envs, steps,
                                                                                  2)),
                      achieved=achieved, goal=goals, anti_goal=jnp.zeros_like(goals),
                      target=goals, start=achieved[:, 0], bootstrap_value=jnp.zeros(num_envs))


def _ctx(timing):
    cfg = TrainConfig(sr=SRConfig(reward_timing=timing))
    return ProposerContext(cfg=cfg, num_regions=1, threshold=0.5, key_resolution=0.5)


def _shaped(p, g, ag):
    return min(0.0, -np.linalg.norm(p - g) + np.linalg.norm(p - ag))


@pytest.mark.parametrize("timing", ["final", "dense"])
def test_sibling_anti_goals_inclusion_and_rewards(timing):
    traj = _hand_made_pairs()
    labels = sr.finish_episode(_ctx(timing), traj, HParams(sr=SRHParams(epsilon=3.0), gamma=0.9))
    # Each env's anti-goal is its sibling's final achieved goal (g itself on success).
    np.testing.assert_allclose(labels.anti_goals, [[5, 3], [2, 0], [6, 2], [10, 0]])
    # By hand: pair 0, env 0 is closer (2 < √34), not within ε = 3 of env 1 (‖(2,0)−(5,3)‖ =
    # 4.24), no success: excluded; env 1 (farther) included. Pair 1: env 2 closer, succeeded:
    # included; env 3 farther: included.
    include = np.array([0, 1, 1, 1], np.float32)
    alive = np.array([[1, 1, 1], [1, 1, 1], [1, 1, 0], [1, 1, 1]], np.float32)
    np.testing.assert_array_equal(labels.mask, alive * include[:, None])
    achieved, goals, anti = map(np.asarray, (traj.achieved, traj.goal, labels.anti_goals))
    expected = np.zeros((4, 3))
    for b in range(4):
        end = 1 if b == 2 else 2
        for t in range(end + 1):
            shaped = _shaped(achieved[b, t + 1], goals[b], anti[b])
            if timing == "dense" or t == end:
                expected[b, t] = shaped
        if b == 2:
            expected[b, end] += 1.0  # the success bonus at the terminal step
    np.testing.assert_allclose(labels.rewards * alive, expected, atol=1e-5)
    if timing == "final":
        np.testing.assert_array_equal(np.asarray(labels.discounts)[[0, 1, 3], 2], 0.0)  # time limit
        assert float(labels.gamma) == 1.0
    else:
        np.testing.assert_array_equal(np.asarray(labels.discounts)[[0, 1, 3]], 1.0)  # bootstrapped
        assert float(labels.gamma) == pytest.approx(0.9)
    assert labels.discounts[2, 1] == 0.0  # env 2 terminates on success
    # With a large ε the closer sibling is kept too.
    wide = sr.finish_episode(_ctx(timing), traj, HParams(sr=SRHParams(epsilon=100.0)))
    np.testing.assert_array_equal(wide.mask, alive)


def test_sibling_resets_share_their_task():
    env = envs.make("point_nd")
    state = jax.jit(lambda key: reset_envs(env, key, 6, sibling_pairs=True))(
        jax.random.PRNGKey(0))
    for name in ("target", "start"):
        x = np.asarray(state.info[name])
        np.testing.assert_array_equal(x[0::2], x[1::2])
        assert not np.allclose(x[0], x[2])
    np.testing.assert_array_equal(sr.siblings(jnp.arange(6)), [1, 0, 3, 2, 5, 4])


# ----------------------------------------------------------------------------- step labels


def _dense_reference(achieved, goal, threshold):
    distance = float(np.linalg.norm(achieved - goal))
    return 1.0 if distance <= threshold else -distance


@pytest.mark.parametrize("cost, penalty, hop, tilt", [
    (0.0, 0.0, 0.0, 0.0), (0.3, 0.0, 0.0, 0.0), (0.3, 2.0, 0.0, 0.0), (0.0, 0.0, 0.5, 0.1),
    (0.3, 2.0, 0.5, 0.1)])
def test_step_labels_match_python_loop_with_action_cost(cost, penalty, hop, tilt):
    """r_t = reward − c·‖a_t‖² − c_z·m_z − c_ω·m_ω (m the body motion of s_{t+1}), and a terminal
    step pays no body-motion cost and adds γ·V_fail with V_fail = (r_fail − p − c·A)/(1 − γ),
    r_fail the dense reward at ḡ (the floor): against a loop over (b, t)."""
    from rerl_jax.goals import dense_reward  # noqa: PLC0415
    from rerl_jax.train import ppo_step_labels  # noqa: PLC0415

    rng = np.random.default_rng(3)
    b, length, g, a, gamma, threshold = 3, 6, 2, 4, 0.9, 0.8
    achieved = rng.normal(size=(b, length + 1, g)).astype(np.float32)
    goals = rng.normal(size=(b, g)).astype(np.float32)
    achieved[0, 2] = goals[0] + 0.1  # one success inside δ
    anti_goals = rng.normal(size=(b, g)).astype(np.float32)
    actions = rng.uniform(-1, 1, size=(b, length, a)).astype(np.float32)
    terminal = np.zeros((b, length), bool)
    terminal[1, 3] = terminal[2, 5] = True
    live = ~np.cumsum(np.concatenate([np.zeros((b, 1), bool), terminal[:, :-1]], 1), 1).astype(
        bool)
    motion = rng.uniform(0, 3, size=(b, length, 2)).astype(np.float32)
    hp = HParams(gamma=gamma, ppo=PPOHParams(action_cost=cost, hop_cost=hop, tilt_cost=tilt))
    labels = ppo_step_labels(jnp.asarray(achieved), jnp.asarray(actions), jnp.asarray(live),
                             jnp.asarray(terminal), jnp.asarray(goals), jnp.asarray(anti_goals),
                             hp, dense_reward, threshold, "floor", penalty, jnp.asarray(motion))
    expected = np.zeros((b, length))
    for i in range(b):
        floor = -float(np.linalg.norm(anti_goals[i] - goals[i]))  # never a success
        v_fail = (floor - penalty - cost * a) / (1 - gamma)
        for t in range(length):
            r = _dense_reference(achieved[i, t + 1], goals[i], threshold)
            r -= cost * float(np.sum(actions[i, t] ** 2))
            if terminal[i, t]:
                expected[i, t] = r + gamma * v_fail
            else:
                expected[i, t] = r - hop * motion[i, t, 0] - tilt * motion[i, t, 1]
    np.testing.assert_allclose(labels.rewards, expected, rtol=1e-5, atol=1e-4)
    np.testing.assert_array_equal(labels.discounts, 1.0 - terminal)
    np.testing.assert_array_equal(labels.mask, live.astype(np.float32))


def test_step_costs_are_traced_and_move_the_learner(monkeypatch):
    """hp.ppo.action_cost, hop_cost and tilt_cost are traced hyperparameters: each at 0 and 2
    runs one compiled chunk and reaches the update (the parameters differ). The body-motion
    costs read env.body_motion of the states the steps reach: here a point mass whose "body
    motion" is its squared velocity, so hop_sq / tilt_sq are positive (the point envs' own
    body_motion is 0: test_envs)."""
    from envs.point_nd import PointND  # noqa: PLC0415

    class MovingPoint(PointND):
        def body_motion(self, obs):
            return jnp.square(obs[self.n_dims:self.n_dims + 2])  # [v_0², v_1²]

    monkeypatch.setitem(envs.ENVS, "moving_point", MovingPoint)
    cfg = dataclasses.replace(TINY, env="moving_point", total_env_steps=8 * 100 * 2,
                              iterations_per_chunk=1)
    trainer = make_train(cfg)
    zero = dict.fromkeys(("action_cost", "hop_cost", "tilt_cost"), jnp.float32(0))

    def chunk(**costs):
        hp = cfg.hp.replace(ppo=cfg.hp.ppo.replace(**{**zero, **costs}))
        runner, metrics = trainer.train_chunk(trainer.init(jax.random.PRNGKey(1), hp), hp)
        # the batch's mean ‖a‖² over point_nd's A = 2 action dims, each a ∈ [−1, 1]
        assert 0.05 < float(np.mean(metrics["action_sq"])) < A
        assert float(np.mean(metrics["hop_sq"])) > 0 and float(np.mean(metrics["tilt_sq"])) > 0
        return jax.tree.leaves(runner.learner.params)

    free = chunk()
    for name in zero:
        priced = chunk(**{name: jnp.float32(2)})
        assert any(not np.allclose(x, y) for x, y in zip(free, priced, strict=True)), name
    assert trainer.train_chunk._cache_size() == 1


# ----------------------------------------------------------------------------- config errors


@pytest.mark.parametrize("overrides, message", [
    (dict(ppo=dataclasses.replace(TINY_PPO, unroll_length=30)), "must divide the episode"),
    (dict(ppo=dataclasses.replace(TINY_PPO, unrolls_per_update=3)), "update period"),
    (dict(ppo=dataclasses.replace(TINY_PPO, episodic_values=True)), "episodic_values updates"),
    (dict(ppo=dataclasses.replace(TINY_PPO, num_minibatches=5)), "num_minibatches"),
    (dict(method="sr", num_envs=7, ppo=dataclasses.replace(TINY_PPO, unrolls_per_update=0)),
     "even"),
    (dict(method="sr", hp=HParams(ppo=PPOHParams(action_cost=0.1))),
     "hp.ppo.action_cost is for PPO on the step reward; sr labels its episodes itself"),
    (dict(hp=HParams(ppo=PPOHParams(action_cost=-0.5))),
     r"hp.ppo.action_cost must be a finite number >= 0, got -0.5"),
    (dict(method="sr", hp=HParams(ppo=PPOHParams(hop_cost=0.5))),
     "hp.ppo.hop_cost is for PPO on the step reward; sr labels its episodes itself"),
    (dict(ppo=dataclasses.replace(TINY_PPO, episodic_values=True, unrolls_per_update=0),
          hp=HParams(ppo=PPOHParams(tilt_cost=0.1))),
     "hp.ppo.tilt_cost is for PPO on the step reward; ppo.episodic_values' targets"),
    (dict(hp=HParams(ppo=PPOHParams(tilt_cost=float("inf")))),
     r"hp.ppo.tilt_cost must be a finite number >= 0, got inf"),
    (dict(ppo=dataclasses.replace(TINY_PPO, episodic_values=True, unrolls_per_update=0),
          hp=HParams(ppo=PPOHParams(action_cost=0.1))),
     "episodic_values' targets \\(the memory's values\\) carry no cost"),
    (dict(hp=HParams(ppo=PPOHParams(desired_kl=0.0))),
     r"hp.ppo.desired_kl must be a finite number > 0, got 0.0"),
])
def test_config_errors_are_one_line(overrides, message):
    with pytest.raises(ConfigError, match=message) as err:
        make_train(dataclasses.replace(TINY, **overrides))
    assert "\n" not in str(err.value)


# ----------------------------------------------------------------------------- trainer


@pytest.fixture(scope="module")
def tiny_rerl_ppo():
    trainer = make_train(TINY)
    return trainer, trainer.init(jax.random.PRNGKey(0), TINY.hp)


def test_rerl_ppo_chunk_compiles_once(tiny_rerl_ppo):
    trainer, runner = tiny_rerl_ppo
    shapes = jax.tree.map(jnp.shape, runner)
    train_chunk = jax.jit(chex.assert_max_traces(trainer.train_chunk_fn, n=1))
    for _ in range(2):
        runner, metrics = train_chunk(runner, TINY.hp)
    assert jax.tree.map(jnp.shape, runner) == shapes
    for name in ppo.METRICS:
        assert metrics[name].shape == (TINY.iterations_per_chunk,), name
    assert _finite({k: v for k, v in metrics.items() if not k.startswith("region")})
    assert bool(jnp.all(runner.memory.valid.any(axis=1)))  # the episodes went into the regions
    # 100 steps in periods of 20: 5 updates of 2 epochs x 4 minibatches per iteration.
    assert trainer.updates_per_iteration == 5 * 2 * 4
    assert int(runner.learner.step) == 2 * TINY.iterations_per_chunk * 5
    result = trainer.evaluate(runner, jax.random.PRNGKey(2))
    assert 0.0 <= float(result.success_rate) <= 1.0


@pytest.mark.parametrize("overrides", [
    dict(method="sr", ppo=dataclasses.replace(TINY_PPO, unrolls_per_update=0)),
    dict(method="sr"),  # TINY_PPO's period of 20 steps: sr ignores it, one update an episode
    dict(method="rerl_ppo", ppo=dataclasses.replace(TINY_PPO, unrolls_per_update=0,
                                                    episodic_values=True)),
], ids=["sr", "sr-period-ignored", "rerl_ppo-episodic"])
def test_smoke_once_per_episode(overrides):
    cfg = dataclasses.replace(TINY, **overrides)
    trainer = make_train(cfg)
    runner = trainer.init(jax.random.PRNGKey(1), cfg.hp)
    runner, metrics = trainer.train_chunk(runner, cfg.hp)
    assert _finite({k: v for k, v in metrics.items() if not k.startswith("region")})
    assert _finite(runner.learner)
    assert int(runner.learner.step) == cfg.iterations_per_chunk  # one update per episode
    if cfg.method == "sr":
        assert "sr/included" in metrics and runner.memory.valid.shape == (1, 1)
        assert not bool(runner.memory.valid.any())  # SR stores nothing
    else:
        assert float(metrics["episodic_loss"][-1]) > 0  # the memory values reached the loss
    result = trainer.evaluate(runner, jax.random.PRNGKey(2))
    assert 0.0 <= float(result.success_rate) <= 1.0


def test_methods_are_registered_with_their_learner():
    assert methods.get("rerl_ppo").learner == "ppo" and methods.get("sr").learner == "ppo"
    assert methods.get("rerl_ppo").propose is methods.get("rerl").propose
    assert not methods.get("sr").policy_anti_goal and methods.get("sr").sibling_pairs


LEARN = dataclasses.replace(
    TINY, num_envs=32, total_env_steps=32 * 100 * 100, region_capacity=32, top_z=10,
    iterations_per_chunk=20, eval_episodes_per_goal=2,
    ppo=PPOConfig(policy_hidden=(64, 64), value_hidden=(64, 64), unroll_length=10,
                  unrolls_per_update=2, num_minibatches=4, num_updates_per_batch=4))


def _learning_run(cfg: TrainConfig, seed: int = 0) -> tuple[float, float]:
    trainer = make_train(cfg)
    runner = trainer.init(jax.random.PRNGKey(seed), cfg.hp)
    before = float(trainer.evaluate(runner, jax.random.PRNGKey(1)).success_rate)
    for _ in range(trainer.num_iterations // cfg.iterations_per_chunk):
        runner, _ = trainer.train_chunk(runner, cfg.hp)
    return before, float(trainer.evaluate(runner, jax.random.PRNGKey(1)).success_rate)


@pytest.mark.slow
def test_rerl_ppo_learns_point_nd():
    """Learning, not running: RERL + PPO reaches the eval goals of point_nd (N = 2).

    320 k env steps in 5 updates per episode (unrolls of 10, 2 per update), default PPO
    coefficients (lr 1e-3, entropy 0.01), 30–60 s on 2 shared CPU cores, most of it compiling.
    An untrained policy succeeds on 0.0–0.1 of the eval goals; trained, seeds 0–4 reached
    1.00, 1.00, 1.00, 1.00, 0.93 at this budget (docs/ALGORITHM.md §14).
    """
    before, after = _learning_run(LEARN)
    assert before < 0.5
    assert after >= 0.8, (before, after)


@pytest.mark.parametrize("method", ["rerl_ppo", "sr"])
def test_train_chunk_vmaps_over_seeds_and_hyperparameters(method):
    """Sweeps vmap `train_chunk_fn(runner, hp)` over runs: it must trace batched (checked with
    eval_shape, which traces without compiling) with PPO coefficients as traced leaves."""
    cfg = dataclasses.replace(TINY, method=method, ppo=dataclasses.replace(
        TINY_PPO, unrolls_per_update=0 if method == "sr" else 2))
    trainer = make_train(cfg)
    hps = jax.tree.map(lambda *x: jnp.stack(x), cfg.hp.set(**{"ppo.lr": 1e-3, "sr.epsilon": 1.0}),
                       cfg.hp.set(**{"ppo.lr": 3e-4, "ppo.entropy_cost": 0.0}))
    runners = jax.eval_shape(jax.vmap(trainer.init_fn), jax.random.split(jax.random.PRNGKey(0),
                                                                         2), hps)
    runners, metrics = jax.eval_shape(jax.vmap(trainer.train_chunk_fn), runners, hps)
    assert metrics["actor_loss"].shape == (2, cfg.iterations_per_chunk)
    assert runners.iteration.shape == (2,)


def test_gradient_clip_scales_to_the_global_norm_and_inf_is_off():
    from rerl_jax.agents.ppo import _clip_by_global_norm  # noqa: PLC0415

    rng = np.random.default_rng(0)
    grads = {"a": jnp.asarray(rng.normal(size=(3, 4))), "b": jnp.asarray(rng.normal(size=5))}
    norm = np.sqrt(sum(np.sum(np.square(np.asarray(g))) for g in grads.values()))
    clip = jax.jit(_clip_by_global_norm)
    clipped, got = clip(grads, 0.5)
    np.testing.assert_allclose(got, norm, rtol=1e-6)
    for name, g in grads.items():
        np.testing.assert_allclose(clipped[name], np.asarray(g) * 0.5 / norm, rtol=1e-5)
    for max_norm in (jnp.inf, 2 * norm):
        same, _ = clip(grads, max_norm)
        for name, g in grads.items():
            np.testing.assert_allclose(same[name], g, rtol=1e-6)


@pytest.mark.parametrize("order", ["before", "after"])
def test_normaliser_update_after_starts_the_update_from_the_collecting_policy(order):
    """ppo.normaliser_update: with lr 0 the networks never move, so the probability ratio is
    1 (approx KL 0, nothing clipped) exactly when the update reads the statistics the data was
    collected under ('after'); 'before' (brax's order) folds first, and the first fold moves
    the statistics away from their initial (0, 1)."""
    cfg = dataclasses.replace(TINY, iterations_per_chunk=1,
                              ppo=dataclasses.replace(TINY_PPO, normaliser_update=order))
    hp = cfg.hp.set(**{"ppo.lr": 0.0})
    trainer = make_train(cfg)
    runner = trainer.init(jax.random.PRNGKey(0), hp)
    runner, metrics = trainer.train_chunk(runner, hp)
    kl = float(metrics["approx_kl"][0])
    if order == "after":
        assert kl < 1e-10 and float(metrics["clip_fraction"][0]) == 0.0
    else:
        assert kl > 1e-4
    # The fold happened either way: the statistics left their initial mean 0.
    assert float(jnp.abs(runner.learner.obs_stats.mean).max()) > 0.0


def test_trained_goal_statistics_fold_the_updates_goals_and_anti_goals():
    """ppo.goal_stats_from='trained' (session 33): after one episode the goal statistics are
    those of the iteration's goals and anti-goals (each update folds the same (B, G) pair),
    not of the achieved goals."""
    cfg = dataclasses.replace(TINY, iterations_per_chunk=1,
                              ppo=dataclasses.replace(TINY_PPO, goal_stats_from="trained"))
    trainer = make_train(cfg)
    runner, _ = trainer.train_chunk(trainer.init(jax.random.PRNGKey(0), cfg.hp), cfg.hp)
    memory, stats = runner.memory, runner.learner.goal_stats
    valid = np.asarray(memory.valid)
    seen = np.concatenate([np.asarray(memory.goal)[valid], np.asarray(memory.anti_goal)[valid]])
    assert len(seen) == 2 * cfg.num_envs
    updates = float(stats.count) / len(seen)  # one fold per update of the episode
    assert updates == round(updates) >= 1
    np.testing.assert_allclose(stats.mean, seen.mean(axis=0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(stats.var, seen.var(axis=0), rtol=1e-4, atol=1e-6)
    with pytest.raises(ConfigError, match="ppo.goal_stats_from must be achieved or trained"):
        PPOConfig(goal_stats_from="visited")
