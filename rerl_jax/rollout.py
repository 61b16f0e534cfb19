"""B envs stepped as a `lax.scan` over time (time-major inside, batch-major out).

`run_episode` rolls a whole episode with a `policy(obs (B, O), goals (B, G), anti_goals (B, G),
key) -> actions (B, A)`; goals and anti-goals stay fixed for the episode (Algorithm 2, lines
7–15). `unroll` rolls any number of steps with a policy that also returns per-step extras (PPO's
pre-tanh actions and log-probabilities), so an episode can be collected in unrolls with learner
updates between them; `episode_from_steps` assembles the `Episode` from the steps either way.
Envs are reset by the caller, so that goals can depend on the task each reset drew; within an
episode `unroll(restart=...)` can put an env that hit a terminal back at its start (PPO).
"""

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from brax.envs.base import State

from rerl_jax.types import Trajectory

Policy = Callable[[jax.Array, jax.Array, jax.Array, jax.Array], jax.Array]
ExtrasPolicy = Callable[[jax.Array, jax.Array, jax.Array, jax.Array], tuple[jax.Array, Any]]
"""Like `Policy` but returns (actions (B, A), extras): any pytree with leading axis B."""


class Steps(NamedTuple):
    """L steps of B envs, time-major."""

    obs: jax.Array  # (L, B, O) s_t, the state each action was taken in
    actions: jax.Array  # (L, B, A) a_t
    extras: Any  # the policy's extras, leading axes (L, B)
    achieved: jax.Array  # (L, B, G) φ(s_{t+1})
    done: jax.Array  # (L, B) the env's latched done of s_{t+1} (1.0 from its first unhealthy
    # state on; always 0 for envs that never terminate). With restarts it latches still: the
    # episode (what the memory stores) is the env's first life, the restarted lives after it
    # are for the on-policy learner only.
    reached: jax.Array | None = None  # (L, B) bool, with `unroll(retarget=...)` only: the env
    # has come within δ of its goal g by s_{t+1} (so a_{t+1} is taken on the retarget)
    restarted: jax.Array | None = None  # (L, B) bool, with `unroll(restart=...)` only: s_{t+1}
    # was a terminal (unhealthy) and the env was put back at its restart state, so obs[t+1] is
    # that state's and achieved[t] still the terminal's φ(s_{t+1})


class Episode(NamedTuple):
    """What one episode of B envs produced."""

    trajectory: Trajectory  # leading axis B; bootstrap_value still 0 (the caller fills it)
    success: jax.Array  # (B,) ever within δ of the task's target g* (paper D.2), before any
    # terminal (a state past the env's first unhealthy one never counts)
    reached_goal: jax.Array  # (B,) ever within δ of the episode's goal g, likewise
    final_distance: jax.Array  # (B,) ‖φ(s_T) − g*‖, or at the terminal s_k where there is one
    terminated: jax.Array  # (B,) the episode hit a terminal (e.g. the ant flipped)
    done_fraction: jax.Array  # (B,) share of the T steps after the terminal (masked out)
    final_state: State  # env states after the last step (batched)


EPISODE_METRICS = ("success", "intrinsic_success", "final_distance", "terminated",
                   "done_fraction")


def episode_metrics(episode: Episode) -> dict:
    """An episode's metrics (EPISODE_METRICS), each the mean over its envs: success rate on g*,
    on g, mean final distance to g*, terminated share, share of steps after a terminal."""
    return {"success": episode.success.mean(), "intrinsic_success": episode.reached_goal.mean(),
            "final_distance": episode.final_distance.mean(),
            "terminated": episode.terminated.mean(), "done_fraction": episode.done_fraction.mean()}


def set_targets(env_state: State, targets: jax.Array) -> State:
    """Replace the task targets g* (B, G) drawn by reset; they do not enter the dynamics."""
    return env_state.replace(info={**env_state.info, "target": targets})


