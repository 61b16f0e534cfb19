"""Configuration: traced hyperparameters (`HParams`) apart from the static config.

`HParams` is a pytree of scalars: every field can be traced, so a sweep vmaps over it.
Static fields (sizes, counts, env, method) live in the frozen dataclasses further down.
"""

import dataclasses
import math
from typing import Literal, get_args

from flax import struct

from rerl_jax.networks import activation_fn


@struct.dataclass
class DDPGHParams:
    """The off-policy learners' (ddpg, and td3 beside its own `TD3HParams`)."""

    actor_lr: float = 1e-3
    """Actor learning rate (Adam)."""
    critic_lr: float = 1e-3
    """Critic learning rate (Adam)."""
    tau: float = 0.005
    """Polyak step size: target ← (1 − τ)·target + τ·online (paper D.3: 0.995 = 1 − τ)."""
    action_noise: float = 0.2
    """Std of the additive Gaussian exploration noise on actions in [-1, 1] (paper D.3)."""
    random_action_prob: float = 0.3
    """Probability of a uniformly random action during collection (HER's ε-random)."""
    action_l2: float = 1.0
    """Weight of the actor's action-magnitude penalty (HER baselines use 1.0)."""
    her_prob: float = 0.8
    """Probability of HER "future" relabelling of a sampled transition (paper D.3)."""


@struct.dataclass
class TD3HParams:
    """TD3's own (Fujimoto et al., 2018); the rest is `DDPGHParams`."""

    policy_noise: float = 0.2
    """Target-policy smoothing: std of the Gaussian noise on the target action (0.2)."""
    noise_clip: float = 0.5
    """The smoothing noise is clipped to ±noise_clip (0.5)."""


@struct.dataclass
class PPOHParams:
    """PPO's (rerl_ppo, sr, goalgan): the coefficients brax's ppo.train takes."""

    lr: float = 1e-3
    """Learning rate (Adam, one optimiser over policy and value; brax: learning_rate;
    Sibling Rivalry's configs: 1e-3)."""
    clip_epsilon: float = 0.2
    """ε of PPO's clipped surrogate (brax: clipping_epsilon, default 0.3; PPO paper and SR: 0.2)."""
    gae_lambda: float = 0.95
    """λ of GAE (brax: gae_lambda)."""
    entropy_cost: float = 1e-2
    """Weight of the entropy bonus (brax: entropy_cost; brax's tuned ant PPO: 1e-2)."""
    vf_coefficient: float = 0.5
    """Weight of the value loss ½·mean((V − V_target)²) (brax: vf_loss_coefficient)."""
    reward_scaling: float = 1.0
    """Rewards are multiplied by this before GAE; values are on the scaled return scale
    (brax: reward_scaling)."""
    max_grad_norm: float = 0.5
    """Global-norm gradient clip; inf = off (brax: max_grad_norm, None = off)."""
    desired_kl: float = 0.01
    """d > 0 of `ppo.lr_schedule adaptive_kl` (rsl_rl's desired_kl; legged_gym's quadrupeds:
    0.01): the KL per update that the learning rate is adapted to. Unused while the schedule
    is `fixed`."""
    action_cost: float = 0.0
    """c ≥ 0 of a control cost: every step's reward pays −c·‖a_t‖² (a_t ∈ [−1, 1]^A, the
    env's action; brax's ant: ctrl_cost_weight 0.5), and a step that ends in a terminal has
    c·A per step taken off V_fail, ‖a‖²'s most, so a fall never saves the cost. A learner-side
    regulariser for the ants' falls, not the paper's: 0 = off. Only the methods whose PPO
    rewards are the step reward (rerl_ppo, goalgan), not sr's episode labels (docs/ALGORITHM.md
    §14)."""
    hop_cost: float = 0.0
    """c_z ≥ 0: every step's reward pays −c_z·v_z², v_z the torso's vertical speed in the state
    the step reaches (`env.body_motion`; legged_gym's lin_vel_z penalty, weight 2 per second).
    A learner-side regulariser for the ants' falls, which start as hops (docs/ALGORITHM.md §14):
    0 = off; nothing on the point envs. As `action_cost`, only the step-reward PPO methods."""
    tilt_cost: float = 0.0
    """c_ω ≥ 0: every step's reward pays −c_ω·(ω_x² + ω_y²), the torso's roll and pitch rate
    in its own frame in the state the step reaches (legged_gym's ang_vel_xy penalty, weight
    0.05 per second); 0 = off. As `hop_cost`."""


@struct.dataclass
class RERLHParams:
    """RERL's proposer (rerl, rerl_ppo): Eq. 5 and Eq. 9–11."""

    alpha: float = 1.0
    """α of Eq. 9–10: weight of the task distance d(x_z, x*)."""
    beta: float = 1.0
    """β of Eq. 10: the diversity term is divided by β; inf switches diversity off."""
    lipschitz: float = 5.0
    """L of Eq. 9–11 (paper D.3: 5): the value term is V / L."""
    temperature_start: float = 1.0
    """ι at the start of training (paper §3.1: 1.0)."""
    temperature_end: float = 0.01
    """ι at the end of the annealing (paper §3.1: 0.01)."""
    active_regions: int = 0
    """N in use (≤ the allocated `num_regions`); 0 = all. A sweep over N allocates the largest
    N of its grid and masks the rest (selection, seeding and the 1/N of Eq. 10)."""
    active_top_z: int = 0
    """Z in use (≤ the allocated `top_z`); 0 = all. A sweep over Z masks ranks beyond it."""
    target_share: float = 0.0
    """Probability that an env acts on its own task (g = g*, ḡ = φ(s_0)) for the episode
    instead of the proposed goal (drawn per env and proposal; its episode still goes to its
    drawn region). 0 = the paper (every env on a generated goal); docs/ALGORITHM.md §17."""


@struct.dataclass
class HGGHParams:
    """HGG's matching cost (Ren et al. 2019)."""

    c: float = 3.0
    """Weight of the start-state distance ‖φ(s_0^i) − φ(s_0^j)‖ (authors' hgg_c: 3)."""
    lipschitz: float = 5.0
    """L: V enters the cost as V·(1−γ)·D/L (authors' hgg_L: 5)."""


@struct.dataclass
class GoalGANHParams:
    """GoalGAN's GOID labels (Florensa et al. 2018)."""

    r_min: float = 0.1
    """A goal is of intermediate difficulty if its success rate over the round is in
    [r_min, r_max] (0.1)."""
    r_max: float = 0.9
    """(0.9)."""


@struct.dataclass
class SRHParams:
    """Sibling Rivalry's (Trott et al. 2019)."""

    epsilon: float = 5.0
    """ε of the inclusion rule: the sibling closer to g is trained on only if the two final
    states are within ε, or it succeeded (authors: 5.0 point maze, 10.0 ant maze)."""


