"""Sibling Rivalry (Trott et al., 2019, "Keeping Your Distance: Solving Sparse Reward Tasks
Using Self-Balancing Shaped Rewards") on PPO, as the authors' code runs it
(salesforce/sibling-rivalry, `base/learners/distance.py`, `BaseSiblingRivalryLearner`):

- Env slots come in sibling pairs (2k, 2k + 1) reset with one key: the same start and target.
- g = g*. The policy is conditioned on g only (the authors' `StochasticPolicy(s, g)`), so its
  ḡ input is zero; the value network V(s, g, ḡ) sees the anti-goal (their `Value(...,
  use_antigoal)`).
- Each sibling's anti-goal ḡ is the other's final achieved state: g itself if it succeeded,
  else φ(s_T) (their `env.achieved`).
- An episode ends at its first success (their env: done = success or time limit): the steps
  after it are masked out of the batch (our envs do not terminate).
- Reward (`SRConfig.reward_timing`): r_t = 1[success at t] + shaped_t with
  shaped = min(0, −d(φ(s_{t+1}), g) + d(φ(s_{t+1}), ḡ)) —
  'final' (their shaped_type='terminal', the default): shaped only at the terminal step, γ = 1
  and no bootstrap at the time limit (they force both); 'dense': shaped at every step, hp.gamma,
  the time limit bootstrapped by V(s_T).
- Inclusion: of a pair, the sibling farther from g is always trained on; the closer one only if
  the two final states are within ε = hp.sr.epsilon or it succeeded (ties: sibling 1 counts as
  the closer, as their strict `<`). The excluded rollout's steps get mask 0 (not in the batch).

Since the reward and ḡ depend on the sibling's final state, SR's PPO update runs once, after
the whole episode (`Method.finish_episode`). Readings: docs/ALGORITHM.md §15.
"""

import jax
import jax.numpy as jnp

from rerl_jax import goals as goal_kernels
from rerl_jax.methods.base import EpisodeLabels, Method, Proposal


def propose(ctx, memory, goal_state, tasks, key, hp, progress, first, value_fn):
    """g = g*; ḡ = 0 during the rollout (the policy does not see it; the sibling's final state
    is the value's ḡ once the episode is over)."""
    del ctx, key, hp, progress, first, value_fn
    num_envs = tasks.targets.shape[0]
    proposal = Proposal(
        region_ids=jnp.zeros(num_envs, jnp.int32), goals=tasks.targets,
        anti_goals=jnp.zeros_like(tasks.targets), targets=tasks.targets,
        temperature=jnp.zeros(()), region_probs=jnp.ones(1))
    return proposal, goal_state, memory


def _dist(a, b):
    return jnp.sqrt(jnp.sum(jnp.square(a - b), axis=-1))


