"""A proposer's own state in the runner carry (`Method.init_state`, `Method.observe`): built at
init, carried through the compiled scan, updated after every episode from the episode itself."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from rerl_jax import methods
from rerl_jax.config import DDPGConfig, TrainConfig
from rerl_jax.methods.her import HER
from rerl_jax.train import make_train


@struct.dataclass
class Counter:
    episodes: jax.Array  # () episodes seen
    reached: jax.Array  # () summed success
    last_goal: jax.Array  # (G,) env 0's goal of the last episode


def _init(ctx, goal_size, key):
    return Counter(episodes=jnp.zeros((), jnp.int32), reached=jnp.zeros(()),
                   last_goal=jnp.zeros(goal_size))


def _observe(ctx, state, episode, proposal, hp):
    return Counter(episodes=state.episodes + episode.success.shape[0],
                   reached=state.reached + episode.success.sum(),
                   last_goal=proposal.goals[0])


def test_proposer_state_is_carried_and_observed():
    method = dataclasses.replace(HER, name="her_counting", init_state=_init, observe=_observe)
    methods.register_method(method, overwrite=True)
    try:
        cfg = TrainConfig(env="point_nd", method="her_counting", num_envs=8,
                          total_env_steps=8 * 100 * 3, region_capacity=4, batch_size=16,
                          updates_per_env_step=0.004, iterations_per_chunk=3,
                          ddpg=DDPGConfig(actor_hidden=(16,), critic_hidden=(16,)))
        trainer = make_train(cfg)
        runner = trainer.init(jax.random.PRNGKey(0), cfg.hp)
        assert isinstance(runner.goals, Counter) and int(runner.goals.episodes) == 0
        runner, metrics = trainer.train_chunk(runner, cfg.hp)
        assert int(runner.goals.episodes) == 3 * 8
        np.testing.assert_allclose(float(runner.goals.reached),
                                   8 * float(np.sum(metrics["success"])), rtol=1e-5)
        np.testing.assert_array_equal(runner.goals.last_goal, runner.proposal.goals[0])
    finally:
        del methods.METHODS["her_counting"]