@struct.dataclass
class HParams:
    """Hyperparameters that may be traced (and so vmapped over in a sweep): the ones every
    component reads at the top, each component's own in its section (`hp.ddpg.actor_lr`,
    `hp.rerl.alpha`). One pytree; sweep axes name fields by dotted path (`rerl.beta`)."""

    gamma: float = 0.98
    """Discount factor γ."""
    episodic_weight: float = 0.1
    """λ: weight of the critic's (or PPO's value network's) pull toward the episodic memory
    value; 0 switches it off. Methods without the episodic term force 0."""
    ddpg: DDPGHParams = dataclasses.field(default_factory=DDPGHParams)
    td3: TD3HParams = dataclasses.field(default_factory=TD3HParams)
    ppo: PPOHParams = dataclasses.field(default_factory=PPOHParams)
    rerl: RERLHParams = dataclasses.field(default_factory=RERLHParams)
    hgg: HGGHParams = dataclasses.field(default_factory=HGGHParams)
    goalgan: GoalGANHParams = dataclasses.field(default_factory=GoalGANHParams)
    sr: SRHParams = dataclasses.field(default_factory=SRHParams)

    def get(self, path: str):
        """The field at a dotted path, e.g. "rerl.beta" (an old flat name is read as its new
        path)."""
        value = self
        for part in resolve_hparam(path).split("."):
            value = getattr(value, part)
        return value

    def set(self, **values) -> "HParams":
        """A copy with fields replaced by dotted path (`hp.set(**{"rerl.beta": 2.0})`) or by an
        old flat name (`hp.set(beta=2.0)`)."""
        out = self
        for path, value in values.items():
            out = _set_path(out, resolve_hparam(path).split("."), value)
        return out


def _set_path(node, parts: list[str], value):
    if len(parts) == 1:
        return node.replace(**{parts[0]: value})
    return node.replace(**{parts[0]: _set_path(getattr(node, parts[0]), parts[1:], value)})


HPARAM_ALIASES: dict[str, str] = {
    **{name: f"ddpg.{name}" for name in ("actor_lr", "critic_lr", "tau", "action_noise",
                                         "random_action_prob", "action_l2", "her_prob")},
    **{name: f"rerl.{name}" for name in ("alpha", "beta", "lipschitz", "temperature_start",
                                         "temperature_end", "active_regions", "active_top_z")},
    **{f"ppo_{name}": f"ppo.{name}" for name in ("lr", "clip_epsilon", "gae_lambda",
                                                  "entropy_cost", "vf_coefficient",
                                                  "reward_scaling", "max_grad_norm")},
    "td3_policy_noise": "td3.policy_noise", "td3_noise_clip": "td3.noise_clip",
    "hgg_c": "hgg.c", "hgg_lipschitz": "hgg.lipschitz",
    "goalgan_r_min": "goalgan.r_min", "goalgan_r_max": "goalgan.r_max",
    "sr_epsilon": "sr.epsilon",
}
"""The flat names `HParams` had before it was split by component -> their dotted paths. Old run
directories' config.json, per-env configs, `--hp.OLD-NAME` flags and sweep axes by old name
still work through it."""


def hparam_paths(node=None, prefix: str = "") -> list[str]:
    """Every leaf of `HParams` by dotted path, in field order."""
    node = HParams() if node is None else node
    out = []
    for f in dataclasses.fields(node):
        value = getattr(node, f.name)
        if dataclasses.is_dataclass(value):
            out += hparam_paths(value, f"{prefix}{f.name}.")
        else:
            out.append(prefix + f.name)
    return out


def resolve_hparam(name: str) -> str:
    """The dotted path of an HParams field given by path or by old flat name; ConfigError
    (one line, naming the known paths) otherwise."""
    path = HPARAM_ALIASES.get(name, name)
    if path not in hparam_paths():
        raise ConfigError(f"unknown hyperparameter {name!r}; known: {', '.join(hparam_paths())}")
    return path


class ConfigError(ValueError):
    """A configuration value is out of range; the message is one line for the user."""


GoalStatsSource = Literal["achieved", "trained"]
LRSchedule = Literal["fixed", "adaptive_kl"]


@dataclasses.dataclass(frozen=True)
class NormaliserConfig:
    """The input normaliser every learner shares (`rerl_jax.normalise`): a section of DDPG's,
    TD3's and PPO's static config."""

    normalise: bool = True
    """Standardise observations and goals with running statistics (`normalise.fold`)."""
    input_clip: float = 200.0
    """Raw observations and goals are clipped to ±input_clip first (HER baselines' clip_obs)."""
    norm_clip: float = 5.0
    """Standardised inputs are clipped to ±norm_clip (HER baselines' clip_range)."""
    norm_eps: float = 1e-2
    """Floor on the normaliser's std, so near-constant features are not blown up (HER: 0.01)."""

    def __post_init__(self):
        for name in ("input_clip", "norm_clip", "norm_eps"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)}")


@dataclasses.dataclass(frozen=True)
class DDPGConfig(NormaliserConfig):
    """Static configuration of the DDPG learner (changes shapes or code paths, never traced)."""

    actor_hidden: tuple[int, ...] = (256, 256, 256)
    """Hidden layer widths of the actor (HER baselines: 3 x 256)."""
    critic_hidden: tuple[int, ...] = (256, 256, 256)
    """Hidden layer widths of the critic (HER baselines: 3 x 256)."""
    activation: str = "relu"
    """Hidden-layer activation (a name in `rerl_jax.networks.ACTIVATIONS`)."""
    reward_min: float | None = None
    """Lower reward bound r_min: critic targets are clipped below at r_min / (1 − γ).
    None = no lower clip (the default: Eq. 2's reward is ≥ −d(g, ḡ), a maze-dependent bound).
    HER's sparse reward in {−1, 0} takes reward_min=-1, reward_max=0: HER's [−1/(1−γ), 0]."""
    reward_max: float | None = 1.0
    """Upper reward bound r_max: critic targets are clipped above at r_max / (1 − γ).
    Default 1: the success reward of Eq. 2. None = no upper clip."""
    relative_goals: bool = False
    """The networks see g − φ(s) and ḡ − φ(s) instead of g and ḡ (φ(s) = obs[:G] in every env
    here), so a skill learnt toward one displacement carries over to every start; needs
    goal_stats_from='trained' (the goal normaliser then sees the relative goals)."""
    goal_stats_from: GoalStatsSource = "achieved"
    """What the goal normaliser's statistics are taken from: `achieved` = the rollouts' φ(s_t);
    `trained` = the goals and anti-goals of every minibatch the learner is trained on (desired
    and HER-relabelled, as HER baselines' `store_episode` folds its HER-sampled goals), so eval
    goals far from the visited states are not clipped at ±norm_clip σ (ant_maze's env file
    takes it; docs/ALGORITHM.md §12a)."""

    def __post_init__(self):
        super().__post_init__()
        for name in ("actor_hidden", "critic_hidden"):
            sizes = getattr(self, name)
            if not sizes or any(h < 1 for h in sizes):
                raise ConfigError(f"{name} must be a non-empty tuple of sizes >= 1, got {sizes}")
        activation_fn(self.activation)  # fails early on an unknown name
        # Returns of rewards in [r_min, r_max] lie in [r_min, r_max] / (1 − γ) only if the
        # interval holds 0 (a terminal cuts the sum short).
        if self.reward_min is not None and self.reward_min > 0:
            raise ConfigError(f"reward_min must be <= 0 or None, got {self.reward_min}")
        if self.reward_max is not None and self.reward_max < 0:
            raise ConfigError(f"reward_max must be >= 0 or None, got {self.reward_max}")
        if self.goal_stats_from not in ("achieved", "trained"):
            raise ConfigError(f"goal_stats_from must be achieved or trained, got "
                              f"{self.goal_stats_from!r}")
        if self.relative_goals and self.goal_stats_from != "trained":
            raise ConfigError("relative_goals needs goal_stats_from='trained' (achieved goals "
                              "are absolute positions)")


