"""Learners: pure `init` / `observe` / `act` / `value` / `update` functions on a state pytree.

Learners know nothing of regions or environments: they see observations, goals, anti-goals and
batches (`rerl_jax.types.Transition`s for DDPG, `Unrolls` for PPO), and read every sweepable
hyperparameter from a traced `HParams`.

- `ddpg`: off-policy, minibatches sampled from the region memories (HER relabelling).
- `ppo`: on-policy, unrolls of the current episode (GAE, clipped surrogate, brax's batching).
"""

from rerl_jax.agents import ddpg, ppo

__all__ = ["ddpg", "ppo"]
