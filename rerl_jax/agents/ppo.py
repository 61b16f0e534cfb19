"""PPO learner (Schulman et al., 2017) with GAE (Schulman et al., 2016), in brax's batch form,
for goal-conditioned policies π(a | s, g, ḡ) and values V(s | g, ḡ).

Pure functions on a `PPOState`:

    init(key, obs_size, goal_size, action_size, cfg, hp) -> PPOState
    observe(state, obs, goals) -> PPOState                  # normaliser statistics
    act(state, obs, goal, anti_goal, key, hp, deterministic) -> Action
    value(state, obs, goal, anti_goal) -> ()                # scaled return scale
    gae(rewards, values, discounts, bootstrap, gamma, lam) -> (advantages, targets)
    update(state, batch, hp, key) -> (PPOState, metrics)    # epochs × minibatches, one scan

The policy is a tanh-squashed Gaussian (brax's NormalTanhDistribution): u ~ N(loc, scale),
action = tanh(u) in [-1, 1]; log-probabilities are of u with the tanh Jacobian. Everything that
may be swept (learning rate, ε, λ, entropy and value coefficients, reward scaling, gradient clip,
γ) is read from the traced `HParams`; sizes and code paths live in `PPOConfig`, carried as static
data of the state. Observation/goal normalisation is DDPG's (the same running statistics and
clips, `ddpg.observe`'s reading).

Shapes: O observation, G goal, A action, M unrolls in a batch, U unroll length.
"""

from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp
import optax
from brax.training import distribution
from flax import struct

from rerl_jax.config import HParams, PPOConfig
from rerl_jax.networks import GaussianPolicy, ValueNet
from rerl_jax.normalise import RunningStats, fold, init_stats, normalise
from rerl_jax.types import Unrolls

METRICS = ("actor_loss", "critic_loss", "entropy", "approx_kl", "clip_fraction", "value_mean",
           "episodic_loss", "grad_norm", "lr")
"""What `update` reports (means over its epochs and minibatches): actor_loss is the clipped
surrogate −mean(min(ρA, clip(ρ)A)), critic_loss the weighted value loss (with the episodic
term), entropy the policy's (tanh-corrected) entropy, approx_kl mean((ρ − 1) − log ρ),
clip_fraction the share of |ρ − 1| > ε, value_mean mean V, episodic_loss the unweighted memory
term, grad_norm the global norm before clipping, lr the learning rate of the steps (hp.ppo.lr
unless `ppo.lr_schedule adaptive_kl` adapts it). actor_loss / critic_loss share DDPG's names."""


@struct.dataclass
class PPOParams:
    policy: chex.ArrayTree
    value: chex.ArrayTree


@struct.dataclass
class PPOState:
    """Everything the PPO learner carries between calls."""

    params: PPOParams
    opt_state: optax.OptState  # Adam moments of policy and value together (one optimiser)
    obs_stats: RunningStats  # (O,) statistics
    goal_stats: RunningStats  # (G,) statistics, shared by goal and anti-goal
    step: jax.Array  # () int32, number of `update` calls
    lr_scale: jax.Array  # () float32, the adaptive rate / hp.ppo.lr (1 under `fixed`)
    cfg: PPOConfig = struct.field(pytree_node=False)
    action_size: int = struct.field(pytree_node=False)


class Action(NamedTuple):
    """What `act` returns for one example."""

    action: jax.Array  # (A,) tanh(u) in [-1, 1], what the env takes
    raw_action: jax.Array  # (A,) u, the pre-tanh sample (PPO's ratio is taken on it)
    log_prob: jax.Array  # () log π(u | s, g, ḡ), tanh Jacobian included


# Adam without its learning rate: the step is scaled by the traced hp.ppo.lr (as in ddpg.py).
_ADAM = optax.scale_by_adam()


def _networks(cfg: PPOConfig, action_size: int) -> tuple[GaussianPolicy, ValueNet]:
    return (GaussianPolicy(action_size, tuple(cfg.policy_hidden), cfg.activation),
            ValueNet(tuple(cfg.value_hidden), cfg.activation))


def _distribution(cfg: PPOConfig, action_size: int) -> distribution.NormalTanhDistribution:
    """brax's tanh-Gaussian over the policy head's (..., 2A) output: sampling, the mode,
    log-probabilities of the pre-tanh u with the tanh Jacobian, and brax's entropy estimate."""
    return distribution.NormalTanhDistribution(event_size=action_size, min_std=cfg.min_std)