@dataclasses.dataclass(frozen=True)
class TD3Config(DDPGConfig):
    """Static configuration of the TD3 learner (Fujimoto et al., 2018): DDPG's fields plus the
    actor's delay. TD3's other two changes (twin critics with clipped double-Q, target-policy
    smoothing with `hp.td3.policy_noise` / `hp.td3.noise_clip`) have no static switch."""

    goal_stats_from: GoalStatsSource = "trained"
    policy_delay: int = 2
    """The actor and the target networks step once every `policy_delay` critic steps (TD3: 2)."""

    def __post_init__(self):
        super().__post_init__()
        if self.policy_delay < 1:
            raise ConfigError(f"td3.policy_delay must be an integer >= 1, got "
                              f"{self.policy_delay}")


@dataclasses.dataclass(frozen=True)
class PPOConfig(NormaliserConfig):
    """Static configuration of the PPO learner (sizes and code paths, never traced).

    Batch semantics as brax's `ppo.train`: per update, every env contributes
    `unrolls_per_update` consecutive unrolls of `unroll_length` steps; brax's `batch_size` is the
    number of unrolls in one minibatch, B·unrolls_per_update / num_minibatches
    (`brax_batch_size`). An update = `num_updates_per_batch` epochs, each a random permutation of
    the unrolls split into `num_minibatches` minibatches (docs/ALGORITHM.md §14).
    """

    policy_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of the Gaussian policy."""
    value_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of the value network."""
    activation: str = "swish"
    """Hidden-layer activation (brax PPO networks: swish)."""
    min_std: float = 1e-3
    """Policy std = softplus(raw) + min_std, before the tanh squashing (brax: 0.001)."""
    init_std: float = 0.0
    """The policy's std at initialisation, before the tanh: the bias of the raw-scale half of
    its output layer is set to softplus⁻¹(init_std − min_std) (the weights add a small part).
    0 = brax's init (bias 0: std ≈ softplus(0) + min_std ≈ 0.69). Why (session 22): on the ants
    an std near brax's flips nearly every env within its episode (CPU, `rerl_ppo` on
    `free_ant`: every episode terminated, 84–90% of env steps masked), where noise of
    σ = 0.2 flips 9% (experiments/bench/ant_exploration.py). Must be 0 or > min_std."""
    init_loc_scale: float = 1.0
    """Factor on the initial kernel of the loc half of the policy's output layer: 1 = brax's
    init, where the initial mean action tanh(loc(s)) already varies with the state (loc's
    std ≈ 0.75 over normalised inputs) and acts as a random feedback controller; 0.01 =
    CleanRL's PPO, a mean action ≈ 0 everywhere at the start. With init_std 0.2 alone the
    free ant still flipped in every episode (session 22). Must be in [0, 1]."""
    unroll_length: int = 10
    """Steps per unroll (brax: unroll_length); must divide the episode length T."""
    unrolls_per_update: int = 0
    """Unrolls per env between two updates; 0 = the whole episode (T / unroll_length). The
    update period unroll_length·unrolls_per_update must divide T. `sr` always updates once per
    episode (its reward needs the sibling's final state) and ignores this."""
    num_minibatches: int = 4
    """Minibatches per epoch (brax: num_minibatches); must divide B·unrolls_per_update."""
    num_updates_per_batch: int = 4
    """Epochs over each update's batch (brax: num_updates_per_batch)."""
    normalize_advantage: bool = True
    """Standardise advantages per minibatch (brax: normalize_advantage)."""
    episodic_values: bool = False
    """Pull the value towards the Eq. 12 memory value V_mem(x_t) of each collected step, weight
    hp.episodic_weight, as DDPG's critic does; needs one update per episode (after the insert)."""
    normaliser_update: str = "before"
    """When each update's data is folded into the input normaliser: 'before' the update (brax's
    order) or 'after' it, so that the update starts from the exact policy that collected the
    data (probability ratio 1 at its first minibatch). Why: early on a fold moves the
    statistics far; on the free ant (CPU, B = 64, session 23) the fold alone, with no gradient
    step, put the first update's approx KL at 3.6 and 96% of its samples outside PPO's clip
    (0.52 / 77% at the second, ≤ 0.002 / 1.5% from the fifth:
    experiments/bench/ppo_normaliser_kl.py)."""
    restart_on_terminal: bool = True
    """On an env that terminates (the ants), an env whose step ends in a terminal is put back
    at its episode's start state and goes on under the same (g, ḡ), as brax's auto-reset
    wrapper restores its first state: the update batches hold every env's live steps, where
    without it the steps after a flip (84–90% of the free ant's under brax's init, CPU,
    session 22) are masked out. The memory still stores each env's first life only
    (docs/ALGORITHM.md §14). Applies where PPO updates in periods; `sr` and `episodic_values`
    update once per episode on whole episodes and never restart. False = session 22's rule."""
    lr_schedule: LRSchedule = "fixed"
    """`fixed`: every step at hp.ppo.lr (brax). `adaptive_kl`: rsl_rl's adaptive schedule
    (legged_gym's quadrupeds): before each minibatch's step, a KL from the update's starting
    policy above 2·hp.ppo.desired_kl divides the rate by 1.5, one below half of it multiplies
    the rate by 1.5, within [1e-5, 1e-2] (widened to hp.ppo.lr where that lies outside); the
    rate is carried from update to update. The KL is the steps' own, never the normaliser
    fold's (docs/ALGORITHM.md §14). A learner-side stabiliser, not the paper's."""
    policy_anti_goal: bool = True
    """The policy sees ḡ (RERL). The trainer sets False for methods whose policy is conditioned
    on g only (Sibling Rivalry); the value network always sees ḡ."""
    goal_stats_from: GoalStatsSource = "achieved"
    """What the goal normaliser's statistics are taken from, as DDPG's `goal_stats_from`:
    `achieved` = the collected steps' φ(s_t); `trained` = each update's goals (B, G), and its
    anti-goals where the method has them, so the task goals g* of `sr` or `her`-like proposers
    on the ant maze are not clipped at ±norm_clip σ (docs/ALGORITHM.md §14)."""

    def __post_init__(self):
        super().__post_init__()
        if self.goal_stats_from not in ("achieved", "trained"):
            raise ConfigError(f"ppo.goal_stats_from must be achieved or trained, got "
                              f"{self.goal_stats_from!r}")
        for name in ("policy_hidden", "value_hidden"):
            sizes = getattr(self, name)
            if not sizes or any(h < 1 for h in sizes):
                raise ConfigError(f"{name} must be a non-empty tuple of sizes >= 1, got {sizes}")
        activation_fn(self.activation)
        for name in ("unroll_length", "num_minibatches", "num_updates_per_batch"):
            if getattr(self, name) < 1:
                raise ConfigError(f"ppo.{name} must be an integer >= 1, got {getattr(self, name)}")
        if self.lr_schedule not in get_args(LRSchedule):
            raise ConfigError(f"ppo.lr_schedule must be fixed or adaptive_kl, got "
                              f"{self.lr_schedule!r}")
        if self.normaliser_update not in ("before", "after"):
            raise ConfigError(f"ppo.normaliser_update must be 'before' or 'after', got "
                              f"{self.normaliser_update!r}")
        if self.unrolls_per_update < 0:
            raise ConfigError("ppo.unrolls_per_update must be >= 0 (0 = whole episode), got "
                              f"{self.unrolls_per_update}")
        if not self.min_std > 0:
            raise ConfigError(f"ppo.min_std must be > 0, got {self.min_std}")
        if not 0 <= self.init_loc_scale <= 1:
            raise ConfigError(f"ppo.init_loc_scale must be in [0, 1], got {self.init_loc_scale}")
        if not (self.init_std == 0 or self.init_std > self.min_std):
            raise ConfigError(f"ppo.init_std must be 0 (brax's init) or > ppo.min_std "
                              f"({self.min_std:g}), got {self.init_std}")

    def update_period(self, horizon: int) -> int:
        """Env steps per env between two updates (T when unrolls_per_update is 0)."""
        return horizon if self.unrolls_per_update == 0 else (
            self.unroll_length * self.unrolls_per_update)

    def brax_batch_size(self, num_envs: int, horizon: int) -> int:
        """brax's `batch_size`: unrolls per minibatch."""
        return num_envs * (self.update_period(horizon) // self.unroll_length) // (
            self.num_minibatches)


