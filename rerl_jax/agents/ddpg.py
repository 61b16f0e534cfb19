"""DDPG learner (Lillicrap et al., 2015) in the HER form (Andrychowicz et al., 2017), with the
episodic-memory term of EMDQN (Lin et al., 2018) in the critic loss.

Pure functions on a `DDPGState`:

    init(key, obs_size, goal_size, action_size, cfg, hp) -> DDPGState
    observe(state, obs, goals) -> DDPGState            # normaliser statistics
    act(state, obs, goal, anti_goal, key, hp, deterministic) -> (A,)
    value(state, obs, goal, anti_goal) -> ()           # bootstrap at the time limit
    update(state, batch, hp) -> (DDPGState, metrics)   # one gradient step + Polyak

The learner knows nothing of regions, goals' meaning or environments: it sees `Transition`s.
Everything that may be swept (learning rates, γ, τ, noise, λ, ...) is read from the traced
`HParams` argument, never closed over, so `jax.vmap(update, in_axes=(0, 0, 0))` over learner
states, batches and hyperparameters trains several configurations in one program. Static
choices (network sizes, normalisation, target clipping) live in `DDPGConfig`, carried as static
(non-pytree) data of the state so that callers need not pass it around.

Shapes: O = observation size, G = goal size, A = action size, M = minibatch size.
"""

import math

import chex
import jax
import jax.numpy as jnp
import optax
from flax import struct

from rerl_jax.config import DDPGConfig, HParams
from rerl_jax.networks import Actor, Critic
from rerl_jax.normalise import RunningStats, fold, init_stats, normalise
from rerl_jax.types import Transition


@struct.dataclass
class DDPGState:
    """Everything the DDPG learner carries between calls."""

    actor_params: chex.ArrayTree
    critic_params: chex.ArrayTree
    target_actor_params: chex.ArrayTree
    target_critic_params: chex.ArrayTree
    actor_opt_state: optax.OptState  # Adam moments of the actor
    critic_opt_state: optax.OptState  # Adam moments of the critic
    obs_stats: RunningStats  # (O,) statistics
    goal_stats: RunningStats  # (G,) statistics, shared by goal and anti-goal
    step: jax.Array  # () int32, number of `update` calls
    cfg: DDPGConfig = struct.field(pytree_node=False)
    action_size: int = struct.field(pytree_node=False)


# Adam without its learning rate: the step is scaled by a traced lr in `_adam_step`, so the
# learning rate is a swept hyperparameter and lr = 0 leaves the parameters exactly unchanged.
_ADAM = optax.scale_by_adam()


def _networks(cfg: DDPGConfig, action_size: int) -> tuple[Actor, Critic]:
    return (
        Actor(action_size, tuple(cfg.actor_hidden), cfg.activation),
        Critic(tuple(cfg.critic_hidden), cfg.activation),
    )


def init(
    key: jax.Array, obs_size: int, goal_size: int, action_size: int, cfg: DDPGConfig, hp: HParams
) -> DDPGState:
    """Fresh learner: random online networks, targets equal to them, empty normalisers.

    `hp` is taken for the learners' common interface; learning rates are read from the `hp`
    given to `update`, so nothing here depends on it.
    """
    del hp
    actor, critic = _networks(cfg, action_size)
    actor_key, critic_key = jax.random.split(key)
    obs, goal, action = jnp.zeros(obs_size), jnp.zeros(goal_size), jnp.zeros(action_size)
    actor_params = actor.init(actor_key, obs, goal, goal)
    critic_params = critic.init(critic_key, obs, goal, goal, action)
    return DDPGState(
        actor_params=actor_params,
        critic_params=critic_params,
        target_actor_params=actor_params,
        target_critic_params=critic_params,
        actor_opt_state=_ADAM.init(actor_params),
        critic_opt_state=_ADAM.init(critic_params),
        obs_stats=init_stats(obs_size),
        goal_stats=init_stats(goal_size),
        step=jnp.zeros((), jnp.int32),
        cfg=cfg,
        action_size=action_size,
    )