def init(key: jax.Array, obs_size: int, goal_size: int, action_size: int, cfg: PPOConfig,
         hp: HParams) -> PPOState:
    """Fresh learner: random networks, empty normalisers. `hp` only for the common interface."""
    del hp
    policy, value_net = _networks(cfg, action_size)
    policy_key, value_key = jax.random.split(key)
    obs, goal = jnp.zeros(obs_size), jnp.zeros(goal_size)
    policy_params = policy.init(policy_key, obs, goal, goal)
    if cfg.init_std > 0 or cfg.init_loc_scale != 1:
        policy_params = _with_initial_distribution(policy_params, action_size, cfg)
    params = PPOParams(policy=policy_params, value=value_net.init(value_key, obs, goal, goal))
    return PPOState(params=params, opt_state=_ADAM.init(params), obs_stats=init_stats(obs_size),
                    goal_stats=init_stats(goal_size), step=jnp.zeros((), jnp.int32),
                    lr_scale=jnp.ones((), jnp.float32), cfg=cfg, action_size=action_size)


def _with_initial_distribution(policy_params, action_size: int, cfg: PPOConfig):
    """The policy's parameters with the output layer's loc-half kernel × cfg.init_loc_scale and,
    if cfg.init_std > 0, the raw-scale half of its bias at softplus⁻¹(cfg.init_std − min_std),
    so that the initial std is ≈ cfg.init_std."""
    out = policy_params["params"]["mlp"]["out"]
    kernel = out["kernel"].at[:, :action_size].multiply(cfg.init_loc_scale)
    bias = out["bias"]
    if cfg.init_std > 0:
        raw = cfg.init_std - cfg.min_std
        bias = bias.at[action_size:].set(raw + jnp.log(-jnp.expm1(-raw)))  # log(e^raw − 1)
    mlp = {**policy_params["params"]["mlp"], "out": {"kernel": kernel, "bias": bias}}
    return {**policy_params, "params": {**policy_params["params"], "mlp": mlp}}


def observe(state: PPOState, obs: jax.Array, goals: jax.Array, obs_mask=None,
            goal_mask=None) -> PPOState:
    """Fold obs (..., O) and goals (..., G) into the normalisers (as `ddpg.observe`): the achieved
    goals, or with `goal_stats_from='trained'` the update's goals and anti-goals; with masks
    (...), only the samples where they are true (the states before a terminal)."""
    clip = state.cfg.input_clip
    return state.replace(obs_stats=fold(state.obs_stats, obs, clip, obs_mask),
                         goal_stats=fold(state.goal_stats, goals, clip, goal_mask))


def _inputs(state: PPOState, obs, goal, anti_goal):
    """Normalised (obs, goal, anti-goal for the value, anti-goal for the policy)."""
    cfg = state.cfg
    obs = normalise(cfg, state.obs_stats, obs)
    goal = normalise(cfg, state.goal_stats, goal)
    anti = normalise(cfg, state.goal_stats, anti_goal)
    # A policy conditioned on g only (SR) sees a constant 0 in place of ḡ.
    policy_anti = anti if cfg.policy_anti_goal else jnp.zeros_like(anti)
    return obs, goal, anti, policy_anti


# ----------------------------------------------------------------------------- acting


def act(state: PPOState, obs: jax.Array, goal: jax.Array, anti_goal: jax.Array, key: jax.Array,
        hp: HParams, deterministic: bool | jax.Array = False) -> Action:
    """Action for one example: obs (O,), goal (G,), anti_goal (G,) -> `Action`.

    Stochastic: u ~ N(loc, scale), action tanh(u). Deterministic (a Python or traced bool): the
    mode tanh(loc), u = loc. `hp` only for the learners' common interface. Callers vmap.
    """
    del hp
    chex.assert_rank([obs, goal, anti_goal], 1)
    policy, _ = _networks(state.cfg, state.action_size)
    obs, goal, _, policy_anti = _inputs(state, obs, goal, anti_goal)
    params = policy.apply(state.params.policy, obs, goal, policy_anti)
    dist = _distribution(state.cfg, state.action_size)
    u = jnp.where(deterministic, dist.create_dist(params).mode(),
                  dist.sample_no_postprocessing(params, key))
    return Action(action=dist.postprocess(u), raw_action=u, log_prob=dist.log_prob(params, u))