RewardTiming = Literal["final", "dense"]


@dataclasses.dataclass(frozen=True)
class SRConfig:
    """Static configuration of the Sibling Rivalry baseline (`sr`)."""

    reward_timing: RewardTiming = "final"
    """final (the authors' shaped_type='terminal'): min(0, −d(s, g) + d(s, ḡ)) at the episode's
    last step only, with γ = 1 as they force; dense: at every step, with hp.gamma."""
    episode_gae: bool = True
    """GAE over each whole episode, as the authors' code does (one unroll of T steps per env;
    B must then be a multiple of ppo.num_minibatches); False cuts the episode into
    ppo.unroll_length unrolls, each bootstrapped by V, like `rerl_ppo`."""


GoalDistance = Literal["euclidean", "geodesic"]
PoolFill = Literal["mask", "repeat"]


@dataclasses.dataclass(frozen=True)
class HGGConfig:
    """Static configuration of the HGG baseline (`hgg`, docs/ALGORITHM.md §18)."""

    pool_size: int = 0
    """P: achieved trajectories the tasks are matched against, the buffer's most recent P;
    0 = min(2·B, N·C). Must be in [B, N·C] (each env needs its own trajectory)."""
    max_distance: float = 0.0
    """D of the value's scale (1−γ)·D/L; 0 = estimated at build as the largest ‖g* − φ(s_0)‖
    over 1000 resets, as the authors do."""
    rel_eps: float = 1e-3
    """The assignment's last ε as a fraction of the cost range: its total is within
    B·rel_eps·range of the optimum (`assignment.auction_assignment`). 1e-3 (default): 29.8 ms
    for B = 1024 against P = 2048 on an H100, 0.03% above the optimum, and the same learning
    as exact on `point_maze` (docs/PERFORMANCE.md §3b, RESULTS "Session 26"); 1e-6: exact on
    every test problem (the authors' min-cost flow is exact), 190–277 ms there."""
    rounds_per_check: int = 0
    """Auction rounds per iteration of its `while_loop`s (`assignment.auction_assignment`):
    the same assignment for every value; > 1 reads the stop condition back to the host less
    often on a GPU, at the price of masked rounds once it holds. 0 (default) = 8 on a GPU, 1
    elsewhere: on an H100 8 was the fastest of 1 / 8 / 32 at rel_eps 1e-3 (23.8 against
    29.5 ms), on the CPU 1.3× slower than 1 (docs/PERFORMANCE.md §3b)."""
    chunk_size: int = 64
    """Tasks whose costs against the whole pool are computed at once (memory ∝ chunk·P·T)."""
    goal_distance: GoalDistance = "euclidean"
    """‖g* − φ(s_t)‖ of the cost and D: euclidean (the authors' HGG) or geodesic = the path
    length round the maze's walls from the env's map (`envs/geodesic.py`; the graph-based
    G-HGG of Bing et al. 2020 uses obstacle-aware distances); the straight line without walls."""
    pool_fill: PoolFill = "repeat"
    """Pool slots without a trajectory that moved (the first iterations, when the buffer holds
    fewer than P): repeat (default) = filled with the pool's real trajectories in turn, as the
    authors pad a short pool by repetition (two tasks may then share one); mask = priced above
    every real pair, so a task gets one only where fewer than B real ones exist and then
    conditions on g* (before session 27). On free_ant (B = 256) the second iteration's auction,
    B real trajectories of P = 2·B, took 533 rounds filled against 2,275 masked; point_maze
    learned the same (docs/ALGORITHM.md §18)."""

    def __post_init__(self):
        if self.goal_distance not in ("euclidean", "geodesic"):
            raise ConfigError(f"hgg.goal_distance must be euclidean or geodesic, got "
                              f"{self.goal_distance!r}")
        if self.pool_fill not in get_args(PoolFill):
            raise ConfigError(f"hgg.pool_fill must be mask or repeat, got {self.pool_fill!r}")
        if self.pool_size < 0:
            raise ConfigError(f"hgg.pool_size must be >= 0 (0 = min(2·B, N·C)), got "
                              f"{self.pool_size}")
        if self.max_distance < 0:
            raise ConfigError(f"hgg.max_distance must be >= 0 (0 = estimated), got "
                              f"{self.max_distance}")
        if not 0 < self.rel_eps < 1:
            raise ConfigError(f"hgg.rel_eps must be in (0, 1), got {self.rel_eps}")
        if self.chunk_size < 1:
            raise ConfigError(f"hgg.chunk_size must be >= 1, got {self.chunk_size}")
        if self.rounds_per_check < 0:
            raise ConfigError(f"hgg.rounds_per_check must be >= 1, or 0 for 8 on a GPU and 1 "
                              f"elsewhere; got {self.rounds_per_check}")


