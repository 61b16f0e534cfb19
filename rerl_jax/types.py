"""Records that cross function boundaries in the trainer.

Short-lived records are NamedTuples (pytrees for free); state carried through `jit`/`scan`
is a `flax.struct.dataclass` and lives next to the code that owns it.
Shape comments use B = envs, T = episode length, O = observation size, A = action size,
G = goal size. A leading batch axis may be added by callers (vmap).
"""

from typing import Any, NamedTuple

import jax

# EvalResult's fields from `evaluate.fall_stats`, in the order metrics rows and curves.csv
# write them (here, not in evaluate.py, so that the host loop reads them without importing
# brax: mjx prints to stdout on import, see envs/__init__.py).
# The last four: which health condition the first fallen state fails (`evaluate.fall_causes`,
# one per envs.base.FALL_CAUSES, then the falls none of them explains: a diverged solver).
FALL_FIELDS = ("fell_before_success", "fell_after_success", "fall_time", "fall_distance",
               "fall_upside_down", "fall_too_low", "fall_too_high", "fall_diverged")


class Transition(NamedTuple):
    """One learner sample (s_t, a_t, r_t, s_{t+1}) under goal g and anti-goal ḡ."""

    obs: jax.Array  # (O,) s_t
    action: jax.Array  # (A,) a_t in [-1, 1]
    reward: jax.Array  # () r(s_t, a_t | g, ḡ), Eq. 2 (or the method's own reward); on a
    # terminal transition plus γ·V_fail, the pessimistic value past it (memory.failure_values)
    next_obs: jax.Array  # (O,) s_{t+1}
    discount: jax.Array  # () 1 - terminal; a time-limit truncation is never terminal
    goal: jax.Array  # (G,) g the policy is conditioned on (maybe HER-relabelled)
    anti_goal: jax.Array  # (G,) ḡ
    episodic_value: jax.Array  # () V_mem(s_t, g, ḡ) on the return scale (Eq. 12)
    episodic_mask: jax.Array  # () 1.0 where episodic_value is valid for this (g, ḡ)
    relabelled: jax.Array  # () bool, goal was replaced by a future achieved goal (HER)


class Trajectory(NamedTuple):
    """One episode of one env, as written into a region memory."""

    obs: jax.Array  # (T+1, O) s_0 .. s_T
    actions: jax.Array  # (T, A)
    achieved: jax.Array  # (T+1, G) φ(s_0) .. φ(s_T)
    goal: jax.Array  # (G,) g of the episode
    anti_goal: jax.Array  # (G,) ḡ of the episode
    target: jax.Array  # (G,) g*, the task's terminal goal
    start: jax.Array  # (G,) φ(s_0), the task's original anti-goal ḡ*
    bootstrap_value: jax.Array  # () learner's V(s_T, g, ḡ): the return beyond the horizon
    done: Any = None  # (T+1,) 1.0 from the first unhealthy state on (latched; the env's
    # `done`), so transition t is live iff done[t] = 0 and terminal iff done[t+1] > done[t];
    # None = never done (every step live)
    restarted: Any = None  # (T,) bool: transition t ended in a terminal and the env went on
    # from its restart state (`rollout.unroll(restart=...)`); None = no restarts


class Unrolls(NamedTuple):
    """A PPO batch: M unrolls of U consecutive steps under one (g, ḡ) each (U = unroll length).

    Every unroll carries its U + 1 states, the last one bootstrapping the unroll's GAE, as brax's
    PPO bootstraps each unroll with the value of its last next-observation.
    """

    obs: jax.Array  # (M, U+1, O) s_t .. s_{t+U}
    goal: jax.Array  # (M, G) g of the unroll's episode
    anti_goal: jax.Array  # (M, G) ḡ the value network sees (the policy's may be zeroed)
    raw_action: jax.Array  # (M, U, A) pre-tanh sample u_t (the env took tanh(u_t))
    log_prob: jax.Array  # (M, U) behaviour log π(u_t | s_t, g, ḡ)
    reward: jax.Array  # (M, U) r_t, unscaled
    discount: jax.Array  # (M, U) 1 − terminal_t (a time limit is not terminal)
    mask: jax.Array  # (M, U) 1.0 where the step is in the batch (SR: excluded sibling, after
    # its terminal step: 0)
    episodic_value: jax.Array  # (M, U) V_mem(x_t) of Eq. 12, unscaled return scale
    episodic_mask: jax.Array  # (M, U) 1.0 where episodic_value is valid