def value(state: PPOState, obs: jax.Array, goal: jax.Array, anti_goal: jax.Array) -> jax.Array:
    """V(s | g, ḡ): () for one example (leading axes broadcast), on the return scale of the
    *scaled* rewards (× hp.ppo.reward_scaling): divide by it for the memory's scale."""
    _, value_net = _networks(state.cfg, state.action_size)
    obs, goal, anti, _ = _inputs(state, obs, goal, anti_goal)
    return value_net.apply(state.params.value, obs, goal, anti)


# ----------------------------------------------------------------------------- learning


def gae(rewards, values, discounts, bootstrap, gamma, lam):
    """Generalised advantage estimation (Schulman et al., 2016, Eq. 16), time-major.

    δ_t = r_t + γ·d_t·V_{t+1} − V_t,   A_t = δ_t + γ·λ·d_t·A_{t+1},   A_U = 0,
    with V_U = bootstrap and d_t = discount_t (0 at a terminal step: no value beyond it).

    Args:
      rewards, values, discounts: (U, ...) r_t, V(s_t), 1 − terminal_t; any trailing axes.
      bootstrap: (...) V(s_U), the value after the last step.
      gamma, lam: () γ and λ, may be traced.
    Returns:
      (advantages (U, ...), targets (U, ...)): A_t and the value targets A_t + V_t (λ-returns).
    """
    chex.assert_equal_shape([rewards, values, discounts])
    chex.assert_equal_shape([rewards[0], bootstrap])
    next_values = jnp.concatenate([values[1:], bootstrap[None]], axis=0)
    deltas = rewards + gamma * discounts * next_values - values

    def back(future, inputs):
        delta, discount = inputs
        advantage = delta + gamma * lam * discount * future
        return advantage, advantage

    _, advantages = jax.lax.scan(back, jnp.zeros_like(bootstrap), (deltas, discounts),
                                 reverse=True)
    return advantages, advantages + values


def _masked_mean(x, mask, count):
    return jnp.sum(mask * x) / count


def loss(params: PPOParams, state: PPOState, batch: Unrolls, hp: HParams, key: jax.Array):
    """PPO's loss on M unrolls (one minibatch), as brax's `compute_ppo_loss`:

    L = −mean(min(ρ·Â, clip(ρ, 1 ± ε)·Â)) + c_v·½·mean((V − V^λ)²) − c_e·mean(H[π])
        + λ_ep·c_v·½·mean(m·(V − s·V_mem)²),

    ρ = π(u | s)/π_old(u | s); V^λ and Â from `gae` on the unroll under the *current* value
    (held constant), bootstrapped by V of its last state; Â standardised over the minibatch
    (cfg.normalize_advantage); s = hp.ppo.reward_scaling. All means are over the steps whose
    batch.mask is 1. The last term (λ_ep = hp.episodic_weight) pulls V toward the memory value
    of Eq. 12 where batch.episodic_mask is 1 (cfg.episodic_values). Returns (L, aux): aux the
    scalars of `METRICS` and log_prob (M, U), the batch's log π(u | s, g, ḡ) under params.
    """
    cfg = state.cfg
    policy, value_net = _networks(cfg, state.action_size)
    steps = batch.reward.shape[1]
    per_step = lambda x: jnp.broadcast_to(x[:, None], (x.shape[0], steps + 1, x.shape[-1]))  # noqa
    obs, goal, anti, policy_anti = _inputs(state, batch.obs, per_step(batch.goal),
                                           per_step(batch.anti_goal))
    values = value_net.apply(params.value, obs, goal, anti)  # (M, U+1)
    policy_params = policy.apply(params.policy, obs[:, :-1], goal[:, :-1], policy_anti[:, :-1])
    dist = _distribution(cfg, state.action_size)

    rewards = batch.reward * hp.ppo.reward_scaling
    fixed = jax.lax.stop_gradient(values)
    advantages, targets = jax.vmap(gae, in_axes=(0, 0, 0, 0, None, None))(
        rewards, fixed[:, :-1], batch.discount, fixed[:, -1], hp.gamma, hp.ppo.gae_lambda)
    mask = batch.mask.astype(values.dtype)
    count = jnp.maximum(jnp.sum(mask), 1.0)
    if cfg.normalize_advantage:
        mean = _masked_mean(advantages, mask, count)
        std = jnp.sqrt(_masked_mean((advantages - mean) ** 2, mask, count))
        advantages = (advantages - mean) / (std + 1e-8)

    new_log_prob = dist.log_prob(policy_params, batch.raw_action)
    # Masked steps may hold any behaviour log-prob: zero their log-ratio before the exp, or an
    # overflow there turns the masked mean (and its gradient) into 0·inf = NaN.
    log_ratio = jnp.where(mask > 0, new_log_prob - batch.log_prob, 0.0)
    ratio = jnp.exp(log_ratio)
    eps = hp.ppo.clip_epsilon
    surrogate = jnp.minimum(ratio * advantages, jnp.clip(ratio, 1 - eps, 1 + eps) * advantages)
    actor_loss = -_masked_mean(surrogate, mask, count)

    v = values[:, :-1]
    value_loss = _masked_mean((v - targets) ** 2, mask, count)
    # As ddpg.critic_loss: zero V_mem where its mask is off first (it may hold anything).
    ep_mask = mask * batch.episodic_mask.astype(v.dtype)
    ep_value = jnp.where(ep_mask > 0, batch.episodic_value * hp.ppo.reward_scaling, 0.0)
    episodic_loss = _masked_mean((v - ep_value) ** 2, ep_mask, count)
    critic_loss = 0.5 * hp.ppo.vf_coefficient * (value_loss + hp.episodic_weight * episodic_loss)

    ent = _masked_mean(dist.entropy(policy_params, key), mask, count)
    total = actor_loss + critic_loss - hp.ppo.entropy_cost * ent
    aux = dict(
        actor_loss=actor_loss, critic_loss=critic_loss, entropy=ent,
        approx_kl=_masked_mean((ratio - 1.0) - log_ratio, mask, count),
        clip_fraction=_masked_mean((jnp.abs(ratio - 1.0) > eps).astype(v.dtype), mask, count),
        value_mean=_masked_mean(v, mask, count), episodic_loss=episodic_loss,
        log_prob=jax.lax.stop_gradient(new_log_prob),  # (M, U): `update`'s KL reads it
    )
    return total, aux


