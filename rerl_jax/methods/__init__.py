"""Registries of goal proposers and of methods (named proposer × learner presets).

`PROPOSERS[name] -> Method` (the proposer side, with the kinds of learner it runs with);
`PRESETS[name] -> Preset` (what `--method NAME` means: a proposer and a learner name). Users add
their own with `register_method` (a proposer and a preset of the same name with its own
learner) and `register_preset`; `rerl_jax.train.resolve_method` applies `--proposer` and
`--learner` on top of a preset.
"""

from typing import NamedTuple

from rerl_jax.methods.base import (
    LEARNERS,
    EpisodeLabels,
    GoalState,
    Method,
    Proposal,
    ProposerContext,
    Tasks,
)
from rerl_jax.methods.goalgan import GOALGAN
from rerl_jax.methods.her import HER
from rerl_jax.methods.hgg import HGG
from rerl_jax.methods.rerl import RERL
from rerl_jax.methods.sr import SR


class Preset(NamedTuple):
    """A named method: a proposer and a learner (a name of `rerl_jax.train.LEARNERS`)."""

    name: str
    proposer: str
    learner: str
    description: str


PROPOSERS: dict[str, Method] = {}
PRESETS: dict[str, Preset] = {}
METHODS = PRESETS  # the name `--method` looks up (kept for code written before presets)


def register_method(method: Method, *, overwrite: bool = False) -> Method:
    """Add a proposer, and a preset of the same name with its own learner (so `--method NAME`
    finds it)."""
    if method.name in PROPOSERS and not overwrite:
        raise ValueError(f"proposer {method.name!r} is already registered")
    for kind in method.learner_kinds:
        if kind not in LEARNERS:
            raise ValueError(f"method {method.name!r}: learner {kind!r} unknown; "
                             f"known: {', '.join(LEARNERS)}")
    if method.learner not in method.learner_kinds:
        raise ValueError(f"method {method.name!r}: its learner {method.learner!r} is not one of "
                         f"its learners {method.learner_kinds}")
    PROPOSERS[method.name] = method
    register_preset(method.name, method.name, method.learner, method.description,
                    overwrite=overwrite)
    return method


def register_preset(name: str, proposer: str, learner: str, description: str = "", *,
                    overwrite: bool = False) -> Preset:
    """Name a proposer × learner pair (`--method NAME`); the pair is checked when a run
    resolves it (the learner registry lives with the trainer)."""
    if name in PRESETS and not overwrite:
        raise ValueError(f"method {name!r} is already registered")
    if proposer not in PROPOSERS:
        raise ValueError(f"preset {name!r}: unknown proposer {proposer!r}; known: "
                         f"{', '.join(proposer_names())}")
    PRESETS[name] = Preset(name, proposer, learner, description or PROPOSERS[proposer].description)
    return PRESETS[name]


def names() -> list[str]:
    """Method (preset) names."""
    return sorted(PRESETS)


def proposer_names() -> list[str]:
    return sorted(PROPOSERS)


def preset(name: str) -> Preset:
    if name not in PRESETS:
        raise ValueError(f"unknown method {name!r}; known: {', '.join(names())}")
    return PRESETS[name]


def proposer(name: str) -> Method:
    if name not in PROPOSERS:
        raise ValueError(f"unknown proposer {name!r}; known: {', '.join(proposer_names())}")
    return PROPOSERS[name]


def get(name: str) -> Method:
    """The proposer of method (preset) `name` as the preset's learner runs it, for callers that
    need its properties (regions, sibling pairs) before a trainer is built."""
    from rerl_jax.train import LEARNERS as learner_kinds  # noqa: PLC0415  (train imports us)

    entry = preset(name)
    method = proposer(entry.proposer)
    kind = learner_kinds.get(entry.learner, method.learner)
    return method.with_learner(kind) if kind in method.learner_kinds else method


register_method(RERL)
register_method(HER)
register_method(SR)
register_method(HGG)
register_method(GOALGAN)
register_preset("rerl_ppo", "rerl", "ppo",
                "RERL + PPO: region memories, Eq. 5 selection, Eq. 9–11 goals, PPO on unrolls")
register_preset("goalgan_ddpg", "goalgan", "ddpg",
                "DDPG + HER + GoalGAN: GoalGAN's goals, HER 'future' relabelling, one plain "
                "buffer, sparse reward")

__all__ = ["LEARNERS", "METHODS", "PRESETS", "PROPOSERS", "EpisodeLabels", "GoalState",
           "Method", "Preset", "Proposal", "ProposerContext", "Tasks", "get", "names", "preset",
           "proposer", "proposer_names", "register_method", "register_preset"]
