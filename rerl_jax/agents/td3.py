"""TD3 learner (Fujimoto et al., 2018) in the HER form, beside DDPG (`--learner td3`).

TD3's three changes to DDPG, each here:

1. twin critics Q_1, Q_2 with clipped double-Q: the TD target is
   y = r + γ·discount·min_i Q_i,target(s', ã'), both critics regress to the same y;
2. target-policy smoothing: ã' = clip(π_target(s') + clip(ε, ±c), −1, 1), ε ~ N(0, σ²)
   (σ = hp.td3.policy_noise, c = hp.td3.noise_clip);
3. delayed actor: the actor and the target networks step once every `cfg.policy_delay` critic
   steps (the other steps leave them exactly unchanged).

The state is a `ddpg.DDPGState` whose `critic_params` (and target and Adam state) hold the two
critics stacked on a leading axis of size 2, so the normaliser, exploration (`act`) and the
episodic term of RERL's critic loss are DDPG's. Pure functions, as `ddpg`:

    init(key, obs_size, goal_size, action_size, cfg, hp) -> DDPGState
    observe / observe_goals / act: ddpg's
    value(state, obs, goal, anti_goal) -> ()           # min_i Q_i,target(s, π_target(s))
    update(state, batch, hp, key) -> (DDPGState, metrics)

Shapes: O = observation size, G = goal size, A = action size, M = minibatch size.
"""

import chex
import jax
import jax.numpy as jnp
import optax

from rerl_jax.agents import ddpg
from rerl_jax.agents.ddpg import DDPGState, observe, observe_goals, return_bounds
from rerl_jax.config import HParams, TD3Config
from rerl_jax.normalise import init_stats
from rerl_jax.types import Transition

__all__ = ["init", "observe", "observe_goals", "act", "value", "update", "return_bounds"]

act = ddpg.act


def init(key: jax.Array, obs_size: int, goal_size: int, action_size: int, cfg: TD3Config,
         hp: HParams) -> DDPGState:
    """Fresh learner: an actor, two independently initialised critics, targets equal to them."""
    del hp
    actor, critic = ddpg._networks(cfg, action_size)
    actor_key, critic_key = jax.random.split(key)
    obs, goal, action = jnp.zeros(obs_size), jnp.zeros(goal_size), jnp.zeros(action_size)
    actor_params = actor.init(actor_key, obs, goal, goal)
    critic_params = jax.vmap(lambda k: critic.init(k, obs, goal, goal, action))(
        jax.random.split(critic_key, 2))
    return DDPGState(
        actor_params=actor_params, critic_params=critic_params,
        target_actor_params=actor_params, target_critic_params=critic_params,
        actor_opt_state=ddpg._ADAM.init(actor_params),
        critic_opt_state=ddpg._ADAM.init(critic_params),
        obs_stats=init_stats(obs_size), goal_stats=init_stats(goal_size),
        step=jnp.zeros((), jnp.int32), cfg=cfg, action_size=action_size)


def _twin_q(state: DDPGState, params, obs, goal, anti_goal, action) -> jax.Array:
    """(2, ...) both critics' Q on normalised inputs."""
    _, critic = ddpg._networks(state.cfg, state.action_size)
    return jax.vmap(critic.apply, in_axes=(0, None, None, None, None))(
        params, obs, goal, anti_goal, action)


def value(state: DDPGState, obs: jax.Array, goal: jax.Array, anti_goal: jax.Array) -> jax.Array:
    """V(s | g, ḡ) = min_i Q_i,target(s, π_target(s)), the estimate TD3's targets bootstrap
    with (no smoothing noise: the trainer's bootstrap at the time limit is deterministic)."""
    actor, _ = ddpg._networks(state.cfg, state.action_size)
    obs, goal, anti_goal = ddpg._inputs(state, obs, goal, anti_goal)
    action = actor.apply(state.target_actor_params, obs, goal, anti_goal)
    return jnp.min(_twin_q(state, state.target_critic_params, obs, goal, anti_goal, action), 0)