def _clip_by_global_norm(grads, max_norm):
    """Scale grads to global norm ≤ max_norm (traced; inf = no clip). Returns (grads, norm)."""
    # optax's transform, built inside the trace so that max_norm may be a traced hp.
    clipped, _ = optax.clip_by_global_norm(max_norm).update(grads, optax.EmptyState())
    return clipped, optax.global_norm(grads)


# rsl_rl's adaptive schedule: the factor per minibatch and the learning rate's range.
KL_LR_FACTOR, KL_LR_MIN, KL_LR_MAX = 1.5, 1e-5, 1e-2


def adapt_lr_scale(lr_scale, kl, lr, desired_kl):
    """The learning rate's scale after one minibatch's KL (`ppo.lr_schedule adaptive_kl`,
    rsl_rl's rule): ÷1.5 where kl > 2·desired_kl, ×1.5 where kl < desired_kl/2, the rate
    lr·scale kept in [min(KL_LR_MIN, lr), max(KL_LR_MAX, lr)]; unchanged at lr = 0.
    Scalars (traced) -> scalar."""
    scaled = jnp.where(kl > 2.0 * desired_kl, lr_scale / KL_LR_FACTOR,
                       jnp.where(kl < 0.5 * desired_kl, lr_scale * KL_LR_FACTOR, lr_scale))
    low, high = jnp.minimum(KL_LR_MIN, lr), jnp.maximum(KL_LR_MAX, lr)
    bounded = jnp.clip(lr * scaled, low, high) / jnp.maximum(lr, 1e-30)
    return jnp.where(lr > 0, bounded, lr_scale)


def _log_prob(params: PPOParams, state: PPOState, batch: Unrolls) -> jax.Array:
    """log π(u | s, g, ḡ) of the batch's raw actions under params and the state's normaliser:
    (M, U)."""
    cfg = state.cfg
    policy, _ = _networks(cfg, state.action_size)
    steps = batch.reward.shape[1]
    per_step = lambda x: jnp.broadcast_to(x[:, None], (x.shape[0], steps, x.shape[-1]))  # noqa
    obs, goal, _, policy_anti = _inputs(state, batch.obs[:, :-1], per_step(batch.goal),
                                        per_step(batch.anti_goal))
    policy_params = policy.apply(params.policy, obs, goal, policy_anti)
    return _distribution(cfg, state.action_size).log_prob(policy_params, batch.raw_action)


