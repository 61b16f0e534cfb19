"""Registry of methods: `METHODS[name] -> Method`; users add their own with `register_method`."""

from rerl_jax.methods.base import (
    LEARNERS,
    EpisodeLabels,
    GoalState,
    Method,
    Proposal,
    ProposerContext,
    Tasks,
)
from rerl_jax.methods.goalgan import GOALGAN, GOALGAN_DDPG
from rerl_jax.methods.her import HER
from rerl_jax.methods.hgg import HGG
from rerl_jax.methods.rerl import RERL
from rerl_jax.methods.rerl_ppo import RERL_PPO
from rerl_jax.methods.sr import SR

METHODS: dict[str, Method] = {}


def register_method(method: Method, *, overwrite: bool = False) -> Method:
    """Add a method to the registry (so `--method NAME` finds it)."""
    if method.name in METHODS and not overwrite:
        raise ValueError(f"method {method.name!r} is already registered")
    if method.learner not in LEARNERS:
        raise ValueError(f"method {method.name!r}: learner {method.learner!r} unknown; "
                         f"known: {', '.join(LEARNERS)}")
    METHODS[method.name] = method
    return method


def names() -> list[str]:
    return sorted(METHODS)


def get(name: str) -> Method:
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; known: {', '.join(names())}")
    return METHODS[name]


register_method(RERL)
register_method(HER)
register_method(RERL_PPO)
register_method(SR)
register_method(HGG)
register_method(GOALGAN)
register_method(GOALGAN_DDPG)

__all__ = ["LEARNERS", "METHODS", "EpisodeLabels", "GoalState", "Method", "Proposal",
           "ProposerContext", "Tasks", "get", "names", "register_method"]