GoalSampler = Literal["generator", "rejection"]


@dataclasses.dataclass(frozen=True)
class GoalGANConfig:
    """Static configuration of the GoalGAN baseline (`goalgan`, `goalgan_ddpg`; Florensa et al.
    2018; docs/ALGORITHM.md §19). Defaults are the authors' (rllab-curriculum, ant maze)."""

    attempts_per_goal: int = 4
    """Envs per goal in an iteration: a round's goal set has M = max(1, B // this) goals, env b
    taking goal b mod M (the authors: 300 goals over ≈ 500 episodes per GAN round)."""
    iterations_per_round: int = 1
    """Iterations (episodes of every env) on one goal set before its goals are labelled and the
    GAN trained (the authors' inner_iters: 5 policy iterations of ≈ 100 episodes each)."""
    old_goal_fraction: float = 1 / 3
    """Share of a round's goals replayed from the buffer of past GOID goals (authors: 100 old of
    300); the rest are new from the generator."""
    noise_size: int = 4
    """Size of the generator's Gaussian input z (authors: 4)."""
    generator_hidden: tuple[int, ...] = (256, 256)
    discriminator_hidden: tuple[int, ...] = (128, 128)
    activation: str = "relu"
    """Hidden activation of both networks (authors' maze launchers: relu)."""
    learning_rate: float = 1e-3
    """Adam step size of both networks (authors: 1e-3)."""
    gan_batch_size: int = 128
    """Labelled goals per discriminator step, and as many generated ones (authors: 128)."""
    outer_iters: int = 5
    """GAN training after each round: outer_iters × (discriminator_iters D steps, then
    generator_iters G steps) (authors: 5 × (200, 10))."""
    discriminator_iters: int = 200
    generator_iters: int = 10
    pretrain_outer_iters: int = 30
    """Outer iterations of the pre-training on the first episode's achieved states, all labelled
    good (the authors' smart_init: 30)."""
    generator_target: float = 1.0
    """The value the generator pushes D(G(z)) toward: 1.0 = the authors' code; 0.0 = the
    paper's LSGAN constant c."""
    goal_noise: float = 0.5
    """Std of the Gaussian noise added to each generated goal, in goal units, before clipping to
    the goal box (authors' goal_noise_level: 0.5)."""
    replay_size: int = 10_000
    """R: capacity of the ring buffer of past GOID goals (the authors' list is unbounded)."""
    replay_min_distance: float = 0.3
    """A GOID goal enters the buffer only if farther than this from every goal in it (authors'
    coll_eps: 0.3)."""
    sampler: GoalSampler = "generator"
    """generator: new goals are the generator's samples; rejection: candidates whose D(g) > 0
    (the discriminator puts them in GOID) are kept — the paper's Appendix E.3 — drawn from
    rejection_candidates × the new goals; a shortfall is filled with rejected candidates and
    reported (metric goalgan/rejection_shortfall)."""
    rejection_candidates: int = 8

    def __post_init__(self):
        for name in ("attempts_per_goal", "iterations_per_round", "noise_size",
                     "gan_batch_size", "outer_iters", "discriminator_iters", "generator_iters",
                     "replay_size", "rejection_candidates"):
            if getattr(self, name) < 1:
                raise ConfigError(f"goalgan.{name} must be an integer >= 1, got "
                                  f"{getattr(self, name)}")
        if self.pretrain_outer_iters < 0:
            raise ConfigError(f"goalgan.pretrain_outer_iters must be >= 0, got "
                              f"{self.pretrain_outer_iters}")
        if not 0 <= self.old_goal_fraction < 1:
            raise ConfigError(f"goalgan.old_goal_fraction must be in [0, 1), got "
                              f"{self.old_goal_fraction}")
        for name in ("learning_rate", "goal_noise", "replay_min_distance"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"goalgan.{name} must be >= 0, got {getattr(self, name)}")
        if self.sampler not in ("generator", "rejection"):
            raise ConfigError(f"goalgan.sampler must be generator or rejection, got "
                              f"{self.sampler!r}")
        if any(size < 1 for size in self.generator_hidden + self.discriminator_hidden):
            raise ConfigError("goalgan.generator_hidden and discriminator_hidden must be sizes "
                              ">= 1")
        try:
            activation_fn(self.activation)
        except ValueError as err:
            raise ConfigError(f"goalgan.activation: {err}") from None


AfterGoal = Literal["stay", "target"]
AntiGoalSource = Literal["region", "start"]
CandidateValue = Literal["trajectory", "state"]
RERLReward = Literal["eq2", "shifted", "dense", "sparse"]
RegionScore = Literal["max_value", "target_distance"]