def update(state: PPOState, batch: Unrolls, hp: HParams, key: jax.Array
           ) -> tuple[PPOState, dict[str, jax.Array]]:
    """cfg.num_updates_per_batch epochs over `batch`, each a random permutation of its M unrolls
    split into cfg.num_minibatches minibatches, one Adam step (lr hp.ppo.lr, global-norm clip
    hp.ppo.max_grad_norm) per minibatch — brax's `sgd_step` / `minibatch_step`, as one nested
    `lax.scan`. Under `ppo.lr_schedule adaptive_kl` each step's rate is first adapted
    (`adapt_lr_scale`) to the minibatch's approx KL from the policy the update started from
    (its log-probabilities taken once, before the first step, under the normaliser the update
    uses), and the scale is carried in the state to the next update. M must be a multiple of
    num_minibatches. Metrics: `METRICS`, averaged."""
    cfg = state.cfg
    num_unrolls = batch.reward.shape[0]
    chex.assert_rank([batch.obs, batch.raw_action], 3)
    if num_unrolls % cfg.num_minibatches:
        raise ValueError(f"{num_unrolls} unrolls do not split into {cfg.num_minibatches} "
                         "minibatches")
    grad_fn = jax.value_and_grad(loss, has_aux=True)
    adaptive = cfg.lr_schedule == "adaptive_kl"
    # The starting policy's log-probabilities, which the adaptive rule measures the steps'
    # KL from (the behaviour log-probs would add the normaliser fold's move to it).
    start_log_prob = (jax.lax.stop_gradient(_log_prob(state.params, state, batch)) if adaptive
                      else jnp.zeros_like(batch.log_prob))

    def minibatch_step(carry, inputs):
        params, opt_state, lr_scale = carry
        minibatch, start, step_key = inputs
        (_, aux), grads = grad_fn(params, state, minibatch, hp, step_key)
        aux = dict(aux)
        log_prob = aux.pop("log_prob")  # the loss's log π(u | s) under params, not a metric
        grads, norm = _clip_by_global_norm(grads, hp.ppo.max_grad_norm)
        new_scale = lr_scale
        if adaptive:
            log_ratio = jnp.where(minibatch.mask > 0, log_prob - start, 0.0)
            mask = minibatch.mask.astype(log_ratio.dtype)
            kl = _masked_mean(jnp.expm1(log_ratio) - log_ratio, mask,
                              jnp.maximum(jnp.sum(mask), 1.0))
            new_scale = adapt_lr_scale(lr_scale, kl, hp.ppo.lr, hp.ppo.desired_kl)
        lr = hp.ppo.lr * new_scale
        direction, new_opt_state = _ADAM.update(grads, opt_state, params)
        new_params = jax.tree.map(lambda p, d: p - lr * d, params, direction)
        # A minibatch with no step in the loss (all masked: SR's excluded siblings, steps after
        # success) is left out, as if absent from the batch — Adam's momentum would still move.
        live = jnp.sum(minibatch.mask) > 0
        keep = lambda new, old: jax.tree.map(  # noqa: E731
            lambda a, b: jnp.where(live, a, b), new, old)
        carry = (keep(new_params, params), keep(new_opt_state, opt_state),
                 keep(new_scale, lr_scale))
        return carry, dict(aux, grad_norm=norm, lr=lr)

    def epoch(carry, epoch_key):
        perm_key, grad_key = jax.random.split(epoch_key)
        perm = jax.random.permutation(perm_key, num_unrolls)
        shuffled = jax.tree.map(
            lambda x: x[perm].reshape((cfg.num_minibatches, -1) + x.shape[1:]),
            (batch, start_log_prob))
        keys = jax.random.split(grad_key, cfg.num_minibatches)
        return jax.lax.scan(minibatch_step, carry, (*shuffled, keys))

    (params, opt_state, lr_scale), metrics = jax.lax.scan(
        epoch, (state.params, state.opt_state, state.lr_scale),
        jax.random.split(key, cfg.num_updates_per_batch))
    state = state.replace(params=params, opt_state=opt_state, step=state.step + 1,
                          lr_scale=lr_scale)
    return state, {name: value.mean() for name, value in metrics.items()}