def reset_envs(env, key: jax.Array, num_envs: int, sibling_pairs: bool = False) -> State:
    """Reset `num_envs` envs with independent keys (batched brax State). sibling_pairs: envs
    2k and 2k + 1 share a key, so they draw the same start and target (Sibling Rivalry)."""
    if not sibling_pairs:
        return jax.vmap(env.reset)(jax.random.split(key, num_envs))
    if num_envs % 2:
        raise ValueError(f"sibling pairs need an even number of envs, got {num_envs}")
    keys = jnp.repeat(jax.random.split(key, num_envs // 2), 2, axis=0)
    return jax.vmap(env.reset)(keys)


def unroll(env, env_state: State, goals: jax.Array, anti_goals: jax.Array,
           policy: ExtrasPolicy, key: jax.Array, length: int, retarget: jax.Array | None = None,
           reached: jax.Array | None = None, restart: State | None = None,
           latched: jax.Array | None = None) -> tuple[State, Steps]:
    """Step B envs `length` times from `env_state` under fixed (g, ḡ) (B, G) each.

    retarget: optional (B, G). An env acts on it instead of g from the step after its achieved
    goal first comes within δ of g (before any terminal): `RERLConfig.after_goal = 'target'`,
    retarget = g*. `reached` (B,) bool says which envs had already reached g before this unroll
    (an episode collected in periods); default none. Steps.reached is then filled.

    restart: optional batched State (B envs), e.g. the episode's reset states. An env whose step
    ends in a terminal (its `done` turns 1) carries on from its restart state instead, under the
    same (g, ḡ), as brax's auto-reset wrapper restores its first state (Steps.restarted says
    where); with `retarget` each life acts on g until it reaches g itself. `latched` (B,) is
    the episode's latched done before this unroll, for an episode collected in periods
    (default env_state.done); Steps.done goes on latching from it, so the episode's first life
    ends where it did without restarts.
    Returns (the states after the last step, the `Steps`)."""
    achieved_fn = jax.vmap(env.achieved_goal)
    step_fn = jax.vmap(env.step)

    def step(carry, step_key: jax.Array):
        state, reached, latched = carry
        acting = goals if retarget is None else jnp.where(reached[:, None], retarget, goals)
        actions, extras = policy(state.obs, acting, anti_goals, step_key)
        next_state = step_fn(state, actions)
        achieved = achieved_fn(next_state)
        latched = jnp.maximum(latched, next_state.done)
        if retarget is not None:  # reached within the life (restarts) or the first life
            near = jnp.linalg.norm(achieved - goals, axis=-1) <= env.goal_threshold
            healthy = (latched == 0) if restart is None else (next_state.done == 0)
            reached = reached | (near & healthy)
        restarted = None
        if restart is not None:
            restarted = next_state.done > 0
            next_state = jax.tree.map(
                lambda fresh, now: jnp.where(
                    restarted.reshape(restarted.shape + (1,) * (now.ndim - 1)), fresh, now),
                restart, next_state)
            reached = reached & ~restarted  # a new life acts on g until it reaches g again
        return (next_state, reached, latched), Steps(
            state.obs, actions, extras, achieved, latched,
            None if retarget is None else reached, restarted)

    if reached is None:
        reached = jnp.zeros(goals.shape[0], bool)
    if latched is None:
        latched = env_state.done
    (final_state, _, _), steps = jax.lax.scan(step, (env_state, reached, latched),
                                              jax.random.split(key, length))
    return final_state, steps


def run_episode(
    env, env_state: State, goals: jax.Array, anti_goals: jax.Array, policy: Policy, key: jax.Array
) -> Episode:
    """Roll B envs for `env.episode_length` steps from `env_state`.

    Args:
      env: a GoalEnv (unbatched; vmapped here).
      env_state: batched State right after reset (targets possibly replaced).
      goals, anti_goals: (B, G) the conditioning (g, ḡ) of the episode.
      policy: batched policy, see module docstring.
      key: PRNG key for the policy's exploration.
    """
    with_extras = lambda *args: (policy(*args), ())  # noqa: E731
    final_state, steps = unroll(env, env_state, goals, anti_goals, with_extras, key,
                                env.episode_length)
    return episode_from_steps(env, env_state, final_state, steps, goals, anti_goals)


def episode_from_steps(env, env_state: State, final_state: State, steps: Steps,
                       goals: jax.Array, anti_goals: jax.Array) -> Episode:
    """The `Episode` of T = env.episode_length steps (time-major `steps`, L = T) taken from
    `env_state` (right after reset) to `final_state`, under (g, ḡ) (B, G)."""
    start = EpisodeStart(targets=env_state.info["target"], starts=env_state.info["start"],
                         achieved=jax.vmap(env.achieved_goal)(env_state), done=env_state.done)
    return assemble_episode(env.goal_threshold, start, final_state, steps, goals, anti_goals)


class EpisodeStart(NamedTuple):
    """What `assemble_episode` needs of B envs' states right after their reset."""

    targets: jax.Array  # (B, G) g* the episode is scored against
    starts: jax.Array  # (B, G) the reset's φ(s_0) = ḡ*
    achieved: jax.Array  # (B, G) φ(s_0) of the reset state
    done: jax.Array  # (B,) the reset state's done (0)


def assemble_episode(threshold: float, start: EpisodeStart, final_state: State, steps: Steps,
                     goals: jax.Array, anti_goals: jax.Array) -> Episode:
    """The `Episode` of B envs from their `start`, time-major `steps` (T, B, ...) and
    `final_state` (batched, after the last step), under (g, ḡ) (B, G)."""
    targets = start.targets
    # Time-major (T, B, ...) -> batch-major (B, T, ...), with s_0 / s_T prepended / appended.
    obs = jnp.concatenate([steps.obs, final_state.obs[None]], axis=0).swapaxes(0, 1)
    achieved = jnp.concatenate([start.achieved[None], steps.achieved], axis=0).swapaxes(0, 1)
    actions = steps.actions.swapaxes(0, 1)
    done = jnp.concatenate([start.done[None], steps.done], axis=0).swapaxes(0, 1)  # (B, T+1)
    healthy = done[:, 1:] == 0  # s_1 .. s_T before any terminal

    dist_target = jnp.linalg.norm(achieved[:, 1:] - targets[:, None], axis=-1)  # (B, T)
    # The first life's last state: s_T, or the terminal s_k (the first done state). Without
    # restarts the physics is frozen after s_k, so this is φ(s_T) either way.
    last = jnp.where(done[:, -1] > 0, jnp.argmax(done > 0, axis=1), done.shape[1] - 1)
    last_live_achieved = jnp.take_along_axis(achieved, last[:, None, None], axis=1)[:, 0]
    dist_goal = jnp.linalg.norm(achieved[:, 1:] - goals[:, None], axis=-1)
    trajectory = Trajectory(
        obs=obs,
        actions=actions,
        achieved=achieved,
        goal=goals,
        anti_goal=anti_goals,
        target=targets,
        start=start.starts,
        bootstrap_value=jnp.zeros(goals.shape[0], goals.dtype),
        done=done,
        restarted=None if steps.restarted is None else steps.restarted.swapaxes(0, 1),
    )
    return Episode(
        trajectory=trajectory,
        success=jnp.any((dist_target <= threshold) & healthy, axis=1),
        reached_goal=jnp.any((dist_goal <= threshold) & healthy, axis=1),
        final_distance=jnp.linalg.norm(last_live_achieved - targets, axis=-1),
        terminated=done[:, -1] > 0,
        done_fraction=1.0 - (done[:, :-1] == 0).mean(axis=1),  # transitions after a terminal
        final_state=final_state,
    )
