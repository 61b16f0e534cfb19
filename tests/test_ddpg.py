"""DDPG learner: losses against a numpy reference, Polyak, the episodic switch, compile-once,
vmap over hyperparameters, acting, and a small learning problem."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rerl_jax.agents import ddpg
from rerl_jax.config import DDPGHParams, HParams
from rerl_jax.types import Transition

O, G, A = 2, 1, 1  # tiny sizes for the hand-made networks
TINY = ddpg.DDPGConfig(
    actor_hidden=(3,), critic_hidden=(3,), reward_min=-1.0, reward_max=0.0, input_clip=50.0
)


def _random_batch(key, m, obs_size=O, goal_size=G, action_size=A) -> Transition:
    k = jax.random.split(key, 8)
    return Transition(
        obs=2.0 * jax.random.normal(k[0], (m, obs_size)),
        action=jax.random.uniform(k[1], (m, action_size), minval=-1.0, maxval=1.0),
        reward=-jax.random.uniform(k[2], (m,)),
        next_obs=2.0 * jax.random.normal(k[3], (m, obs_size)),
        discount=(jax.random.uniform(k[4], (m,)) > 0.2).astype(jnp.float32),
        goal=jax.random.normal(k[5], (m, goal_size)),
        anti_goal=jax.random.normal(k[6], (m, goal_size)),
        episodic_value=-5.0 * jax.random.uniform(k[7], (m,)),
        episodic_mask=(jnp.arange(m) % 3 == 0).astype(jnp.float32),
        relabelled=jnp.arange(m) % 2 == 0,
    )


def _dense(rng, n_in, n_out):
    return {"kernel": rng.normal(size=(n_in, n_out)), "bias": rng.normal(size=n_out)}


def _hand_made_state(hp) -> ddpg.DDPGState:
    """Tiny networks with explicit parameters and normaliser statistics that exercise the
    std floor (var 1e-6) and both clips."""
    rng = np.random.default_rng(0)

    def mlp(n_in, n_out):
        tree = {"params": {"mlp": {"hidden_0": _dense(rng, n_in, 3), "out": _dense(rng, 3, n_out)}}}
        return jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), tree)

    state = ddpg.init(jax.random.key(0), O, G, A, TINY, hp)
    return state.replace(
        actor_params=mlp(O + 2 * G, A),
        critic_params=mlp(O + 2 * G + A, 1),
        target_actor_params=mlp(O + 2 * G, A),
        target_critic_params=mlp(O + 2 * G + A, 1),
        obs_stats=ddpg.RunningStats(jnp.array([1.0, -2.0]), jnp.array([4.0, 1e-6]), jnp.array(9.0)),
        goal_stats=ddpg.RunningStats(jnp.array([0.5]), jnp.array([0.25]), jnp.array(9.0)),
    )


# ----------------------------------------------------------------------------- numpy reference

_update = jax.jit(ddpg.update)


def _np(tree):
    return jax.tree.map(lambda x: np.asarray(x, np.float64), tree)


def _np_mlp(params, x):
    layers = params["params"]["mlp"]
    for i in range(len(layers) - 1):
        x = np.maximum(x @ layers[f"hidden_{i}"]["kernel"] + layers[f"hidden_{i}"]["bias"], 0.0)
    return x @ layers["out"]["kernel"] + layers["out"]["bias"]


def _np_norm(x, stats, cfg):
    x = np.clip(x, -cfg.input_clip, cfg.input_clip)
    std = np.sqrt(np.maximum(stats.var, cfg.norm_eps**2))
    return np.clip((x - stats.mean) / std, -cfg.norm_clip, cfg.norm_clip)


def _np_critic_loss(state, batch, hp):
    s, b, cfg = _np(state), _np(batch), state.cfg
    obs, next_obs = _np_norm(b.obs, s.obs_stats, cfg), _np_norm(b.next_obs, s.obs_stats, cfg)
    g, ag = _np_norm(b.goal, s.goal_stats, cfg), _np_norm(b.anti_goal, s.goal_stats, cfg)
    next_a = np.tanh(_np_mlp(s.target_actor_params, np.concatenate([next_obs, g, ag], -1)))
    next_q = _np_mlp(s.target_critic_params, np.concatenate([next_obs, g, ag, next_a], -1))[:, 0]
    y = b.reward + hp.gamma * b.discount * next_q
    y = np.clip(y, cfg.reward_min / (1 - hp.gamma), cfg.reward_max / (1 - hp.gamma))
    q = _np_mlp(s.critic_params, np.concatenate([obs, g, ag, b.action], -1))[:, 0]
    episodic = np.mean(b.episodic_mask * (q - b.episodic_value) ** 2)
    return np.mean((q - y) ** 2) + hp.episodic_weight * episodic, episodic, y


def test_critic_loss_matches_numpy():
    hp = HParams(gamma=0.9, episodic_weight=0.3)
    state = _hand_made_state(hp)
    batch = _random_batch(jax.random.key(1), 64)
    batch = batch._replace(
        obs=batch.obs.at[0, 0].set(1e3),  # hits input_clip, then norm_clip
        reward=batch.reward.at[1].set(-50.0),  # below reward_min / (1 − γ) = −10
    )
    expected, episodic, y = _np_critic_loss(state, batch, hp)
    assert np.any(y == 0.0) and np.any(np.isclose(y, -10.0))  # both clips of the target are active
    assert np.any((y < 0.0) & (y > -10.0))

    loss, aux = ddpg.critic_loss(state.critic_params, state, batch, hp)
    np.testing.assert_allclose(loss, expected, rtol=1e-5)
    np.testing.assert_allclose(aux["episodic_loss"], episodic, rtol=1e-5)
    np.testing.assert_allclose(aux["target_mean"], y.mean(), rtol=1e-5)
    _, metrics = _update(state, batch, hp)  # metrics report the loss before the step
    np.testing.assert_allclose(metrics["critic_loss"], expected, rtol=1e-5)


def test_actor_loss_matches_numpy():
    hp = HParams(ddpg=DDPGHParams(action_l2=0.7))
    state = _hand_made_state(hp)
    batch = _random_batch(jax.random.key(2), 32)
    s, b = _np(state), _np(batch)
    obs = _np_norm(b.obs, s.obs_stats, TINY)
    g, ag = _np_norm(b.goal, s.goal_stats, TINY), _np_norm(b.anti_goal, s.goal_stats, TINY)
    a = np.tanh(_np_mlp(s.actor_params, np.concatenate([obs, g, ag], -1)))
    q = _np_mlp(s.critic_params, np.concatenate([obs, g, ag, a], -1))[:, 0]
    expected = -q.mean() + hp.ddpg.action_l2 * np.mean(a**2)
    np.testing.assert_allclose(
        ddpg.actor_loss(state.actor_params, state, batch, hp), expected, rtol=1e-5
    )


def test_polyak_update():
    hp = HParams(ddpg=DDPGHParams(tau=0.3))
    state = _hand_made_state(hp)  # targets differ from the online networks
    new, _ = _update(state, _random_batch(jax.random.key(3), 16), hp)
    for online, old, target in [
        (new.actor_params, state.target_actor_params, new.target_actor_params),
        (new.critic_params, state.target_critic_params, new.target_critic_params),
    ]:
        expected = jax.tree.map(lambda n, o: 0.7 * o + 0.3 * n, online, old)
        chex.assert_trees_all_close(target, expected, rtol=1e-6, atol=1e-7)
    assert int(new.step) == 1


def test_episodic_weight_zero_is_exactly_off():
    state = _hand_made_state(HParams())
    batch = _random_batch(jax.random.key(4), 32)
    # Garbage where the mask is off must not matter either.
    batch = batch._replace(
        episodic_value=jnp.where(batch.episodic_mask > 0, batch.episodic_value, jnp.inf)
    )
    zeroed = batch._replace(episodic_value=jnp.zeros(32), episodic_mask=jnp.zeros(32))
    off, _ = _update(state, batch, HParams(episodic_weight=0.0))
    for hp in [HParams(episodic_weight=0.0), HParams(episodic_weight=0.5)]:
        ref, _ = _update(state, zeroed, hp)
        chex.assert_trees_all_equal(off, ref)
    # With λ > 0 the (finite) episodic term is in the loss. (Compare losses, not parameters:
    # Adam's first step is ±lr per coordinate whatever the gradient's size.)
    _, on = _update(state, batch, HParams(episodic_weight=0.5))
    assert np.isfinite(on["critic_loss"]) and on["episodic_loss"] > 0
    np.testing.assert_allclose(
        on["critic_loss"], on["td_loss"] + 0.5 * on["episodic_loss"], rtol=1e-6
    )


def test_update_compiles_once():
    chex.clear_trace_counter()
    update = jax.jit(chex.assert_max_traces(ddpg.update, n=1))
    hp = HParams()
    state = ddpg.init(
        jax.random.key(0), 5, 2, 3, ddpg.DDPGConfig(actor_hidden=(16, 16), critic_hidden=(16,)), hp
    )
    for i in range(3):
        batch = _random_batch(jax.random.key(i), 8, 5, 2, 3)
        state, metrics = update(state, batch, hp.set(**{"ddpg.actor_lr": 1e-3 * (i + 1)}))
    assert set(metrics) >= {"critic_loss", "actor_loss", "q_mean", "episodic_loss", "target_mean"}
    assert all(m.shape == () for m in metrics.values())


def test_update_vmaps_over_hparams():
    cfg = ddpg.DDPGConfig(actor_hidden=(16, 16), critic_hidden=(16,))
    state = ddpg.init(jax.random.key(0), 5, 2, 3, cfg, HParams())
    batch = _random_batch(jax.random.key(1), 8, 5, 2, 3)
    stack = lambda *xs: jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v) for v in x]), *xs)  # noqa: E731
    hps = stack(HParams(ddpg=DDPGHParams(actor_lr=1e-2, critic_lr=1e-2)),
                HParams(ddpg=DDPGHParams(actor_lr=0.0, critic_lr=0.0)))
    new, metrics = jax.jit(jax.vmap(ddpg.update, in_axes=(0, 0, 0)))(
        stack(state, state), stack(batch, batch), hps
    )
    assert metrics["critic_loss"].shape == (2,)
    first = jax.tree.map(lambda x: x[0], new)
    second = jax.tree.map(lambda x: x[1], new)
    chex.assert_trees_all_equal(second.actor_params, state.actor_params)
    chex.assert_trees_all_equal(second.critic_params, state.critic_params)
    for a, b in [
        (first.actor_params, state.actor_params),
        (first.critic_params, state.critic_params),
    ]:
        diff = jax.tree.map(lambda x, y: jnp.abs(x - y).max(), a, b)
        assert max(jax.tree.leaves(diff)) > 1e-4


# ----------------------------------------------------------------------------- normaliser


def test_observe_accumulates_mean_and_var():
    state = ddpg.init(
        jax.random.key(0),
        3,
        2,
        1,
        ddpg.DDPGConfig(actor_hidden=(4,), critic_hidden=(4,)),
        HParams(),
    )
    rng = np.random.default_rng(0)
    obs = [rng.normal(5.0, 3.0, size=(4, 7, 3)), rng.normal(-1.0, 0.5, size=(2, 7, 3))]
    goals = [rng.uniform(-2, 2, size=(4, 7, 2)), rng.uniform(0, 9, size=(2, 7, 2))]
    for o, g in zip(obs, goals, strict=True):
        state = ddpg.observe(state, jnp.asarray(o, jnp.float32), jnp.asarray(g, jnp.float32))
    all_obs = np.concatenate([o.reshape(-1, 3) for o in obs])
    all_goals = np.concatenate([g.reshape(-1, 2) for g in goals])
    np.testing.assert_allclose(state.obs_stats.mean, all_obs.mean(0), rtol=1e-5)
    np.testing.assert_allclose(state.obs_stats.var, all_obs.var(0), rtol=1e-4)
    np.testing.assert_allclose(state.goal_stats.mean, all_goals.mean(0), rtol=1e-5)
    np.testing.assert_allclose(state.goal_stats.var, all_goals.var(0), rtol=1e-4)
    assert float(state.obs_stats.count) == len(all_obs)


# ----------------------------------------------------------------------------- acting


def _act_setup(seed=0):
    cfg = ddpg.DDPGConfig(actor_hidden=(16,), critic_hidden=(16,))
    state = ddpg.init(jax.random.key(seed), 4, 2, 3, cfg, HParams())
    obs, goal, anti = jnp.ones(4), jnp.array([0.5, -0.5]), jnp.zeros(2)
    keys = jax.random.split(jax.random.key(7), 256)
    return state, obs, goal, anti, keys


def _act_many(state, obs, goal, anti, keys, hp, deterministic):
    fn = lambda k: ddpg.act(state, obs, goal, anti, k, hp, deterministic)  # noqa: E731
    return jax.vmap(fn)(keys)


def test_act_in_bounds_and_deterministic_is_noise_free():
    state, obs, goal, anti, keys = _act_setup()
    # noise far beyond the bounds
    hp = HParams(ddpg=DDPGHParams(action_noise=5.0, random_action_prob=0.3))
    noisy = _act_many(state, obs, goal, anti, keys, hp, False)
    assert noisy.shape == (256, 3)
    assert jnp.all(jnp.abs(noisy) <= 1.0) and jnp.std(noisy, 0).min() > 0.1
    greedy = _act_many(state, obs, goal, anti, keys, hp, True)
    expected = ddpg._networks(state.cfg, 3)[0].apply(
        state.actor_params, *ddpg._inputs(state, obs, goal, anti)
    )
    chex.assert_trees_all_equal(greedy, jnp.broadcast_to(expected, (256, 3)))
    # A traced flag does the same.
    traced = jax.vmap(lambda k, d: ddpg.act(state, obs, goal, anti, k, hp, d))(
        keys, jnp.ones(256, bool)
    )
    chex.assert_trees_all_equal(traced, greedy)


def test_random_action_prob_one_ignores_the_policy():
    hp = HParams(ddpg=DDPGHParams(random_action_prob=1.0))
    state_a, obs, goal, anti, keys = _act_setup(seed=0)
    state_b, *_ = _act_setup(seed=1)
    a = _act_many(state_a, obs, goal, anti, keys, hp, False)
    b = _act_many(state_b, 3.0 * obs, -goal, anti, keys, hp, False)
    chex.assert_trees_all_equal(a, b)
    assert jnp.all(jnp.abs(a) <= 1.0) and abs(float(a.mean())) < 0.1  # uniform on [-1, 1]


def test_value_is_the_target_networks_q():
    state = _hand_made_state(HParams())
    batch = _random_batch(jax.random.key(5), 6)
    v = jax.vmap(lambda o, g, ag: ddpg.value(state, o, g, ag))(
        batch.obs, batch.goal, batch.anti_goal
    )
    s, b = _np(state), _np(batch)
    obs = _np_norm(b.obs, s.obs_stats, TINY)
    g, ag = _np_norm(b.goal, s.goal_stats, TINY), _np_norm(b.anti_goal, s.goal_stats, TINY)
    a = np.tanh(_np_mlp(s.target_actor_params, np.concatenate([obs, g, ag], -1)))
    q = _np_mlp(s.target_critic_params, np.concatenate([obs, g, ag, a], -1))[:, 0]
    assert v.shape == (6,)
    np.testing.assert_allclose(v, q, rtol=1e-5)


# ----------------------------------------------------------------------------- learning


def _reaching_batch(key, m, obs_size=3):
    """One-step goal reaching: reward −‖a − g‖, terminal after one step, random actions."""
    k_obs, k_goal, k_act = jax.random.split(key, 3)
    goal = jax.random.uniform(k_goal, (m, 2), minval=-1.0, maxval=1.0)
    action = jax.random.uniform(k_act, (m, 2), minval=-1.0, maxval=1.0)
    obs = 3.0 + 5.0 * jax.random.normal(k_obs, (m, obs_size))  # irrelevant, badly scaled
    zeros = jnp.zeros(m)
    return Transition(
        obs,
        action,
        -jnp.linalg.norm(action - goal, axis=-1),
        obs,
        zeros,
        goal,
        jnp.zeros((m, 2)),
        zeros,
        zeros,
        zeros.astype(bool),
    )


@pytest.mark.slow
def test_learns_one_step_goal_reaching():
    cfg = ddpg.DDPGConfig(actor_hidden=(64, 64), critic_hidden=(64, 64))
    hp = HParams(ddpg=DDPGHParams(actor_lr=1e-3, critic_lr=1e-3, action_l2=0.0),
                 episodic_weight=0.0)
    state = ddpg.init(jax.random.key(0), 3, 2, 2, cfg, hp)
    data = _reaching_batch(jax.random.key(1), 4096)
    state = ddpg.observe(state, data.obs, data.goal)

    def distance(state):
        test = _reaching_batch(jax.random.key(2), 1024)
        act = jax.vmap(lambda o, g, ag: ddpg.act(state, o, g, ag, jax.random.key(0), hp, True))
        return float(
            jnp.linalg.norm(act(test.obs, test.goal, test.anti_goal) - test.goal, axis=-1).mean()
        )

    @jax.jit
    def train(state, key):
        def step(state, key):
            return _update(state, _reaching_batch(key, 256), hp)

        return jax.lax.scan(step, state, jax.random.split(key, 1000))

    before = distance(state)
    state, metrics = train(state, jax.random.key(3))
    after = distance(state)
    assert before > 0.5, before
    assert after < 0.15, (before, after)
    assert metrics["critic_loss"][-50:].mean() < metrics["critic_loss"][:50].mean()


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="activation"):
        ddpg.DDPGConfig(activation="sigmoidish")
    with pytest.raises(ValueError, match="reward_min"):
        ddpg.DDPGConfig(reward_min=0.5)
    with pytest.raises(ValueError, match="critic_hidden"):
        ddpg.DDPGConfig(critic_hidden=())