# ----------------------------------------------------------------------------- normalisation


def observe(state: DDPGState, obs: jax.Array, goals: jax.Array | None,
            mask: jax.Array | None = None) -> DDPGState:
    """Update the normalisers with data collected this iteration.

    Args:
      obs: (..., O) observations, e.g. a rollout's (B, T+1, O).
      goals: (..., G) goals, e.g. the rollout's achieved goals φ(s_t) (B, T+1, G): the goal
        statistics normalise both the goal and the anti-goal inputs. None: obs only.
      mask: optional (...) bool, the samples to fold (the trainer passes the states before a
        terminal, for envs that terminate); None = all.

    Normalisation is on by default (`DDPGConfig.normalise`), as in HER baselines: ant
    observations mix positions (metres) with joint and body velocities of very different scales,
    and unnormalised inputs of such mixed scales slow the networks' learning badly. Inputs are
    clipped to ±input_clip, standardised with these running statistics, and clipped to
    ±norm_clip. The statistics are tracked even when normalisation is off (they cost nothing).
    """
    chex.assert_axis_dimension(obs, -1, state.obs_stats.mean.shape[0])
    state = state.replace(obs_stats=fold(state.obs_stats, obs, state.cfg.input_clip, mask))
    return state if goals is None else observe_goals(state, goals, mask)


def observe_goals(state: DDPGState, goals: jax.Array, mask: jax.Array | None = None) -> DDPGState:
    """Fold goals (..., G) into the goal statistics alone. With `goal_stats_from='trained'` the
    trainer passes every minibatch's goals and anti-goals (desired and relabelled) here, and
    `observe` gets goals=None."""
    chex.assert_axis_dimension(goals, -1, state.goal_stats.mean.shape[0])
    return state.replace(goal_stats=fold(state.goal_stats, goals, state.cfg.input_clip, mask))


def relative_goals(cfg, obs, goal, anti_goal):
    """(g, ḡ), or (g − φ(s), ḡ − φ(s)) with cfg.relative_goals; φ(s) = obs[..., :G] (the
    trainer checks the env has it so)."""
    if not cfg.relative_goals:
        return goal, anti_goal
    here = obs[..., :goal.shape[-1]]
    return goal - here, anti_goal - here


def _inputs(state: DDPGState, obs, goal, anti_goal):
    """Normalised (obs, goal, anti_goal) — the form every network sees (goals relative to φ(s)
    with `relative_goals`)."""
    cfg = state.cfg
    goal, anti_goal = relative_goals(cfg, obs, goal, anti_goal)
    return (
        normalise(cfg, state.obs_stats, obs),
        normalise(cfg, state.goal_stats, goal),
        normalise(cfg, state.goal_stats, anti_goal),
    )


# ----------------------------------------------------------------------------- acting


def act(
    state: DDPGState,
    obs: jax.Array,
    goal: jax.Array,
    anti_goal: jax.Array,
    key: jax.Array,
    hp: HParams,
    deterministic: bool | jax.Array = False,
) -> jax.Array:
    """Action for one example: obs (O,), goal (G,), anti_goal (G,) -> (A,) in [-1, 1].

    Exploration as in HER baselines: π(s, g, ḡ) plus Gaussian noise of std hp.ddpg.action_noise,
    clipped to [-1, 1]; then, with probability hp.ddpg.random_action_prob, a uniform random action
    instead. `deterministic` (a Python bool or a traced bool) returns π(s, g, ḡ) exactly.
    Callers vmap over envs.
    """
    chex.assert_rank([obs, goal, anti_goal], 1)
    actor, _ = _networks(state.cfg, state.action_size)
    mean = actor.apply(state.actor_params, *_inputs(state, obs, goal, anti_goal))
    noise_key, coin_key, random_key = jax.random.split(key, 3)
    noisy = mean + hp.ddpg.action_noise * jax.random.normal(noise_key, mean.shape)
    noisy = jnp.clip(noisy, -1.0, 1.0)
    random_action = jax.random.uniform(random_key, mean.shape, minval=-1.0, maxval=1.0)
    explore = jnp.where(jax.random.uniform(coin_key) < hp.ddpg.random_action_prob, random_action,
                        noisy)
    return jnp.where(deterministic, mean, explore)


