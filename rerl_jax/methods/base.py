"""What a method is: a goal proposer plus a learner, glued by the generic trainer.

A `Method` here is the proposer side: how goals are chosen, the reward, what is stored, and
which kinds of learner it runs with (`learners`). A *preset* (`rerl_jax.methods.PRESETS`) names
one proposer × learner pair (`rerl` = rerl + ddpg, `rerl_ppo` = rerl + ppo, ...); `--proposer`
and `--learner` override either side, and `Method.with_learner` gives the method as that kind of
learner runs it.

A proposer decides, once per iteration (episode), for each of the B env slots: its region,
its goal g and anti-goal ḡ, and (optionally) a replacement task target g*. It may also relabel
the memories (RERL does when a region's goal changes, paper §3.3).

The learner is "ddpg" (off-policy, minibatches from the memories) or "ppo" (on-policy, unrolls
of the current episode). A PPO method may relabel its finished episode on-policy
(`finish_episode`: Sibling Rivalry's anti-goals and rewards depend on the sibling's final
state); its PPO update then runs once, after the whole episode.

A proposer may own state carried in the runner (`Method.init_state`; default RERL's
`GoalState`) and observe each finished episode (`Method.observe`), e.g. a goal generator trained
on which goals were reached; `Method.configure` gives it the run's config (RERL's reward switch,
HGG's measured task diameter). All of it runs inside the compiled iteration.
"""

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from rerl_jax.config import HParams, TrainConfig


@struct.dataclass
class GoalState:
    """Per-region goal state carried across iterations (the ĝ_j of Eq. 10)."""

    region_goals: jax.Array  # (N, G) latest goal of each region
    region_goal_valid: jax.Array  # (N,) bool, the region has proposed a goal

    @classmethod
    def create(cls, num_regions: int, goal_size: int) -> "GoalState":
        return cls(region_goals=jnp.zeros((num_regions, goal_size)),
                   region_goal_valid=jnp.zeros(num_regions, bool))


class Tasks(NamedTuple):
    """The tasks the envs' resets drew for this iteration."""

    targets: jax.Array  # (B, G) g*
    starts: jax.Array  # (B, G) φ(s_0) = ḡ*


class Proposal(NamedTuple):
    """One iteration's conditioning of every env slot."""

    region_ids: jax.Array  # (B,) int32 memory each episode is written to
    goals: jax.Array  # (B, G) g
    anti_goals: jax.Array  # (B, G) ḡ
    targets: jax.Array  # (B, G) g* the episode is scored against (may differ from reset's)
    temperature: jax.Array  # () ι of Eq. 5 this iteration
    region_probs: jax.Array  # (N,) Eq. 5 probabilities used for the draw


@dataclasses.dataclass(frozen=True)
class ProposerContext:
    """Static facts a proposer needs."""

    cfg: TrainConfig
    num_regions: int  # N actually allocated (1 for methods without regions)
    threshold: float  # δ
    key_resolution: float  # Eq. 12 grid cell
    reward: Callable | None = None  # the run's r(achieved, g, ḡ, δ) (method.reward after
    # `Method.configure`); None = the method's module default


# propose(ctx, memory, goal_state, tasks, key, hp, progress, first, value_fn) -> (proposal,
# goal_state, memory), goal_state being the method's own state (`Method.init_state`);
# `progress` in [0, 1] is the fraction of training done; `first` is a traced bool, true in
# the very first iteration (Algorithm 2, line 2: seed every region);
# `value_fn(obs (..., O), goals (..., G), anti_goals (..., G)) -> (...)` is the learner's value
# estimate (to bootstrap relabelled returns at the horizon).
Proposer = Callable[..., tuple[Proposal, GoalState, object]]
Reward = Callable[[jax.Array, jax.Array, jax.Array, float], jax.Array]
LEARNERS = ("ddpg", "ppo")