@dataclasses.dataclass(frozen=True)
class RERLConfig:
    """Static readings of RERL's proposer and reward (docs/ALGORITHM.md §17); each default is
    the paper's literal reading, the other setting the one issue 13 measured against it."""

    after_goal: AfterGoal = "stay"
    """What an env does once it has reached its generated goal g: stay = keep acting on g for
    the rest of the episode (Algorithm 2 as written; Eq. 2 pays +1 per step for waiting there);
    target = act on the task's g* from then on, so the frontier moves past g. The stored
    trajectory keeps g as its goal (off-policy data: any behaviour is valid data for g), so
    this needs an off-policy learner."""
    anti_goal: AntiGoalSource = "region"
    """ḡ of an env in per_env mode: region = the visited state of average value of the region's
    memory (§3.2, one ḡ shared by every env drawn into the region); start = φ(s_0) of the
    env's own task (the paper's ḡ* of its first iteration)."""
    candidate_value: CandidateValue = "trajectory"
    """V in Eq. 9–11: trajectory = V(x_z), the stored trajectory's Eq. 12 value at t = 0 (the
    same for every state of τ_z); state = the learner's V(s_0^z, φ(s_t^z), ḡ_z) per candidate
    state, as HGG scores its candidates (through the same value_scale and L)."""
    region_score: RegionScore = "max_value"
    """The score of Eq. 5 (per_env mode): max_value = the region's largest stored value
    max_m V_m (the paper; the same for every env); target_distance = −min over the region's
    visited states of ‖φ(s) − g*_e‖, per env e (its own task), so each env's region draw favours
    the memory that came closest to its target. Both on a distance scale, divided by ι."""
    goal_distance: GoalDistance = "euclidean"
    """The distance to g* in Eq. 11 (and in region_score = target_distance): euclidean =
    ‖φ(s_t) − g*‖ (the paper); geodesic = the path length through the maze's free space, from
    the env's wall map (`envs/geodesic.py`; the straight line in envs without walls), so a
    state next to g* through a wall is not taken as the closest. It uses the map, which the
    paper's agents do not have (as the graph-based HGG variant does)."""
    reward_distance: GoalDistance = "euclidean"
    """d in Eq. 2's shaped term min(0, −d(s, g) + d(s, ḡ)) (reward eq2 or shifted; −d(s, g) of
    reward dense; success is the δ-ball either way): euclidean (the paper); geodesic = the path
    length through the maze's free space from the env's wall map (the straight line in envs
    without walls). In a maze the Euclidean term measures through the walls; the geodesic one
    along the corridors. It uses the map, which the paper's agents do not have: a diagnostic of
    the shaping, not RERL as published (on point_maze it learned slower than the Euclidean term:
    ALGORITHM §17)."""
    reward: RERLReward = "eq2"
    """eq2 = Eq. 2 as written (1 on success, else min(0, −d(s, g) + d(s, ḡ))); shifted = Eq. 2
    − 1 (0 on success, else ≤ −1), HER's offset, so a critic that starts at 0 starts above
    its targets as HER's does; dense = the paper's §2 reward before Eq. 2 (1 on success, else
    −d(s, g); ḡ unused), the shaping without Eq. 2's anti-goal clamp; sparse = HER's reward
    (0 on success, else −1; ḡ unused), so that RERL's goals can be set against HER's with the
    reward held equal."""


# --------------------------------------------------------------------------------------------
# Static configuration: shapes, counts and choices that fix the compiled program.
# --------------------------------------------------------------------------------------------


GoalMode = Literal["per_region", "per_env"]
ValueScale = Literal["per_step", "return"]
RelabelledEpisodic = Literal["mask", "recompute"]
ReplayRegions = Literal["used", "stored"]
TerminalValue = Literal["floor", "state"]


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything static about one training run. Per-env defaults: experiments/configs/."""

    env: str = "point_maze"
    """Environment name (see `envs.names()`)."""
    method: str = "rerl"
    """Method name (see `rerl_jax.methods.names()`): a preset of a goal proposer and a learner
    (rerl = rerl + ddpg, rerl_ppo = rerl + ppo, goalgan_ddpg = goalgan + ddpg, ...)."""
    proposer: str = ""
    """Proposer override: "" = the method's own; else one of `rerl_jax.methods.proposer_names()`
    (rerl, her, hgg, goalgan, sr), run with the method's learner or --learner."""
    learner: str = ""
    """Learner override: "" = the method's own; else one of `rerl_jax.train.LEARNERS` (ddpg,
    td3, ppo) that the proposer runs with (her, hgg: ddpg or td3; sr: ppo; rerl, goalgan: any)."""
    env_kwargs: tuple[str, ...] = ()
    """Environment overrides as KEY=VALUE strings, e.g. `n_dims=3` for point_nd."""
    seed: int = 0
    """Seed of the whole run (envs, networks, exploration, memories)."""
    num_envs: int = 1024
    """B: parallel envs; every iteration collects one episode of each."""
    cpu_num_envs: int = 64
    """B used instead of `num_envs` when no accelerator is found and --num-envs is not given."""
    total_env_steps: int = 5_000_000
    """Training budget in env steps: ceil(steps / (B·T)) iterations, rounded up to whole chunks."""
    iterations_per_chunk: int = 1
    """Iterations per compiled `train_chunk`; the host evaluates and logs between chunks."""
    num_regions: int = 5
    """N: region memories (paper D.3: 5). Methods without regions use one buffer."""
    region_capacity: int = 400
    """C: trajectories per region ring buffer; the paper's buffer of 1e4 trajectories is N·C."""
    top_z: int = 50
    """Z: trajectories kept by Eq. 10 before the goal is chosen by Eq. 11 (paper D.3: 50)."""
    goal_mode: GoalMode = "per_env"
    """per_env (default, measured better: docs/ALGORITHM.md §10): a goal per env against its own
    g*, the other regions' ĝ_j being the mean of the goals proposed for region j; per_region:
    one goal per memory, the envs of a region sharing its task (the paper's wording)."""
    relabel_on_goal_change: bool = True
    """per_region: relabel a region's stored trajectories to its new goal (paper §3.3)."""
    updates_per_env_step: float = 0.01
    """Gradient steps per env step collected (update-to-data ratio); K = round(UTD·B·T) ≥ 1
    gradient steps per iteration."""
    update_period: int = 0
    """Off-policy learners: env steps (per env) between two phases of gradient steps, which are
    interleaved with the rollout and sample the memories as they stand (completed episodes);
    each phase takes round(UTD·B·update_period) steps. 0 = once per episode, after its insert
    (the paper's Algorithm 2 and HER baselines' epoch cycle). Must divide T."""
    proposal_groups: int = 1
    """S: off-policy learners only. 1 = every env's episode starts together (one proposal per
    B·T env steps, Algorithm 2). S > 1: S groups of B/S envs whose episodes end T/S steps
    apart, each group proposed (and stored) when its episode ends, gradient steps every T/S
    steps; S times the proposals at the same B (`rerl_jax.stagger`). Must divide T and B."""
    batch_size: int = 256
    """Minibatch size of each gradient step (paper D.3: 256)."""
    n_step: int = 1
    """Off-policy learners: n-step TD targets from the memories (1 = off, the paper's): the
    next n rewards, cut at a terminal or the episode's end, then γ^m·Q (`memory.sample`).
    point_maze's config sets 5 for off-policy methods (docs/ALGORITHM.md §12)."""
    eval_episodes_per_goal: int = 1
    """Evaluation episodes per eval goal (the env's grid of eval goals)."""
    eval_every_chunks: int = 1
    """Evaluate after every this many chunks (and always after the last)."""
    key_resolution: float = 0.0
    """Grid cell size for Eq. 12 key matching; 0 means the env's success threshold δ."""
    monte_carlo_values: bool = False
    """Episodic values as plain Monte-Carlo returns (no bootstrap at the time-limit horizon)."""
    relabelled_episodic: RelabelledEpisodic = "mask"
    """Episodic value of a HER-relabelled sample: masked out, or recomputed for the new goal."""
    replay_regions: ReplayRegions = "used"
    """Off-policy learners: which regions a minibatch draws from. used (Algorithm 2, line 13):
    ∝ the envs each region took this iteration; stored: ∝ each region's stored transitions,
    uniform over the whole N·C buffer as HER's replay (docs/ALGORITHM.md §8)."""
    terminal_value: TerminalValue = "floor"
    """V_fail after a terminal (the ant flipped; `memory.failure_reward`): floor = the reward's
    least value under (g, ḡ) forever (HER −1, Eq. 2 −d(g, ḡ)), so a terminal never pays;
    state = the reward where the ant fell, forever (before session 19; under Eq. 2 it rewards
    flipping near g). Equal under HER's sparse reward; no terminal in the point envs."""
    terminal_penalty: float = 0.0
    """p ≥ 0 taken off every step after a terminal: V_fail = (r_fail − p)/(1 − γ), and the
    off-policy critic's lower clip moves down by p/(1 − γ) with it (docs/ALGORITHM.md §8a).
    0 = the rule of `terminal_value` alone, under which a sparse reward makes a fall cost
    nothing until goals are reached; p > 0 makes falling worse than failing upright, as
    brax's healthy reward does. Static (a sweep compiles one program per value). Sibling
    Rivalry keeps its own terminal rule."""
    restart_on_terminal: bool = False
    """Off-policy learners (ddpg, td3) on an env that terminates (the ants): an env whose step
    ends in a terminal is put back at its episode's start state and goes on under the same
    (g, ḡ), as brax's auto-reset does; every life is stored and replayed, each fall a terminal
    with V_fail, HER's future goals and n-step targets within the fall's life (`memory.sample`).
    False (the default; experiments/configs/free_ant.json sets True since session 29) = the
    episode ends at the first fall and its later steps are masked out (HER's ε = 0.3 masks
    ~72% of the free ant's env steps: docs/RESULTS.md, session 22).
    Eq. 12's values, anti-goals and every proposer still read each episode's first life
    (docs/ALGORITHM.md §8a). PPO has its own switch, ppo.restart_on_terminal."""
    value_scale: ValueScale = "per_step"
    """Scale of values where they meet distances (Eq. 5, 9–11): per_step = ×(1−γ), a per-step
    average commensurate with distances; return = raw discounted returns."""
    ddpg: DDPGConfig = dataclasses.field(default_factory=DDPGConfig)
    """Static settings of the DDPG learner (network sizes, normalisation, target clipping)."""
    td3: TD3Config = dataclasses.field(default_factory=TD3Config)
    """Static settings of the TD3 learner (`--learner td3`): DDPG's fields and the actor delay."""
    ppo: PPOConfig = dataclasses.field(default_factory=PPOConfig)
    """Static settings of the PPO learner (rerl_ppo, sr): unrolls, minibatches, epochs, nets."""
    sr: SRConfig = dataclasses.field(default_factory=SRConfig)
    """Static settings of the Sibling Rivalry baseline (reward timing)."""
    rerl: RERLConfig = dataclasses.field(default_factory=RERLConfig)
    """Static readings of RERL's proposer and reward (after the goal, anti-goal, V, reward)."""
    hgg: HGGConfig = dataclasses.field(default_factory=HGGConfig)
    """Static settings of the HGG baseline (pool, diameter, assignment accuracy)."""
    goalgan: GoalGANConfig = dataclasses.field(default_factory=GoalGANConfig)
    """Static settings of the GoalGAN baseline (goal set, GAN sizes and training, replay)."""
    hp: HParams = dataclasses.field(default_factory=HParams)
    """Traced hyperparameters (can be vmapped over in a sweep)."""

    def env_overrides(self) -> dict[str, int | float | str]:
        """`env_kwargs` parsed into constructor keyword arguments."""
        out: dict[str, int | float | str] = {}
        for item in self.env_kwargs:
            name, sep, raw = item.partition("=")
            if not sep or not name:
                raise ConfigError(f"env_kwargs item {item!r} is not KEY=VALUE")
            out[name] = _parse_scalar(raw)
        return out