def value(state: DDPGState, obs: jax.Array, goal: jax.Array, anti_goal: jax.Array) -> jax.Array:
    """State value V(s | g, ḡ) = Q_target(s, π_target(s)) of the *target* networks: () for one
    example (leading axes broadcast).

    The trainer bootstraps returns at the time limit with it (Eq. 12). The target networks give
    the same estimate the critic's own TD targets bootstrap with, and move slowly, so episodic
    values written from it do not chase the online critic's latest step. Not clipped (the clip
    bounds need γ, an `HParams` field): callers that want bounded returns clip themselves.
    """
    actor, critic = _networks(state.cfg, state.action_size)
    obs, goal, anti_goal = _inputs(state, obs, goal, anti_goal)
    action = actor.apply(state.target_actor_params, obs, goal, anti_goal)
    return critic.apply(state.target_critic_params, obs, goal, anti_goal, action)


# ----------------------------------------------------------------------------- learning


def return_bounds(cfg: DDPGConfig, gamma: jax.Array) -> tuple[jax.Array, jax.Array]:
    """[r_min, r_max] / (1 − γ): the range of discounted returns, where the critic targets are
    clipped (±inf where a bound is None). HER clips to [−1/(1−γ), 0] for its {−1, 0} reward;
    clipping keeps early bootstrapped targets from drifting beyond any reachable return."""
    horizon = 1.0 / (1.0 - gamma)
    low = -math.inf if cfg.reward_min is None else cfg.reward_min * horizon
    high = math.inf if cfg.reward_max is None else cfg.reward_max * horizon
    return jnp.asarray(low, jnp.float32), jnp.asarray(high, jnp.float32)


