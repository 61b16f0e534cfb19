"""A user's own goal proposer in a few lines: each env's goal is drawn uniformly from the env's
goal box (a curriculum-free baseline), trained with HER relabelling and the sparse reward.

    python experiments/examples/uniform_goals.py --env point_maze      # --method uniform_goals

It runs with an off-policy or an on-policy learner (`learners`); `configure` reads the env's
goal box once, when the trainer is built. The episode is still scored against the task g*.
"""

import dataclasses
import sys

import jax
import jax.numpy as jnp

import envs
from rerl_jax import methods
from rerl_jax.goals import sparse_reward
from rerl_jax.methods import Method, Proposal


def make_propose(low, high):
    def propose(ctx, memory, state, tasks, key, hp, progress, first, value_fn):
        num_envs, goal_size = tasks.targets.shape
        goals = jax.random.uniform(key, (num_envs, goal_size), minval=low, maxval=high)
        proposal = Proposal(region_ids=jnp.zeros(num_envs, jnp.int32), goals=goals,
                            anti_goals=jnp.zeros_like(goals), targets=tasks.targets,
                            temperature=jnp.zeros(()), region_probs=jnp.ones(1))
        return proposal, state, memory
    return propose


def configure(method, cfg):
    low, high = envs.make(cfg.env, **cfg.env_overrides()).goal_bounds()
    return dataclasses.replace(method, propose=make_propose(jnp.asarray(low), jnp.asarray(high)))


UNIFORM_GOALS = Method(
    name="uniform_goals", learner="ddpg", learners=("ddpg", "ppo"),
    propose=make_propose(0.0, 0.0),  # replaced by `configure` with the env's goal box
    reward=sparse_reward, reward_range=(-1.0, 0.0), uses_regions=False, episodic=False,
    description="goals uniform over the env's goal box, HER relabelling, sparse reward",
    eval_anti_goal="zero", configure=configure)

methods.register_method(UNIFORM_GOALS, overwrite=True)  # --method uniform_goals (DDPG)
methods.register_preset("uniform_goals_ppo", "uniform_goals", "ppo", overwrite=True)

if __name__ == "__main__":
    from rerl_jax import cli

    sys.exit(cli.main(["train", "--method", "uniform_goals", *sys.argv[1:]]))