def config_from_dict(values: dict, base: TrainConfig | None = None,
                     where: str = "config") -> TrainConfig:
    """`base` (default TrainConfig()) with a possibly partial, JSON-shaped dict applied; nested
    sections (`hp`, `ddpg`, `td3`, `ppo`, `sr`, `rerl`, `hgg`, `goalgan`) are merged field by
    field, lists become tuples.
    Unknown fields are a ConfigError naming them and the known ones."""
    return _replace_nested(base or TrainConfig(), values, where)


def _replace_nested(base, values: dict, where: str):
    if not isinstance(values, dict):
        raise ConfigError(f"{where} must be a JSON object of fields, got {values!r}")
    if isinstance(base, HParams):
        values = _nest_old_hparams(values)
    fields = [f.name for f in dataclasses.fields(base)]
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ConfigError(f"unknown field(s) {unknown} in {where}; known: {sorted(fields)}")
    out = {}
    for name, value in values.items():
        current = getattr(base, name)
        if dataclasses.is_dataclass(current):
            out[name] = _replace_nested(current, value, f"{where}.{name}")
        else:
            out[name] = tuple(value) if isinstance(value, list) else value
    return dataclasses.replace(base, **out)


def _nest_old_hparams(values: dict) -> dict:
    """{"beta": 2, "ppo": {...}} -> {"rerl": {"beta": 2}, "ppo": {...}}: old flat names (run
    directories and configs written before HParams had sections) moved to their sections."""
    out = {name: value for name, value in values.items() if name not in HPARAM_ALIASES}
    for name, value in values.items():
        if name in HPARAM_ALIASES:
            section, field = HPARAM_ALIASES[name].split(".")
            if not isinstance(out.get(section, {}), dict):
                return values  # a malformed section: let the caller name it
            out[section] = {**out.get(section, {}), field: value}
    return out


def _parse_scalar(raw: str) -> int | float | str:
    for cast in (int, float):
        try:
            return cast(raw)
        except ValueError:
            pass
    return raw