def critic_loss(
    critic_params: chex.ArrayTree, state: DDPGState, batch: Transition, hp: HParams
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """L = mean((Q − y)²) + λ·mean(m·(Q − V_mem)²) on a batch with leading axis M.

    y = clip(r + γ·discount·Q_target(s', π_target(s')), return_bounds) is held constant
    (DDPG's TD target); the second term is the episodic-memory pull of EMDQN (Lin et al., 2018)
    toward the stored value V_mem, on the entries whose mask m is 1, averaged over the whole
    batch; λ = hp.episodic_weight, and λ = 0 switches it off exactly.
    Returns (L, aux) with aux = td_loss, episodic_loss (unweighted), q_mean, target_mean.
    """
    actor, critic = _networks(state.cfg, state.action_size)
    obs, goal, anti_goal = _inputs(state, batch.obs, batch.goal, batch.anti_goal)
    next_obs, next_goal, next_anti = _inputs(state, batch.next_obs, batch.goal, batch.anti_goal)

    next_action = actor.apply(state.target_actor_params, next_obs, next_goal, next_anti)
    next_q = critic.apply(state.target_critic_params, next_obs, next_goal, next_anti, next_action)
    # where, not a product: a terminal's next state may be anything, and 0·NaN is NaN.
    target = batch.reward + hp.gamma * jnp.where(batch.discount > 0, batch.discount * next_q, 0.0)
    target = jax.lax.stop_gradient(jnp.clip(target, *return_bounds(state.cfg, hp.gamma)))

    q = critic.apply(critic_params, obs, goal, anti_goal, batch.action)
    td_loss = jnp.mean((q - target) ** 2)
    # Zero V_mem where the mask is off first: invalid entries may hold anything (even inf),
    # and 0·inf would leak NaN into the loss and its gradient.
    mask = batch.episodic_mask.astype(q.dtype)
    episodic_value = jnp.where(mask > 0, batch.episodic_value, 0.0)
    episodic_loss = jnp.mean(mask * (q - episodic_value) ** 2)
    loss = td_loss + hp.episodic_weight * episodic_loss
    aux = dict(
        td_loss=td_loss, episodic_loss=episodic_loss, q_mean=q.mean(), target_mean=target.mean()
    )
    return loss, aux


def actor_loss(
    actor_params: chex.ArrayTree, state: DDPGState, batch: Transition, hp: HParams
) -> jax.Array:
    """L = −mean(Q(s, π(s))) + hp.ddpg.action_l2·mean(π(s)²), under `state.critic_params`.

    The l2 term is HER baselines' penalty on action magnitude: it keeps tanh out of saturation,
    where the policy gradient vanishes.
    """
    actor, critic = _networks(state.cfg, state.action_size)
    obs, goal, anti_goal = _inputs(state, batch.obs, batch.goal, batch.anti_goal)
    action = actor.apply(actor_params, obs, goal, anti_goal)
    q = critic.apply(state.critic_params, obs, goal, anti_goal, action)
    return -q.mean() + hp.ddpg.action_l2 * jnp.mean(action**2)


def _adam_step(params, opt_state, grads, lr):
    """One Adam step with a traced learning rate: params − lr·adam_direction(grads)."""
    direction, opt_state = _ADAM.update(grads, opt_state, params)
    params = jax.tree.map(lambda p, d: p - lr * d, params, direction)
    return params, opt_state


def update(
    state: DDPGState, batch: Transition, hp: HParams
) -> tuple[DDPGState, dict[str, jax.Array]]:
    """One gradient step of the critic, then of the actor, then the Polyak target update.

    Args:
      batch: `Transition` with leading axis M (obs (M, O), action (M, A), reward (M,), ...).
      hp: traced hyperparameters: gamma, episodic_weight and hp.ddpg's critic_lr, actor_lr,
        tau, action_l2.

    The actor steps against the freshly updated critic (Lillicrap et al., 2015, Alg. 1).
    Targets move by target ← (1 − τ)·target + τ·online (τ = hp.ddpg.tau; the paper's Polyak 0.995 is
    τ = 0.005). Metrics (scalars, from the losses before the step): critic_loss (total, with
    the λ term), td_loss, episodic_loss (unweighted), actor_loss, q_mean (of Q(s, a) on the
    batch), target_mean (of the clipped TD target).
    """
    chex.assert_rank([batch.obs, batch.action, batch.goal, batch.anti_goal], 2)
    chex.assert_rank([batch.reward, batch.discount, batch.episodic_value], 1)

    (c_loss, aux), c_grads = jax.value_and_grad(critic_loss, has_aux=True)(
        state.critic_params, state, batch, hp
    )
    critic_params, critic_opt_state = _adam_step(
        state.critic_params, state.critic_opt_state, c_grads, hp.ddpg.critic_lr
    )
    state = state.replace(critic_params=critic_params, critic_opt_state=critic_opt_state)

    a_loss, a_grads = jax.value_and_grad(actor_loss)(state.actor_params, state, batch, hp)
    actor_params, actor_opt_state = _adam_step(
        state.actor_params, state.actor_opt_state, a_grads, hp.ddpg.actor_lr
    )

    state = state.replace(
        actor_params=actor_params,
        actor_opt_state=actor_opt_state,
        target_actor_params=optax.incremental_update(
            actor_params, state.target_actor_params, step_size=hp.ddpg.tau
        ),
        target_critic_params=optax.incremental_update(
            critic_params, state.target_critic_params, step_size=hp.ddpg.tau
        ),
        step=state.step + 1,
    )
    return state, dict(critic_loss=c_loss, actor_loss=a_loss, **aux)
