"""Jitted evaluation on the env's eval goals (paper D.2).

Every eval goal is the target g* of `episodes_per_goal` episodes, conditioned on g = g* and
ḡ = φ(s_0), with deterministic actions. An episode succeeds if the agent is ever within δ of
g* — the paper's "obtains 1 as the reward" of Eq. 2.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from rerl_jax.rollout import Policy, reset_envs, run_episode, set_targets

SATURATED = 0.95  # |a| past which tanh's gradient is < 0.1 of its value at 0


class EvalResult(NamedTuple):
    success_rate: jax.Array  # () mean over all eval episodes
    success_per_goal: jax.Array  # (K,) mean over the episodes of each eval goal
    final_distance: jax.Array  # () mean ‖φ(s_T) − g*‖
    terminated: jax.Array  # () share of eval episodes that hit a terminal (the ant flipped)
    action_saturation: jax.Array  # () share of action entries with |a| ≥ SATURATED, live steps
    goals: jax.Array  # (K, G) the eval goals


def action_saturation(actions, done) -> jax.Array:
    """Share of the action entries with |a| ≥ SATURATED over the live steps (before a terminal).

    actions (B, T, A); done (B, T+1) latched (`rollout.Episode`) -> () in [0, 1]. Saturated
    actions are where the deterministic policy has stopped listening to the action-L2 penalty
    (and, on the ant, what flips it)."""
    live = (done[:, :-1] == 0)[..., None]  # (B, T, 1)
    saturated = (jnp.abs(actions) >= SATURATED) & live
    return jnp.sum(saturated) / jnp.maximum(jnp.sum(live) * actions.shape[-1], 1)


def make_evaluate(env, episodes_per_goal: int, anti_goal: str = "start"):
    """Returns `evaluate(policy, key) -> EvalResult`; `policy` must be deterministic.

    anti_goal: 'start' conditions on ḡ = φ(s_0) (RERL's ḡ*); 'zero' on ḡ = 0, for methods
    trained without an anti-goal (HER), so evaluation stays in their training distribution.
    """
    if anti_goal not in ("start", "zero"):
        raise ValueError(f"anti_goal must be 'start' or 'zero', got {anti_goal!r}")
    eval_goals = jnp.asarray(env.eval_goals())
    num_goals = eval_goals.shape[0]
    targets = jnp.repeat(eval_goals, episodes_per_goal, axis=0)  # (K·E, G)

    def evaluate(policy: Policy, key: jax.Array) -> EvalResult:
        reset_key, policy_key = jax.random.split(key)
        state = set_targets(reset_envs(env, reset_key, targets.shape[0]), targets)
        anti_goals = state.info["start"]
        if anti_goal == "zero":
            anti_goals = jnp.zeros_like(anti_goals)
        episode = run_episode(env, state, targets, anti_goals, policy, policy_key)
        per_goal = episode.success.reshape(num_goals, episodes_per_goal).mean(axis=1)
        return EvalResult(
            success_rate=episode.success.mean(),
            success_per_goal=per_goal,
            final_distance=episode.final_distance.mean(),
            terminated=episode.terminated.mean(),
            action_saturation=action_saturation(episode.trajectory.actions,
                                                episode.trajectory.done),
            goals=eval_goals,
        )

    return evaluate
