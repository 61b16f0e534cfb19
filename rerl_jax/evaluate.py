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
    fell_per_goal: jax.Array  # (K,) share of each eval goal's episodes that fell before g*
    final_distance: jax.Array  # () mean ‖φ(s_T) − g*‖
    terminated: jax.Array  # () share of eval episodes that hit a terminal (the ant flipped)
    action_saturation: jax.Array  # () share of action entries with |a| ≥ SATURATED, live steps
    goals: jax.Array  # (K, G) the eval goals
    # Where the falls are (`fall_stats`): the failures that a fall explains, and when and where
    # the ant fell. In envs that never terminate: 0, 0, NaN, NaN.
    fell_before_success: jax.Array  # () share of episodes that fell before reaching g*
    fell_after_success: jax.Array  # () share that reached g* and fell later
    fall_time: jax.Array  # () mean k / T over the episodes that fell, s_k the first fallen state
    fall_distance: jax.Array  # () mean ‖φ(s_k) − g*‖ over the episodes that fell before g*
    # Why they fell (`fall_causes`): the share of the episodes that fell whose s_k fails each
    # health condition (envs.base.FALL_CAUSES), and the share none explains; NaN if none fell.
    fall_upside_down: jax.Array  # () the torso's up axis points down (a flip)
    fall_too_low: jax.Array  # () torso height below the healthy range
    fall_too_high: jax.Array  # () torso height above it (a hop)
    fall_diverged: jax.Array  # () none of the three: the solver diverged


def action_saturation(actions, done) -> jax.Array:
    """Share of the action entries with |a| ≥ SATURATED over the live steps (before a terminal).

    actions (B, T, A); done (B, T+1) latched (`rollout.Episode`) -> () in [0, 1]. Saturated
    actions are where the deterministic policy has stopped listening to the action-L2 penalty
    (and, on the ant, what flips it)."""
    live = (done[:, :-1] == 0)[..., None]  # (B, T, 1)
    saturated = (jnp.abs(actions) >= SATURATED) & live
    return jnp.sum(saturated) / jnp.maximum(jnp.sum(live) * actions.shape[-1], 1)


def fall_stats(achieved, done, targets, threshold) -> dict:
    """Where an episode's fall lies against its success (the ant: a terminal when it flips).

    achieved (B, T+1, G) φ(s_0..s_T); done (B, T+1) latched (`rollout.Episode`); targets (B, G)
    g*; threshold δ -> {name: ()}:
    - fell_before_success: share of episodes with a first fallen state s_k (done[k] first 1)
      and no s_t, 1 ≤ t < k, within δ of g*, i.e. the failures a fall explains. So
      1 − success − fell_before_success is the share that failed upright.
    - fell_after_success: share with a fall after some s_t, t < k, within δ of g* (a success).
    - fall_time: mean k / T over the episodes that fell (NaN when none did).
    - fall_distance: mean ‖φ(s_k) − g*‖ over the episodes that fell before success (NaN if none).
    """
    steps = done.shape[1] - 1
    fell, k = _first_fall(done)
    before = fell_before_success(achieved, done, targets, threshold)
    reached_before = fell & ~before
    at_fall = jnp.take_along_axis(achieved, k[:, None, None], axis=1)[:, 0]
    distance = jnp.linalg.norm(at_fall - targets, axis=-1)
    return {"fell_before_success": before.mean(),
            "fell_after_success": (fell & reached_before).mean(),
            "fall_time": _mean_over(fell, k / steps),
            "fall_distance": _mean_over(before, distance)}


def fell_before_success(achieved, done, targets, threshold) -> jax.Array:
    """bool (B,): whether each episode fell (a first fallen state s_k) with no s_t, 1 ≤ t < k,
    within δ of g* before it. Shapes as `fall_stats`."""
    fell, k = _first_fall(done)
    index = jnp.arange(1, done.shape[1])
    within = jnp.linalg.norm(achieved[:, 1:] - targets[:, None], axis=-1) <= threshold
    return fell & ~jnp.any(within & (index[None] < k[:, None]), axis=1)


def fall_causes(obs, done, env_fall_causes) -> dict:
    """Which health condition ended the episodes that fell.

    obs (B, T+1, O) s_0..s_T; done (B, T+1) latched; env_fall_causes: the env's
    `fall_causes`, obs (O,) -> bool (C,) in envs.base.FALL_CAUSES' order ->
    {fall_<cause>: ()} the share of the episodes that fell whose first fallen state s_k fails
    that condition (a state may fail several), and fall_diverged: the share failing none (the
    env replaces a diverged state by its last finite one, so s_k looks healthy); each NaN where
    no episode fell. obs[k] is s_k itself: the env freezes the physics after a terminal."""
    fell, k = _first_fall(done)
    at_fall = jnp.take_along_axis(obs, k[:, None, None], axis=1)[:, 0]  # (B, O)
    causes = jax.vmap(env_fall_causes)(at_fall)  # (B, C)
    names = ("fall_upside_down", "fall_too_low", "fall_too_high")
    return {**{name: _mean_over(fell, causes[:, c]) for c, name in enumerate(names)},
            "fall_diverged": _mean_over(fell, ~jnp.any(causes, axis=1))}


def _first_fall(done):
    """done (B, T+1) latched -> (fell (B,) bool, k (B,) index of the first fallen state s_k;
    0 where none fell, so callers mask with fell)."""
    return done[:, -1] > 0, jnp.argmax(done > 0, axis=1)


def _mean_over(mask, values):
    """Mean of values (B,) over mask (B,) bool; NaN where the mask is empty."""
    return jnp.where(mask.any(), jnp.sum(jnp.where(mask, values, 0.0))
                     / jnp.maximum(mask.sum(), 1), jnp.nan)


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

        def per_goal(values):  # (K·E,) -> (K,): the mean over each goal's episodes
            return values.astype(jnp.float32).reshape(num_goals, episodes_per_goal).mean(axis=1)

        trajectory = episode.trajectory
        fell = fell_before_success(trajectory.achieved, trajectory.done, targets,
                                   env.goal_threshold)
        return EvalResult(
            success_rate=episode.success.mean(),
            success_per_goal=per_goal(episode.success),
            fell_per_goal=per_goal(fell),
            final_distance=episode.final_distance.mean(),
            terminated=episode.terminated.mean(),
            action_saturation=action_saturation(trajectory.actions, trajectory.done),
            goals=eval_goals,
            **fall_stats(trajectory.achieved, trajectory.done, targets, env.goal_threshold),
            **fall_causes(trajectory.obs, trajectory.done, env.fall_causes),
        )

    return evaluate