def siblings(x: jax.Array) -> jax.Array:
    """The sibling's entry of every env: (B, ...) -> (B, ...) with rows 2k and 2k + 1 swapped."""
    pairs = x.reshape((x.shape[0] // 2, 2) + x.shape[1:])
    return pairs[:, ::-1].reshape(x.shape)


def episode_end(achieved: jax.Array, goal: jax.Array, threshold, done=None) -> tuple:
    """Where one rollout ends and what it achieved: achieved (T+1, G) φ(s_0..s_T), goal (G,),
    done (T+1,) the env's latched done (None: never) ->
    (terminal step () int32: the first t with ‖φ(s_{t+1}) − g‖ ≤ δ, else the env's terminal
     transition (the last live one), else T − 1; succeeded () bool; final achieved (G,): g if
     succeeded, else φ(s_{terminal+1}), the state the rollout ended in)."""
    steps = achieved.shape[0] - 1
    healthy = jnp.ones(steps, bool) if done is None else done[1:] == 0
    hit = (_dist(achieved[1:], goal) <= threshold) & healthy
    succeeded = jnp.any(hit)
    last_live = steps - 1 if done is None else jnp.sum(done[:-1] == 0) - 1
    terminal = jnp.where(succeeded, jnp.argmax(hit), last_live).astype(jnp.int32)
    final = jnp.where(succeeded, goal, achieved[terminal + 1])
    return terminal, succeeded, final


def inclusion(final: jax.Array, goal: jax.Array, succeeded: jax.Array, epsilon) -> jax.Array:
    """The inclusion rule: final (B, G), goal (B, G) (equal within a pair), succeeded (B,) ->
    (B,) bool. The sibling farther from g is always included; the closer one only if
    ‖final_0 − final_1‖ < ε or it succeeded. Sibling 0 is the closer iff d_0 < d_1."""
    f0, f1, g = final[0::2], final[1::2], goal[0::2]
    s0, s1 = succeeded[0::2], succeeded[1::2]
    zero_closer = _dist(g, f0) < _dist(g, f1)
    within = _dist(f0, f1) < epsilon
    include0 = jnp.where(zero_closer, within | s0, True)
    include1 = jnp.where(zero_closer, True, within | s1)
    return jnp.stack([include0, include1], axis=1).reshape(-1)


def rewards(achieved, goal, anti_goal, threshold, terminal, succeeded, timing: str,
            cut=False, gamma=0.0):
    """SR's rewards of one rollout: achieved (T+1, G), goal, anti_goal (G,), terminal () int,
    succeeded () bool -> (rewards (T,), discounts (T,), alive (T,) float: t ≤ terminal).

    cut () bool: the rollout ended at an env terminal (the ant flipped). 'final' timing treats
    it as its time limit (the authors' terminal mode: γ = 1, the shaped reward at the end);
    'dense' gives it SR's shaped reward there forever, γ·shaped/(1 − γ), and no bootstrap, so
    ending early never saves the negative rewards to come (docs/ALGORITHM.md §8a)."""
    steps = achieved.shape[0] - 1
    t = jnp.arange(steps)
    at_end = t == terminal
    alive = t <= terminal
    to_goal = _dist(achieved[1:], goal)
    shaped = jnp.minimum(0.0, -to_goal + _dist(achieved[1:], anti_goal))
    complete = (at_end & succeeded).astype(jnp.float32)
    if timing == "final":
        # Their 'terminal' mode: the time limit is terminal too (no bootstrap, γ = 1).
        reward, discount = complete + at_end * shaped, 1.0 - at_end
    else:
        fail = at_end & cut & ~succeeded
        reward = complete + shaped + jnp.where(fail, gamma * shaped / (1.0 - gamma), 0.0)
        discount = 1.0 - (at_end & (succeeded | fail))
    return reward.astype(jnp.float32), discount.astype(jnp.float32), alive.astype(jnp.float32)


def finish_episode(ctx, trajectory, hp) -> EpisodeLabels:
    """Anti-goals, rewards, terminals and the inclusion mask of the finished episode (B envs in
    sibling pairs)."""
    timing = ctx.cfg.sr.reward_timing
    done = trajectory.done
    if done is None:
        done = jnp.zeros(trajectory.achieved.shape[:2])
    terminal, succeeded, final = jax.vmap(episode_end, in_axes=(0, 0, None, 0))(
        trajectory.achieved, trajectory.goal, ctx.threshold, done)
    cut = jnp.any(done > 0, axis=1)
    anti_goals = siblings(final)
    include = inclusion(final, trajectory.goal, succeeded, hp.sr.epsilon)
    reward, discount, alive = jax.vmap(
        lambda a, g, ag, te, s, c: rewards(a, g, ag, ctx.threshold, te, s, timing, c,
                                           hp.gamma))(
        trajectory.achieved, trajectory.goal, anti_goals, terminal, succeeded, cut)
    gamma = jnp.asarray(1.0 if timing == "final" else hp.gamma, jnp.float32)
    metrics = {
        "sr/included": include.mean(),
        "sr/sibling_distance": _dist(final[0::2], final[1::2]).mean(),
        "sr/episode_steps": (terminal + 1).astype(jnp.float32).mean(),
    }
    return EpisodeLabels(anti_goals=anti_goals, rewards=reward, discounts=discount,
                         mask=alive * include[:, None], gamma=gamma, metrics=metrics)


SR = Method(
    name="sr",
    learner="ppo",
    propose=propose,
    # Per-step reward for logging only (nothing is stored): Eq. 2 is SR's dense shaped reward
    # plus the success bonus. SR learns from `finish_episode`'s rewards.
    reward=goal_kernels.intrinsic_reward,
    reward_range=(None, 1.0),
    uses_regions=False,
    episodic=False,
    description="PPO + Sibling Rivalry: sibling pairs, ḡ = sibling's final state, "
                "min(0, −d(s, g) + d(s, ḡ)) at the end, inclusion rule with ε",
    eval_anti_goal="zero",
    finish_episode=finish_episode,
    sibling_pairs=True,
    policy_anti_goal=False,
    stores_episodes=False,
)
