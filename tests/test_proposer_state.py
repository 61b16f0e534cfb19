"""A proposer's own state in the runner carry (`Method.init_state`, `Method.observe`): built at
init, carried through the compiled scan, updated after every episode from the episode itself;
methods as presets of proposer × learner, with --proposer / --learner overrides."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from rerl_jax import methods
from rerl_jax.config import ConfigError, DDPGConfig, TrainConfig
from rerl_jax.methods.her import HER
from rerl_jax.train import make_train, resolve_method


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
        del methods.PRESETS["her_counting"], methods.PROPOSERS["her_counting"]


def _fields(method):
    """What the trainer reads of a method: every field but its name and description."""
    return {f.name: getattr(method, f.name) for f in dataclasses.fields(method)
            if f.name not in ("name", "description")}


def _resolve(**overrides):
    return resolve_method(TrainConfig(env="point_nd", **overrides))


def test_presets_are_a_proposer_and_a_learner():
    expect = {"rerl": ("rerl", "ddpg"), "rerl_ppo": ("rerl", "ppo"), "her": ("her", "ddpg"),
              "sr": ("sr", "ppo"), "hgg": ("hgg", "ddpg"), "goalgan": ("goalgan", "ppo"),
              "goalgan_ddpg": ("goalgan", "ddpg")}
    assert {n: (p.proposer, p.learner) for n, p in methods.PRESETS.items()} == expect
    for name, (proposer, learner) in expect.items():
        method, learner_name = _resolve(method=name)
        assert (method.name, learner_name, method.learner) == (name, learner, learner)
        assert method.propose is methods.PROPOSERS[proposer].propose
    rerl_ppo = _resolve(method="rerl_ppo")[0]
    assert rerl_ppo.description.startswith("RERL + PPO")
    goalgan, goalgan_ddpg = _resolve(method="goalgan")[0], _resolve(method="goalgan_ddpg")[0]
    assert not goalgan.stores_episodes and not goalgan.policy_anti_goal
    assert goalgan_ddpg.stores_episodes and goalgan_ddpg.policy_anti_goal


def test_proposer_and_learner_overrides_give_the_preset_of_that_pair():
    for overrides, preset, learner in [
        (dict(method="rerl_ppo", learner="ddpg"), "rerl", "ddpg"),
        (dict(method="rerl", learner="ppo"), "rerl_ppo", "ppo"),
        (dict(method="goalgan", learner="ddpg"), "goalgan_ddpg", "ddpg"),
        (dict(method="goalgan_ddpg", learner="ppo"), "goalgan", "ppo"),
        (dict(method="her", proposer="rerl"), "rerl", "ddpg"),
        (dict(method="rerl_ppo", proposer="goalgan"), "goalgan", "ppo"),
    ]:
        method, learner_name = _resolve(**overrides)
        want = _resolve(method=preset)[0]
        assert _fields(method) == _fields(want), overrides
        assert learner_name == learner
    method, learner_name = _resolve(method="hgg", learner="td3")
    assert (method.name, learner_name, method.learner) == ("hgg+td3", "td3", "ddpg")
    assert _resolve(method="rerl", proposer="rerl", learner="ddpg")[0].name == "rerl"


@pytest.mark.parametrize("overrides,words", [
    (dict(method="magic"), "unknown method 'magic'; known: goalgan, goalgan_ddpg, her, hgg"),
    (dict(proposer="magic"), "unknown proposer 'magic'; known: goalgan, her, hgg, rerl, sr"),
    (dict(learner="sac"), "unknown learner 'sac'; known: ddpg, ppo, td3"),
    (dict(method="rerl_ppo", proposer="hgg"),
     "proposer hgg runs with the learners ddpg, td3; method rerl_ppo's learner is 'ppo'"),
    (dict(method="sr", learner="ddpg"), "proposer sr runs with the learners ppo; --learner is"),
])
def test_an_unknown_name_or_a_pair_that_cannot_run_is_one_line(overrides, words):
    with pytest.raises(ConfigError, match=words) as err:
        _resolve(**overrides)
    assert "\n" not in str(err.value)


def test_a_registered_preset_resolves_and_a_bad_one_is_refused():
    methods.register_preset("hgg_td3", "hgg", "td3", "HGG + TD3")
    try:
        method, learner_name = _resolve(method="hgg_td3")
        assert (method.name, learner_name, method.description) == ("hgg_td3", "td3", "HGG + TD3")
        assert _fields(method) == _fields(_resolve(method="hgg")[0])
        with pytest.raises(ValueError, match="already registered"):
            methods.register_preset("hgg_td3", "hgg", "td3")
    finally:
        del methods.PRESETS["hgg_td3"]
    with pytest.raises(ValueError, match="unknown proposer 'nobody'"):
        methods.register_preset("x", "nobody", "ddpg")
    with pytest.raises(ValueError, match="learner 'sac' unknown"):
        methods.register_method(dataclasses.replace(HER, name="her_sac", learner="sac"))