class EpisodeLabels(NamedTuple):
    """A PPO method's on-policy labels of its finished episode (`Method.finish_episode`)."""

    anti_goals: jax.Array  # (B, G) ḡ the value network is conditioned on (and memory stores)
    rewards: jax.Array  # (B, T) r_t
    discounts: jax.Array  # (B, T) 1 − terminal_t
    mask: jax.Array  # (B, T) 1.0 where the step enters the PPO batch
    gamma: jax.Array  # () γ of the GAE
    metrics: dict  # extra per-iteration scalars


# finish_episode(ctx, trajectory (leading axis B), hp) -> EpisodeLabels
EpisodeFinisher = Callable[..., EpisodeLabels]


@dataclasses.dataclass(frozen=True)
class Method:
    """A registered method."""

    name: str  # the proposer's name (`--proposer`)
    learner: str  # the kind of learner it runs with, one of LEARNERS: "ddpg" | "ppo"
    propose: Proposer
    reward: Reward  # r(achieved_{t+1}, g, ḡ, δ) used for the learner and the memory values
    reward_range: tuple[float | None, float | None]  # [r_min, r_max] for the critic's clip
    uses_regions: bool  # False: one plain trajectory buffer of N·C trajectories
    episodic: bool  # False: the critic's episodic term is forced off (λ = 0)
    description: str
    eval_anti_goal: str = "start"  # ḡ in evaluation: 'start' = φ(s_0), 'zero' (no anti-goal)
    # PPO methods only:
    finish_episode: EpisodeFinisher | None = None  # None: method.reward per step, no terminals
    sibling_pairs: bool = False  # env slots 2k, 2k + 1 reset with one key (same task)
    policy_anti_goal: bool = True  # False: the policy is conditioned on g only (ḡ zeroed)
    stores_episodes: bool = True  # False: nothing reads the memory, so nothing is written
    # The proposer's own state in the runner carry (any pytree of arrays): `init_state(ctx,
    # goal_size, key)` builds it (None: RERL's `GoalState`, the ĝ_j of Eq. 10); `observe(ctx,
    # state, episode, proposal, hp) -> state` runs after each episode (the finished
    # `rollout.Episode`: e.g. a goal generator trained on which goals were reached); None leaves
    # the state as `propose` returned it. `state_metrics(state) -> {name: ()}` adds the state's
    # diagnostics to the iteration's metrics.
    init_state: Callable[[ProposerContext, int, jax.Array], object] | None = None
    observe: Callable[..., object] | None = None
    state_metrics: Callable[[object], dict] | None = None
    # The method as a run's config reads it (RERL's reward switch, HGG's measured diameter).
    configure: Callable[["Method", TrainConfig], "Method"] | None = None
    # The TrainConfig section of its own ("rerl", "hgg", "goalgan"); another method's section
    # left at a non-default value is a ConfigError (the method would ignore it).
    config_section: str | None = None
    # Every kind of learner the proposer runs with (empty: only `learner`), and the fields that
    # change with the kind (`for_learner(method, kind) -> method`; None: only `learner` does).
    learners: tuple[str, ...] = ()
    for_learner: Callable[["Method", str], "Method"] | None = None
    # False: `propose` needs all B envs at once (GoalGAN's goal set), so proposal_groups = 1.
    proposes_in_groups: bool = True

    @property
    def learner_kinds(self) -> tuple[str, ...]:
        return self.learners or (self.learner,)

    def with_learner(self, kind: str) -> "Method":
        """This proposer as a learner of `kind` runs it; ValueError if it cannot."""
        if kind not in self.learner_kinds:
            raise ValueError(f"proposer {self.name} runs with learners of kind "
                             f"{' or '.join(self.learner_kinds)}, not {kind}")
        method = dataclasses.replace(self, learner=kind)
        return method.for_learner(method, kind) if self.for_learner is not None else method

    def adjust(self, hp: HParams) -> HParams:
        """Hyperparameters as this method uses them."""
        return hp if self.episodic else hp.replace(episodic_weight=0.0)
