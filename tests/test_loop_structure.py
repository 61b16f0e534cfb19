"""No rolled loop inside the off-policy learners' gradient-step scan, nor in the sampler it
calls (session 25).

On a GPU a rolled loop (`while_loop`, `fori_loop`, a `scan` not fully unrolled) runs iteration
by iteration, its kernels launched each time and its stop condition read back to the host. One
nested in the gradient-step scan costs that at every gradient step: `jnp.searchsorted`'s default
loop inside `memory.sample` made `rerl` 26% slower on an H200 (docs/PERFORMANCE.md §3d). The
check reads the traced program (no compile), so it is cheap.
"""

import jax
import jax.numpy as jnp
import pytest

from rerl_jax import memory
from rerl_jax.config import DDPGConfig, TD3Config, TrainConfig
from rerl_jax.train import make_train

UPDATES = 37  # gradient steps per update phase: a scan length nothing else here has
NUM_ENVS, HORIZON = 8, 100  # point_nd's episode


def _loops(jaxpr, inside=False):
    """(name, length, unroll, inside) of every loop of a jaxpr and its nested jaxprs; inside:
    the loop sits in the body of a scan of UPDATES steps."""
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        length = eqn.params.get("length")
        if name in ("scan", "while"):
            yield name, length, eqn.params.get("unroll"), inside
        nested = inside or (name == "scan" and length == UPDATES)
        for param in eqn.params.values():
            for sub in param if isinstance(param, (tuple, list)) else (param,):
                inner = getattr(sub, "jaxpr", None)
                if inner is not None:
                    yield from _loops(getattr(inner, "jaxpr", inner), nested)


@pytest.mark.parametrize("method, learner", [("rerl", "ddpg"), ("her", "ddpg"), ("her", "td3")])
def test_gradient_steps_hold_no_rolled_loop(method, learner):
    cfg = TrainConfig(env="point_nd", method=method, learner=learner, num_envs=NUM_ENVS,
                      batch_size=16, updates_per_env_step=UPDATES / (NUM_ENVS * HORIZON),
                      total_env_steps=NUM_ENVS * HORIZON * 2, iterations_per_chunk=1,
                      region_capacity=4, ddpg=DDPGConfig(actor_hidden=(8,), critic_hidden=(8,)),
                      td3=TD3Config(actor_hidden=(8,), critic_hidden=(8,)))
    trainer = make_train(cfg)
    assert trainer.updates_per_iteration == UPDATES
    runner = jax.eval_shape(trainer.init, jax.random.PRNGKey(0), cfg.hp)
    jaxpr = jax.make_jaxpr(lambda r: trainer.train_chunk(r, cfg.hp))(runner).jaxpr
    loops = list(_loops(jaxpr))
    assert any(name == "scan" and length == UPDATES for name, length, _, _ in loops)
    rolled = [(name, length, unroll) for name, length, unroll, inside in loops
              if inside and not (name == "scan" and unroll == length)]
    assert not rolled, f"rolled loops inside the gradient-step scan: {rolled}"


def test_the_sampler_holds_no_rolled_loop():
    """`memory.sample` (with or without a precomputed index) traces to fully unrolled scans
    only (session 25: `sample` 0.29 -> 0.71 ms on an H200 with jnp.searchsorted's loop)."""
    mem = memory.RegionMemory.create(3, 4, 6, 3, 2, 2)
    draw = lambda m, k: memory.sample(m, k, 64, jnp.ones(3), 0.5, threshold=0.5,  # noqa: E731
                                      gamma=0.9)
    loops = list(_loops(jax.make_jaxpr(draw)(mem, jax.random.PRNGKey(5)).jaxpr, inside=True))
    assert all(name == "scan" and unroll == length for name, length, unroll, _ in loops), loops