def td_target(state: DDPGState, batch: Transition, hp: HParams, key: jax.Array) -> jax.Array:
    """y (M,) = clip(r + γ·discount·min_i Q_i,target(s', ã'), return_bounds), ã' smoothed."""
    actor, _ = ddpg._networks(state.cfg, state.action_size)
    next_obs, goal, anti_goal = ddpg._inputs(state, batch.next_obs, batch.goal, batch.anti_goal)
    next_action = actor.apply(state.target_actor_params, next_obs, goal, anti_goal)
    noise = hp.td3.policy_noise * jax.random.normal(key, next_action.shape)
    noise = jnp.clip(noise, -hp.td3.noise_clip, hp.td3.noise_clip)
    next_action = jnp.clip(next_action + noise, -1.0, 1.0)
    next_q = jnp.min(_twin_q(state, state.target_critic_params, next_obs, goal, anti_goal,
                             next_action), 0)
    # where, not a product: a terminal's next state may be anything, and 0·NaN is NaN.
    target = batch.reward + hp.gamma * jnp.where(batch.discount > 0, batch.discount * next_q, 0.0)
    return jnp.clip(target, *return_bounds(state.cfg, hp.gamma))


def critic_loss(critic_params, state: DDPGState, batch: Transition, target: jax.Array,
                hp: HParams):
    """Σ_i [mean((Q_i − y)²) + λ·mean(m·(Q_i − V_mem)²)], the episodic term as DDPG's.
    Returns (loss, aux): td_loss and episodic_loss summed over the two critics, q_mean of Q_1."""
    obs, goal, anti_goal = ddpg._inputs(state, batch.obs, batch.goal, batch.anti_goal)
    q = _twin_q(state, critic_params, obs, goal, anti_goal, batch.action)  # (2, M)
    td_loss = jnp.sum(jnp.mean((q - target) ** 2, axis=-1))
    mask = batch.episodic_mask.astype(q.dtype)
    episodic_value = jnp.where(mask > 0, batch.episodic_value, 0.0)
    episodic_loss = jnp.sum(jnp.mean(mask * (q - episodic_value) ** 2, axis=-1))
    loss = td_loss + hp.episodic_weight * episodic_loss
    return loss, dict(td_loss=td_loss, episodic_loss=episodic_loss, q_mean=q[0].mean(),
                      target_mean=target.mean())


def actor_loss(actor_params, state: DDPGState, batch: Transition, hp: HParams) -> jax.Array:
    """−mean(Q_1(s, π(s))) + hp.ddpg.action_l2·mean(π(s)²) (TD3 follows Q_1 alone)."""
    actor, critic = ddpg._networks(state.cfg, state.action_size)
    obs, goal, anti_goal = ddpg._inputs(state, batch.obs, batch.goal, batch.anti_goal)
    action = actor.apply(actor_params, obs, goal, anti_goal)
    first_critic = jax.tree.map(lambda p: p[0], state.critic_params)
    q = critic.apply(first_critic, obs, goal, anti_goal, action)
    return -q.mean() + hp.ddpg.action_l2 * jnp.mean(action**2)


def update(state: DDPGState, batch: Transition, hp: HParams,
           key: jax.Array) -> tuple[DDPGState, dict[str, jax.Array]]:
    """One critic step; on every `policy_delay`-th call also an actor step and the Polyak update
    of all targets (τ = hp.ddpg.tau). `state.step` counts calls. Metrics as DDPG's (actor_loss is
    the loss the actor would step on, also on the calls where it does not)."""
    chex.assert_rank([batch.obs, batch.action, batch.goal, batch.anti_goal], 2)
    target = jax.lax.stop_gradient(td_target(state, batch, hp, key))
    (c_loss, aux), c_grads = jax.value_and_grad(critic_loss, has_aux=True)(
        state.critic_params, state, batch, target, hp)
    critic_params, critic_opt_state = ddpg._adam_step(
        state.critic_params, state.critic_opt_state, c_grads, hp.ddpg.critic_lr)
    state = state.replace(critic_params=critic_params, critic_opt_state=critic_opt_state)

    a_loss, a_grads = jax.value_and_grad(actor_loss)(state.actor_params, state, batch, hp)
    actor_params, actor_opt_state = ddpg._adam_step(
        state.actor_params, state.actor_opt_state, a_grads, hp.ddpg.actor_lr)
    delayed = state.step % state.cfg.policy_delay == 0
    keep = lambda new, old: jax.tree.map(lambda n, o: jnp.where(delayed, n, o), new, old)  # noqa
    state = state.replace(
        actor_params=keep(actor_params, state.actor_params),
        actor_opt_state=keep(actor_opt_state, state.actor_opt_state),
        target_actor_params=keep(optax.incremental_update(
            actor_params, state.target_actor_params, step_size=hp.ddpg.tau),
            state.target_actor_params),
        target_critic_params=keep(optax.incremental_update(
            critic_params, state.target_critic_params, step_size=hp.ddpg.tau),
            state.target_critic_params),
        step=state.step + 1)
    return state, dict(critic_loss=c_loss, actor_loss=a_loss, **aux)