def validate(cfg: TrainConfig) -> None:
    """Raise ConfigError (one line: what is wrong, what is allowed) for out-of-range values."""
    positive_ints = {
        "num_envs": cfg.num_envs,
        "cpu_num_envs": cfg.cpu_num_envs,
        "total_env_steps": cfg.total_env_steps,
        "iterations_per_chunk": cfg.iterations_per_chunk,
        "num_regions": cfg.num_regions,
        "region_capacity": cfg.region_capacity,
        "top_z": cfg.top_z,
        "batch_size": cfg.batch_size,
        "n_step": cfg.n_step,
        "proposal_groups": cfg.proposal_groups,
        "eval_episodes_per_goal": cfg.eval_episodes_per_goal,
        "eval_every_chunks": cfg.eval_every_chunks,
    }
    if cfg.update_period < 0:
        raise ConfigError(f"update_period must be >= 0 (0 = once per episode), got "
                          f"{cfg.update_period}")
    for name, value in positive_ints.items():
        if value < 1:
            raise ConfigError(f"{name} must be an integer >= 1, got {value}")
    if cfg.num_envs < cfg.num_regions:
        raise ConfigError(
            f"num_envs ({cfg.num_envs}) must be >= num_regions ({cfg.num_regions}): "
            "the first iteration seeds region e mod N with env e"
        )
    if not cfg.updates_per_env_step > 0:
        raise ConfigError(f"updates_per_env_step must be > 0, got {cfg.updates_per_env_step}")
    if not 0 <= cfg.terminal_penalty < math.inf:
        raise ConfigError(f"terminal_penalty must be a finite number >= 0, got "
                          f"{cfg.terminal_penalty}")
    if cfg.key_resolution < 0:
        raise ConfigError(f"key_resolution must be >= 0 (0 = use δ), got {cfg.key_resolution}")
    # The allowed values are the fields' Literal types, so a new choice is written once.
    choices = [("goal_mode", cfg.goal_mode, GoalMode),
               ("replay_regions", cfg.replay_regions, ReplayRegions),
               ("terminal_value", cfg.terminal_value, TerminalValue),
               ("sr.reward_timing", cfg.sr.reward_timing, RewardTiming)]
    choices += [(f"rerl.{name}", getattr(cfg.rerl, name), choice_type) for name, choice_type in (
        ("after_goal", AfterGoal), ("anti_goal", AntiGoalSource),
        ("candidate_value", CandidateValue), ("region_score", RegionScore),
        ("goal_distance", GoalDistance), ("reward_distance", GoalDistance),
        ("reward", RERLReward))]
    for name, value, choice_type in choices:
        allowed = get_args(choice_type)
        if value not in allowed:
            listed = ", ".join(allowed[:-1]) + " or " + allowed[-1]
            raise ConfigError(f"{name} must be {listed}, got {value!r}")
    if cfg.rerl.region_score != "max_value" and cfg.goal_mode != "per_env":
        raise ConfigError("rerl.region_score=target_distance needs goal_mode=per_env (per_region "
                          "shares one task per region)")
    if cfg.rerl.reward_distance != "euclidean" and cfg.rerl.reward == "sparse":
        raise ConfigError("rerl.reward_distance=geodesic needs rerl.reward eq2, shifted or "
                          "dense (the sparse reward has no distance term)")
    if cfg.rerl.anti_goal == "start" and cfg.goal_mode != "per_env":
        raise ConfigError("rerl.anti_goal=start needs goal_mode=per_env (per_region relabels a "
                          "region's memory to one shared ḡ)")
    validate_hparams(cfg.hp)
    for name, allocated in (("active_regions", cfg.num_regions), ("active_top_z", cfg.top_z)):
        value = getattr(cfg.hp.rerl, name)
        if not 0 <= value <= allocated:
            raise ConfigError(f"hp.rerl.{name} must be in [0, {allocated}] (0 = all allocated), "
                              f"got {value}")


def validate_hparams(hp: HParams) -> None:
    """Range checks on concrete (host-side) hyperparameters."""
    d, p, r = hp.ddpg, hp.ppo, hp.rerl
    checks = [
        ("gamma", 0 <= hp.gamma < 1, "in [0, 1)"),
        ("episodic_weight", hp.episodic_weight >= 0, ">= 0"),
        ("ddpg.actor_lr", d.actor_lr >= 0, ">= 0"),
        ("ddpg.critic_lr", d.critic_lr >= 0, ">= 0"),
        ("ddpg.tau", 0 <= d.tau <= 1, "in [0, 1]"),
        ("ddpg.action_noise", d.action_noise >= 0, ">= 0"),
        ("ddpg.random_action_prob", 0 <= d.random_action_prob <= 1, "in [0, 1]"),
        ("ddpg.action_l2", d.action_l2 >= 0, ">= 0"),
        ("ddpg.her_prob", 0 <= d.her_prob <= 1, "in [0, 1]"),
        ("td3.policy_noise", hp.td3.policy_noise >= 0, ">= 0"),
        ("td3.noise_clip", hp.td3.noise_clip >= 0, ">= 0"),
        ("ppo.lr", p.lr >= 0, ">= 0"),
        ("ppo.clip_epsilon", p.clip_epsilon > 0, "> 0"),
        ("ppo.gae_lambda", 0 <= p.gae_lambda <= 1, "in [0, 1]"),
        ("ppo.entropy_cost", p.entropy_cost >= 0, ">= 0"),
        ("ppo.vf_coefficient", p.vf_coefficient >= 0, ">= 0"),
        ("ppo.reward_scaling", p.reward_scaling > 0, "> 0"),
        ("ppo.max_grad_norm", p.max_grad_norm > 0, "> 0 (inf = off)"),
        ("ppo.action_cost", 0 <= p.action_cost < math.inf, "a finite number >= 0"),
        ("ppo.hop_cost", 0 <= p.hop_cost < math.inf, "a finite number >= 0"),
        ("ppo.tilt_cost", 0 <= p.tilt_cost < math.inf, "a finite number >= 0"),
        ("ppo.desired_kl", 0 < p.desired_kl < math.inf, "a finite number > 0"),
        ("rerl.alpha", r.alpha >= 0, ">= 0"),
        ("rerl.beta", r.beta > 0, "> 0 (inf switches diversity off)"),
        ("rerl.lipschitz", r.lipschitz > 0, "> 0"),
        ("rerl.temperature_start", r.temperature_start > 0, "> 0"),
        ("rerl.temperature_end", 0 < r.temperature_end <= r.temperature_start,
         "in (0, rerl.temperature_start]"),
        ("rerl.target_share", 0 <= r.target_share <= 1, "in [0, 1]"),
        ("hgg.c", hp.hgg.c >= 0, ">= 0"),
        ("hgg.lipschitz", hp.hgg.lipschitz > 0, "> 0"),
        ("goalgan.r_min", 0 <= hp.goalgan.r_min <= 1, "in [0, 1]"),
        ("goalgan.r_max", hp.goalgan.r_min <= hp.goalgan.r_max <= 1, "in [goalgan.r_min, 1]"),
        ("sr.epsilon", hp.sr.epsilon >= 0, ">= 0"),
    ]
    for name, ok, allowed in checks:
        value = hp.get(name)
        if not ok or (isinstance(value, float) and math.isnan(value)):
            raise ConfigError(f"hp.{name} must be {allowed}, got {value}")
