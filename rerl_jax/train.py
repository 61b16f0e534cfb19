"""The trainer: `make_train(cfg)` -> one compiled `lax.scan` over iterations.

One iteration = one episode of each of the B env slots (DESIGN §4, Algorithm 2):

  reset (tasks g*, φ(s_0)) → proposer: temperature ι, region per env (Eq. 5), goal and
  anti-goal (Eq. 9–11), relabel → the learner's episode → metrics.

The learner's episode (`LEARNERS` name -> kind, `DRIVERS` kind -> driver; docs/ALGORITHM.md
§9, §14):

- off-policy, ddpg or td3 (`_off_policy_learner`): rollout (a nested scan over T) → bootstrap
  value at the horizon → memory insert with episodic values (Eq. 12) → normaliser update → a
  scan of K gradient steps on minibatches from the memories used this iteration. With an
  `update_period` P < T the rollout is cut into T/P periods and each but the last is followed
  by its share of the gradient steps on the memories as they stand; the last period's come
  after the insert, so P = T is exactly the loop above.
- ppo (`_ppo_learner`): the T steps as a scan over update periods of
  unroll_length·unrolls_per_update steps; after each period a PPO update (epochs × minibatches,
  a scan) on its unrolls, bootstrapped by V of the last state. The assembled episode is
  bootstrapped and inserted as for DDPG. Methods that relabel their finished episode (SR), and
  episodic value targets, take one update per episode, after the insert.

Everything above is inside `train_chunk`, which scans `iterations_per_chunk` iterations; the
host loops over chunks (evaluation, logging). The carry is `RunnerState`. Methods plug in a
goal proposer, a reward and a learner.
"""

import dataclasses
import math
import warnings
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

import envs
from rerl_jax import memory as mem
from rerl_jax import methods
from rerl_jax import stagger as staggered
from rerl_jax.agents import ddpg, ppo, td3
from rerl_jax.config import ConfigError, HParams, TrainConfig, validate
from rerl_jax.evaluate import EvalResult, make_evaluate
from rerl_jax.methods.base import EpisodeLabels, GoalState, Proposal, ProposerContext, Tasks
from rerl_jax.rollout import episode_from_steps, episode_metrics, reset_envs, set_targets, unroll
from rerl_jax.types import Unrolls


@struct.dataclass
class RunnerState:
    """The carry of the training scan."""

    learner: Any  # ddpg.DDPGState or ppo.PPOState, as the method's learner
    memory: mem.RegionMemory
    goals: Any  # the proposer's state (`Method.init_state`; RERL: GoalState)
    key: jax.Array  # PRNG key, split where used
    iteration: jax.Array  # () int32 iterations done
    proposal: Proposal  # the latest iteration's conditioning (for goal plots); zeros at init
    stagger: Any = None  # the envs between periods with proposal groups (`stagger`), else None


class Trainer(NamedTuple):
    """What `make_train` builds. `init`, `train_chunk` and `evaluate` are jitted; the `*_fn`
    fields are the same functions unjitted, for callers that vmap them (sweeps) or wrap them."""

    cfg: TrainConfig
    env: Any
    method: methods.Method
    init: Any  # (key, hp) -> RunnerState
    train_chunk: Any  # (RunnerState, hp) -> (RunnerState, metrics {name: (I,)})
    evaluate: Any  # (RunnerState, key, hp=None) -> EvalResult (hp None: cfg.hp)
    init_fn: Any
    train_chunk_fn: Any
    evaluate_fn: Any
    num_iterations: int  # iterations of the whole run
    steps_per_iteration: int  # B · T env steps
    updates_per_iteration: int  # gradient steps per iteration (DDPG: K; PPO: periods·epochs·mb)
    learner_name: str  # the learner that runs (the method's own or TrainConfig.learner)
    update_period: int  # env steps per env between two update phases (T: once per episode)
    samples_per_env_step: float  # minibatch samples replayed per env step collected
    policy: Any = None  # (RunnerState, hp, deterministic) -> batched `rollout.Policy`


class Learner(NamedTuple):
    """A learner as the trainer drives it (built by its kind's driver, `DRIVERS`).

    init(key, hp) -> state
    value(state, hp, obs (..., O), goals (..., G), anti_goals (..., G)) -> (...) V on the
        memory's return scale (the scale of Eq. 12 and of the proposer)
    policy(state, hp, deterministic) -> batched `rollout.Policy` (evaluation)
    episode(state, memory, env_state, proposal, rollout_key, update_key, hp)
        -> (state, memory, rollout.Episode, metrics {name: ()}): collect, insert, learn
    """

    init: Callable
    value: Callable
    policy: Callable
    episode: Callable
    updates_per_iteration: int
    update_period: int
    samples_per_iteration: int
    # The pieces of `episode` that staggered proposal groups (`rerl_jax.stagger`) drive one
    # period at a time; None for a learner that cannot run so (PPO):
    # collect(state, hp, env_state, goals, anti_goals, key, length, retarget, reached)
    #     -> (env_state, rollout.Steps) exploration steps of B envs;
    # observe(state, steps, done_before (B,)) -> state: the normaliser folds the steps;
    # learn(state, memory, region_ids (B,), key, hp) -> (state, metrics): one update phase.
    collect: Callable | None = None
    observe: Callable | None = None
    learn: Callable | None = None


class OffPolicyAgent(NamedTuple):
    """The pure functions of an off-policy learner module (`agents.ddpg`, `agents.td3`) and its
    TrainConfig section."""

    init: Callable  # (key, obs_size, goal_size, action_size, cfg, hp) -> state
    observe: Callable  # (state, obs (..., O), goals (..., G) | None, mask) -> state
    observe_goals: Callable  # (state, goals (..., G), mask) -> state
    act: Callable  # (state, obs, goal, anti_goal, key, hp, deterministic) -> (A,)
    value: Callable  # (state, obs, goal, anti_goal) -> ()
    update: Callable  # (state, batch, hp, key) -> (state, metrics)
    return_bounds: Callable  # (cfg, gamma) -> (low, high)
    config: str  # the TrainConfig field of its static config


OFF_POLICY_AGENTS: dict[str, OffPolicyAgent] = {
    "ddpg": OffPolicyAgent(ddpg.init, ddpg.observe, ddpg.observe_goals, ddpg.act, ddpg.value,
                           lambda state, batch, hp, key: ddpg.update(state, batch, hp),
                           ddpg.return_bounds, "ddpg"),
    "td3": OffPolicyAgent(td3.init, td3.observe, td3.observe_goals, td3.act, td3.value,
                          td3.update, td3.return_bounds, "td3"),
}
LEARNERS: dict[str, str] = {**{name: "ddpg" for name in OFF_POLICY_AGENTS}, "ppo": "ppo"}
"""Learner name -> the kind a method declares (`Method.learner`): "ddpg" = off-policy from the
memories, "ppo" = on-policy on the current episode. A method runs with any learner of its kind."""


def register_learner(name: str, agent: OffPolicyAgent, *, overwrite: bool = False) -> None:
    """Add an off-policy learner (`--learner NAME`); its static config is the TrainConfig
    section `agent.config` names."""
    if name in LEARNERS and not overwrite:
        raise ValueError(f"learner {name!r} is already registered")
    if not isinstance(agent, OffPolicyAgent):
        raise ValueError(f"learner {name!r}: {agent!r} is not a train.OffPolicyAgent")
    if not dataclasses.is_dataclass(getattr(TrainConfig(), agent.config, None)):
        raise ValueError(f"learner {name!r}: TrainConfig has no section {agent.config!r}")
    OFF_POLICY_AGENTS[name] = agent
    LEARNERS[name] = "ddpg"


METHOD_SECTIONS = {"rerl": "rerl and rerl_ppo", "hgg": "hgg",
                   "goalgan": "goalgan and goalgan_ddpg"}
"""TrainConfig sections that belong to one method family (`Method.config_section`)."""

STEP_COSTS = ("action_cost", "hop_cost", "tilt_cost")
"""hp.ppo's costs on the step reward (`ppo_step_labels`): for the PPO methods whose labels are
the step reward, not sr's episode labels or the episodic targets."""


def resolve_method(cfg: TrainConfig) -> tuple[methods.Method, str]:
    """The method a run uses and its learner's name: the preset `cfg.method`, its proposer
    replaced by `cfg.proposer` and its learner by `cfg.learner` where given. ConfigError (one
    line) for an unknown name or a proposer that cannot run with the learner."""
    try:
        preset = methods.preset(cfg.method)
        proposer = methods.proposer(cfg.proposer or preset.proposer)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    learner = cfg.learner or preset.learner
    if learner not in LEARNERS:
        raise ConfigError(f"unknown learner {learner!r}; known: {', '.join(sorted(LEARNERS))}")
    if LEARNERS[learner] not in proposer.learner_kinds:
        fits = sorted(n for n, kind in LEARNERS.items() if kind in proposer.learner_kinds)
        source = "--learner" if cfg.learner else f"method {preset.name}'s learner"
        raise ConfigError(f"proposer {proposer.name} runs with the learners {', '.join(fits)}; "
                          f"{source} is {learner!r}")
    method = proposer.with_learner(LEARNERS[learner])
    if (proposer.name, learner) != (preset.proposer, preset.learner):
        method = dataclasses.replace(method, name=f"{proposer.name}+{learner}")
    else:
        method = dataclasses.replace(method, name=preset.name, description=preset.description)
    return method, learner


class _Shared(NamedTuple):
    """Static facts both learners' builders need."""

    cfg: TrainConfig
    env: Any
    method: methods.Method
    ctx: ProposerContext
    insert: Callable  # (memory, trajectory, region_ids, hp) -> memory
    num_regions: int
    capacity: int


def make_env(cfg: TrainConfig):
    """The env of `cfg`, with its overrides (ConfigError names what is allowed)."""
    try:
        return envs.make(cfg.env, **cfg.env_overrides())
    except ValueError as err:
        raise ConfigError(str(err)) from None


def check_config(cfg: TrainConfig) -> tuple[methods.Method, str]:
    """Every check `make_train` makes before it builds anything: `validate`, the method and
    learner names, and no method section (`METHOD_SECTIONS`) set for a method that does not
    read it (a setting that would be silently ignored). Returns resolve_method's pair."""
    validate(cfg)
    method, learner_name = resolve_method(cfg)
    costs_set = {name: getattr(cfg.hp.ppo, name) for name in STEP_COSTS
                 if getattr(cfg.hp.ppo, name)}
    if costs_set and (method.finish_episode is not None or cfg.ppo.episodic_values):
        # The costs live in the step reward's labels (`ppo_step_labels`): SR labels its
        # episodes itself, and the episodic targets are the memory's values, which carry none.
        what = (f"{method.name} labels its episodes itself" if method.finish_episode is not None
                else "ppo.episodic_values' targets (the memory's values) carry no cost")
        name, value = next(iter(costs_set.items()))
        raise ConfigError(f"hp.ppo.{name} is for PPO on the step reward; {what}: leave it "
                          f"0 (got {value})")
    for section, readers in METHOD_SECTIONS.items():
        if method.config_section != section and getattr(cfg, section) != type(
                getattr(cfg, section))():
            raise ConfigError(f"the {section}.* settings are read by {readers} only; method "
                              f"{method.name} would ignore them (leave them at their defaults)")
    return method, learner_name


def make_train(cfg: TrainConfig) -> Trainer:
    """Build the compiled pieces of a run. Raises ConfigError / ValueError on bad input."""
    method, learner_name = check_config(cfg)
    if method.configure is not None:
        method = method.configure(method, cfg)
    env = make_env(cfg)
    num_envs, horizon = cfg.num_envs, env.episode_length
    goal_size, obs_size, action_size = env.goal_size, env.observation_size, env.action_size
    if method.sibling_pairs and num_envs % 2:
        raise ConfigError(f"{method.name} runs sibling pairs: num_envs must be even, got "
                          f"{num_envs}")
    num_groups = cfg.proposal_groups
    if num_groups > 1:
        _check_groups(cfg, method, LEARNERS[learner_name], horizon)
    if cfg.restart_on_terminal:
        _check_restarts(cfg, env, LEARNERS[learner_name])
    num_regions = cfg.num_regions if method.uses_regions else 1
    capacity = cfg.region_capacity if method.uses_regions else cfg.region_capacity * cfg.num_regions
    if not method.stores_episodes:
        capacity = 1  # nothing reads the memory: keep a placeholder of one slot
    steps_per_iteration = num_envs * horizon
    # Whole chunks: the budget is rounded up to a multiple of iterations_per_chunk.
    chunk = cfg.iterations_per_chunk
    num_iterations = math.ceil(math.ceil(cfg.total_env_steps / steps_per_iteration) / chunk) * chunk
    threshold = float(env.goal_threshold)
    key_resolution = cfg.key_resolution or threshold
    ctx = ProposerContext(cfg=cfg, num_regions=num_regions, threshold=threshold,
                          key_resolution=key_resolution, reward=method.reward)
    writes = num_envs // num_groups  # episodes stored at once (B, or M = B/S with groups)
    if method.uses_regions and writes > capacity:
        # plan_writes keeps a region's last C writes of an insert: the rest are lost.
        warnings.warn(
            f"{'num_envs B' if num_groups == 1 else 'a group of M = B/S'}={writes} > "
            f"region_capacity C={capacity}: an insert that draws more than C envs into one "
            f"region stores only the last C of them (metric dropped_episodes); use "
            f"region_capacity >= {writes} to keep every episode", stacklevel=2)
    evaluate_fn = make_evaluate(env, cfg.eval_episodes_per_goal, method.eval_anti_goal)

    def insert(memory, trajectory, region_ids, hp):
        if not method.stores_episodes:
            return memory
        return mem.insert(memory, trajectory, region_ids, gamma=hp.gamma, threshold=threshold,
                          key_resolution=key_resolution, monte_carlo=cfg.monte_carlo_values,
                          reward_fn=method.reward, terminal_value=cfg.terminal_value,
                          terminal_penalty=cfg.terminal_penalty)

    # With proposal groups the learner updates once a period: P = T/S (`stagger`).
    learner_cfg = (cfg if num_groups == 1 else
                   dataclasses.replace(cfg, update_period=horizon // num_groups))
    shared = _Shared(cfg=learner_cfg, env=env, method=method, ctx=ctx, insert=insert,
                     num_regions=num_regions, capacity=capacity)
    learner_ops = DRIVERS[LEARNERS[learner_name]](shared, learner_name)
    if num_groups > 1:
        stagger_init, stagger_iteration = staggered.make_staggered(
            env=env, method=method, ctx=ctx, learner=learner_ops, insert=insert,
            num_envs=num_envs, num_groups=num_groups, num_iterations=num_iterations,
            capacity=capacity, num_regions=num_regions)

    def init(key: jax.Array, hp: HParams) -> RunnerState:
        learner_key, key = jax.random.split(key)
        memory = mem.RegionMemory.create(
            num_regions=num_regions, capacity=capacity, episode_length=horizon,
            obs_size=obs_size, action_size=action_size, goal_size=goal_size,
            num_envs=num_envs if method.stores_episodes else None,
        )
        # fold_in: a proposer with its own state draws from a stream that leaves the others'
        # (and so every earlier run's) keys as they were.
        goals = (method.init_state(ctx, goal_size, jax.random.fold_in(key, 0x60A1))
                 if method.init_state is not None else GoalState.create(num_regions, goal_size))
        zeros_bg = jnp.zeros((num_envs, goal_size))
        proposal = Proposal(region_ids=jnp.zeros(num_envs, jnp.int32), goals=zeros_bg,
                            anti_goals=zeros_bg, targets=zeros_bg, temperature=jnp.zeros(()),
                            region_probs=jnp.zeros(num_regions))
        learner = learner_ops.init(learner_key, hp)
        stagger = None
        if num_groups > 1:  # every env resets now and takes its first proposal
            stagger, proposal, goals, memory = stagger_init(
                jax.random.fold_in(key, 0x57A6), learner, memory, goals, method.adjust(hp))
        return RunnerState(learner=learner, memory=memory, goals=goals, key=key,
                           iteration=jnp.zeros((), jnp.int32), proposal=proposal,
                           stagger=stagger)

    def memory_metrics(memory, goal_state, region_probs):
        """The proposer's state and each region's size, max value (Eq. 5) and probability."""
        metrics = method.state_metrics(goal_state) if method.state_metrics is not None else {}
        max_values, region_valid = mem.region_max_values(memory)
        for n in range(num_regions):
            metrics[f"region{n}/size"] = memory.valid[n].sum().astype(jnp.float32)
            metrics[f"region{n}/max_value"] = jnp.where(region_valid[n], max_values[n], jnp.nan)
            metrics[f"region{n}/prob"] = region_probs[n]
        return metrics

    def iteration(runner: RunnerState, hp: HParams):
        hp = method.adjust(hp)
        key, reset_key, propose_key, rollout_key, update_key = jax.random.split(runner.key, 5)
        env_state = reset_envs(env, reset_key, num_envs, method.sibling_pairs)
        tasks = Tasks(targets=env_state.info["target"], starts=env_state.info["start"])
        progress = runner.iteration.astype(jnp.float32) / max(1, num_iterations - 1)
        first = runner.iteration == 0

        def value_fn(obs, goals, anti_goals):
            return learner_ops.value(runner.learner, hp, obs, goals, anti_goals)

        proposal, goal_state, memory = method.propose(
            ctx, runner.memory, runner.goals, tasks, propose_key, hp, progress, first, value_fn)
        env_state = set_targets(env_state, proposal.targets)
        # Episodes beyond a region's capacity this iteration (plan_writes keeps the last C).
        write_rows = mem.plan_writes(memory.pointer, proposal.region_ids, capacity)[0]
        dropped = (write_rows >= num_regions).mean() if method.stores_episodes else 0.0
        learner, memory, episode, update_metrics = learner_ops.episode(
            runner.learner, memory, env_state, proposal, rollout_key, update_key, hp)
        if method.observe is not None:  # the proposer's hook after the episode
            goal_state = method.observe(ctx, goal_state, episode, proposal, hp)

        metrics = {
            **episode_metrics(episode),
            "temperature": proposal.temperature,
            "goal_to_target": jnp.linalg.norm(proposal.goals - proposal.targets, axis=-1).mean(),
            "dropped_episodes": jnp.asarray(dropped, jnp.float32),
            **update_metrics,
            **memory_metrics(memory, goal_state, proposal.region_probs),
        }
        runner = RunnerState(learner=learner, memory=memory, goals=goal_state, key=key,
                             iteration=runner.iteration + 1, proposal=proposal)
        return runner, metrics

    def grouped_iteration(runner: RunnerState, hp: HParams):
        """S periods; each ends one group's episode and proposes its next (`stagger`)."""
        hp = method.adjust(hp)
        key, iteration_key = jax.random.split(runner.key)
        learner, memory, goal_state, stagger, proposal, metrics = stagger_iteration(
            runner.learner, runner.memory, runner.goals, runner.stagger, runner.proposal,
            runner.iteration, iteration_key, hp)
        metrics = {**metrics, "temperature": proposal.temperature,
                   **memory_metrics(memory, goal_state, proposal.region_probs)}
        runner = RunnerState(learner=learner, memory=memory, goals=goal_state, key=key,
                             iteration=runner.iteration + 1, proposal=proposal,
                             stagger=stagger)
        return runner, metrics

    step = iteration if num_groups == 1 else grouped_iteration

    def train_chunk(runner: RunnerState, hp: HParams):
        return jax.lax.scan(lambda r, _: step(r, hp), runner, None,
                            length=cfg.iterations_per_chunk)

    def evaluate(runner: RunnerState, key: jax.Array, hp: HParams | None = None) -> EvalResult:
        """The deterministic policy on the env's eval goals; hp: the run's (traced in a sweep),
        default cfg.hp."""
        return evaluate_fn(learner_ops.policy(runner.learner, cfg.hp if hp is None else hp,
                                              True), key)

    return Trainer(cfg=cfg, env=env, method=method, init=jax.jit(init),
                   train_chunk=jax.jit(train_chunk), evaluate=jax.jit(evaluate),
                   init_fn=init, train_chunk_fn=train_chunk, evaluate_fn=evaluate,
                   num_iterations=num_iterations, steps_per_iteration=steps_per_iteration,
                   updates_per_iteration=learner_ops.updates_per_iteration,
                   learner_name=learner_name, update_period=learner_ops.update_period,
                   samples_per_env_step=learner_ops.samples_per_iteration / steps_per_iteration,
                   policy=lambda runner, hp, deterministic: learner_ops.policy(
                       runner.learner, hp, deterministic))


def _check_groups(cfg: TrainConfig, method, kind: str, horizon: int) -> None:
    """ConfigErrors for proposal_groups S > 1 (`stagger`)."""
    groups = cfg.proposal_groups
    if kind != "ddpg":
        raise ConfigError(f"proposal_groups={groups} needs an off-policy learner (ddpg, td3): "
                          "PPO updates on the whole synchronous episode")
    if not method.proposes_in_groups:
        raise ConfigError(f"method {method.name} proposes for all B envs at once: "
                          "proposal_groups must be 1")
    if horizon % groups or cfg.num_envs % groups:
        raise ConfigError(f"proposal_groups ({groups}) must divide the episode length T = "
                          f"{horizon} of {cfg.env} and num_envs ({cfg.num_envs})")
    if cfg.update_period not in (0, horizon // groups):
        raise ConfigError(f"proposal_groups={groups} updates every P = T/S = "
                          f"{horizon // groups} steps: update_period must be 0 or "
                          f"{horizon // groups}, got {cfg.update_period}")
    if method.uses_regions and cfg.num_envs // groups < cfg.num_regions:
        raise ConfigError(f"a proposal group of num_envs/proposal_groups = "
                          f"{cfg.num_envs // groups} envs must be >= num_regions "
                          f"({cfg.num_regions}): the seeding proposal sends env e to region "
                          "e mod N")


def _check_restarts(cfg: TrainConfig, env, kind: str) -> None:
    """ConfigErrors for TrainConfig.restart_on_terminal (the off-policy learners' restarts)."""
    if kind != "ddpg":
        raise ConfigError("restart_on_terminal is the off-policy learners' switch (ddpg, td3); "
                          "PPO's is ppo.restart_on_terminal")
    if not env.terminate_when_unhealthy:
        raise ConfigError(f"restart_on_terminal needs an env that terminates; {cfg.env} never "
                          "does (as configured)")
    if cfg.proposal_groups > 1:
        raise ConfigError("restart_on_terminal needs proposal_groups = 1: a group's envs "
                          "restart from states the staggered loop does not keep")


def _flat(x):
    return x.reshape(-1, x.shape[-1])


def _goals_trained_on(method, goals, anti_goals):
    """What a `goal_stats_from='trained'` normaliser folds: goals (K, G), and anti-goals (K, G)
    where the method has them (a method without, her: ḡ = 0, would pull the statistics to 0)."""
    if method.eval_anti_goal == "zero":
        return goals
    return jnp.concatenate([goals, anti_goals])


def _flat_or_none(mask):
    return None if mask is None else mask.reshape(-1)


def _live(done, masked: bool):
    """The normaliser's mask of states not yet done (done's shape), or None where envs never
    end."""
    return (done == 0) if masked else None


# ----------------------------------------------------------------------------- off-policy


def _off_policy_learner(shared: _Shared, agent: OffPolicyAgent) -> Learner:
    """DDPG or TD3 + HER from the memories: K = round(UTD·B·P) gradient steps after each of the
    T/P update periods (P = cfg.update_period, 0 = T)."""
    cfg, env, method = shared.cfg, shared.env, shared.method
    obs_size, goal_size, horizon = env.observation_size, env.goal_size, env.episode_length
    period = cfg.update_period or horizon
    if horizon % period:
        raise ConfigError(f"update_period ({period}) must divide the episode length T = "
                          f"{horizon} of {cfg.env} (0 = once per episode)")
    num_periods = horizon // period
    updates_per_period = max(1, round(cfg.updates_per_env_step * cfg.num_envs * period))
    # The critic's target clip follows the method's reward range (HER: [−1/(1−γ), 0]).
    reward_min, reward_max = method.reward_range
    if reward_min is not None:  # V_fail goes terminal_penalty per step below the floor
        reward_min -= cfg.terminal_penalty
    agent_cfg = dataclasses.replace(getattr(cfg, agent.config), reward_min=reward_min,
                                    reward_max=reward_max)
    trained_goal_stats = agent_cfg.goal_stats_from == "trained"
    if agent_cfg.relative_goals:
        probe = jax.jit(env.reset)(jax.random.PRNGKey(0))
        if not jnp.allclose(env.achieved_goal(probe), probe.obs[:goal_size]):
            raise ConfigError(f"relative_goals needs φ(s) = obs[:{goal_size}], which {cfg.env} "
                              "does not have")

    def init(key, hp):
        return agent.init(key, obs_size, goal_size, env.action_size, agent_cfg, hp)

    def value(learner, hp, obs, goals, anti_goals):
        """V(s, g, ḡ), clipped to the critic's return range like its targets."""
        values = jax.vmap(agent.value, in_axes=(None, 0, 0, 0))(
            learner, _flat(obs), _flat(goals), _flat(anti_goals))
        low, high = agent.return_bounds(agent_cfg, hp.gamma)
        return jnp.clip(values, low, high).reshape(obs.shape[:-1])

    def policy(learner, hp, deterministic):
        def batched(obs, goals, anti_goals, key):
            keys = jax.random.split(key, obs.shape[0])
            act = jax.vmap(agent.act, in_axes=(None, 0, 0, 0, 0, None, None))
            return act(learner, obs, goals, anti_goals, keys, hp, deterministic)
        return batched

    # Envs that terminate: the normaliser folds only the states before the terminal (a flipped
    # ant's hundreds of frozen steps would dominate statistics the learner never trains on).
    # With restarts every state is one the policy acted in; only a fall's φ is left out.
    masked = env.terminate_when_unhealthy
    restarts = cfg.restart_on_terminal

    def observe(learner, obs, obs_done, achieved, achieved_done):
        """Fold obs (..., O) and achieved goals (..., G), each with its states' done (...)."""
        learner = agent.observe(learner, _flat(obs), None, _flat_or_none(_live(obs_done, masked)))
        if trained_goal_stats:  # goal statistics come from the minibatches instead
            return learner
        return agent.observe_goals(learner, _flat(achieved),
                                   _flat_or_none(_live(achieved_done, masked)))

    def fold_steps(learner, steps, done_before):
        """Fold the time-major `steps` (L, B); done_before (B,) is the latched done of the
        state before their first step."""
        if restarts:
            return observe(learner, steps.obs, jnp.zeros_like(steps.done), steps.achieved,
                           steps.restarted)
        obs_done = jnp.concatenate([done_before[None], steps.done[:-1]])
        return observe(learner, steps.obs, obs_done, steps.achieved, steps.done)

    def gradient_steps(learner, memory, region_ids, key, hp):
        """`updates_per_period` steps on minibatches from the regions used this iteration, in
        proportion to their use (or ∝ their stored transitions: `replay_regions`); none (the
        learner unchanged) while the memory is empty."""
        region_weights = mem.replay_weights(memory, region_ids, cfg.replay_regions)
        index = mem.replay_index(memory)  # once for the phase's minibatches

        def gradient_step(learner, step_key):
            batch = mem.sample(memory, step_key, cfg.batch_size, region_weights, hp.ddpg.her_prob,
                               gamma=hp.gamma, threshold=shared.ctx.threshold,
                               reward_fn=method.reward, relabelled_value=cfg.relabelled_episodic,
                               n_step=cfg.n_step, terminal_value=cfg.terminal_value,
                               terminal_penalty=cfg.terminal_penalty, index=index)
            if trained_goal_stats:  # the goals as the networks see them (maybe relative)
                goal, anti = ddpg.relative_goals(agent_cfg, batch.obs, batch.goal,
                                                 batch.anti_goal)
                learner = agent.observe_goals(learner, _goals_trained_on(method, goal, anti))
            # fold_in leaves step_key's own stream (the sample) as it was before TD3 existed.
            return agent.update(learner, batch, hp, jax.random.fold_in(step_key, 1))

        def run(learner):
            learner, metrics = jax.lax.scan(
                gradient_step, learner, jax.random.split(key, updates_per_period))
            return learner, {name: v.mean() for name, v in metrics.items()}

        # The metrics' structure without running the steps, for the empty-memory branch.
        shapes = jax.eval_shape(run, learner)[1]
        skip = lambda learner: (learner, jax.tree.map(  # noqa: E731
            lambda s: jnp.full(s.shape, jnp.nan, s.dtype), shapes))
        return jax.lax.cond(jnp.any(memory.valid), run, skip, learner)

    def finish(learner, memory, env_state, final_state, steps, proposal, update_key, hp):
        """The whole episode: bootstrap, insert, the last period's gradient steps."""
        ep = episode_from_steps(env, env_state, final_state, steps, proposal.goals,
                                proposal.anti_goals)
        traj = ep.trajectory
        traj = traj._replace(bootstrap_value=value(learner, hp, traj.obs[:, -1], traj.goal,
                                                   traj.anti_goal))
        memory = shared.insert(memory, traj, proposal.region_ids, hp)
        if num_periods == 1 and not restarts:  # the whole episode, as before periods existed
            learner = observe(learner, traj.obs, traj.done, traj.achieved, traj.done)
        elif num_periods == 1:  # s_0 .. s_T (all acted in or live), φ(s_0) .. φ(s_T) but falls'
            learner = observe(learner, traj.obs, jnp.zeros_like(traj.done), traj.achieved,
                              jnp.pad(traj.restarted, ((0, 0), (1, 0))))
        else:  # the last period's states s_t and φ(s_{t+1})
            learner = fold_steps(learner, jax.tree.map(lambda x: x[-period:], steps),
                                 steps.done[-period - 1])
        learner, metrics = gradient_steps(learner, memory, proposal.region_ids, update_key, hp)
        if restarts:  # falls per env in the episode (each one a restart)
            metrics = {**metrics, "restarts": traj.restarted.sum(axis=1).mean()}
        return learner, memory, ep, metrics

    def collect(learner):
        """The exploration policy of `learner` as `unroll` takes it (no extras)."""
        return lambda hp: lambda *args: (policy(learner, hp, False)(*args), ())

    def episode(learner, memory, env_state, proposal, rollout_key, update_key, hp):
        goals, anti_goals = proposal.goals, proposal.anti_goals
        # rerl.after_goal = target: once g is reached, act on g* (the stored goal stays g).
        retarget = proposal.targets if cfg.rerl.after_goal == "target" else None
        no_reach = jnp.zeros(goals.shape[0], bool)

        # restart_on_terminal: a fallen env goes on from its reset state (the episode's start).
        restart = env_state if restarts else None

        def reached_after(steps):
            return no_reach if retarget is None else steps.reached[-1]

        if num_periods == 1:
            final_state, steps = unroll(env, env_state, goals, anti_goals, collect(learner)(hp),
                                        rollout_key, horizon, retarget, restart=restart)
            return finish(learner, memory, env_state, final_state, steps, proposal, update_key,
                          hp)

        def period_step(carry, keys):
            learner, state_before, reached, latched = carry
            collect_key, learn_key = keys
            # `latched` carries the first life's done across periods (a restarted state's is 0).
            state, steps = unroll(env, state_before, goals, anti_goals, collect(learner)(hp),
                                  collect_key, period, retarget, reached, restart=restart,
                                  latched=latched)
            learner = fold_steps(learner, steps, latched)
            learner, metrics = gradient_steps(learner, memory, proposal.region_ids, learn_key, hp)
            return (learner, state, reached_after(steps), steps.done[-1]), (steps, metrics)

        rollout_keys = jax.random.split(rollout_key, num_periods)
        update_keys = jax.random.split(update_key, num_periods)
        (learner, state, reached, latched), (steps, metrics) = jax.lax.scan(
            period_step, (learner, env_state, no_reach, env_state.done),
            (rollout_keys[:-1], update_keys[:-1]))
        final_state, last = unroll(env, state, goals, anti_goals, collect(learner)(hp),
                                   rollout_keys[-1], period, retarget, reached, restart=restart,
                                   latched=latched)
        steps = jax.tree.map(lambda x, y: jnp.concatenate(
            [x.reshape((-1,) + x.shape[2:]), y]), steps, last)
        learner, memory, ep, last_metrics = finish(learner, memory, env_state, final_state,
                                                   steps, proposal, update_keys[-1], hp)
        # Mean over the periods that ran (NaN where the memory was still empty).
        metrics = {name: jnp.nanmean(jnp.append(v, last_metrics[name]))
                   for name, v in metrics.items()}
        return learner, memory, ep, {**last_metrics, **metrics}

    def collect_steps(learner, hp, env_state, goals, anti_goals, key, length, retarget,
                      reached):
        return unroll(env, env_state, goals, anti_goals, collect(learner)(hp), key, length,
                      retarget, reached)

    return Learner(init=init, value=value, policy=policy, episode=episode,
                   updates_per_iteration=num_periods * updates_per_period,
                   update_period=period,
                   samples_per_iteration=num_periods * updates_per_period * cfg.batch_size,
                   collect=collect_steps, observe=fold_steps, learn=gradient_steps)


# ----------------------------------------------------------------------------- PPO


def ppo_step_labels(achieved, actions, live, terminal, goals, anti_goals, hp: HParams,
                    reward_fn, threshold, terminal_value: str = "floor",
                    terminal_penalty: float = 0.0, motion=None) -> EpisodeLabels:
    """PPO's labels from the step reward (every PPO method but sr's episode labels).

    r_t = reward_fn(φ(s_{t+1}), g, ḡ, δ) − c·‖a_t‖² − c_z·m_z(s_{t+1}) − c_ω·m_ω(s_{t+1})
    (c, c_z, c_ω = `hp.ppo.action_cost`, `hop_cost`, `tilt_cost`; m = `env.body_motion`, the
    torso's v_z² and ω_x² + ω_y²); a step ending in a terminal adds γ·(V_fail − c·A/(1 − γ)),
    the memory's pessimistic V_fail (`memory.failure_values`) less the control cost's most per
    step after it, so no fall saves the control cost, and pays no body-motion cost (its s_{t+1}
    is the fall, or under restarts the restart state). achieved (B, L+1, G), actions (B, L, A)
    in [−1, 1], live, terminal (B, L) bool, goals, anti_goals (B, G), motion (B, L, 2) or None
    (zeros); only `live` steps enter the batch (mask)."""
    cost = hp.ppo.action_cost
    reward_steps = jax.vmap(mem.trajectory_rewards, in_axes=(0, 0, 0, None, None))
    rewards = reward_steps(achieved, goals, anti_goals, threshold, reward_fn)
    rewards = rewards - cost * jnp.sum(jnp.square(actions), axis=-1)
    if motion is not None:
        body = hp.ppo.hop_cost * motion[..., 0] + hp.ppo.tilt_cost * motion[..., 1]
        rewards = rewards - jnp.where(terminal, 0.0, body)
    # The cost's most per step, c·A, is one more per-step penalty past the terminal.
    fail = jax.vmap(mem.failure_values, in_axes=(0, 0, 0, None, None, None, None))(
        achieved, goals, anti_goals, hp.gamma, reward_fn, terminal_value,
        terminal_penalty + cost * actions.shape[-1])
    rewards = jnp.where(terminal, rewards + hp.gamma * fail, rewards)
    return EpisodeLabels(anti_goals=anti_goals, rewards=rewards,
                         discounts=1.0 - terminal.astype(rewards.dtype),
                         mask=live.astype(rewards.dtype), gamma=hp.gamma, metrics={})


def _ppo_checks(cfg: TrainConfig, method, horizon: int, once_per_episode: bool) -> int:
    """ConfigErrors for PPO's unroll arithmetic; returns the update period P (env steps)."""
    unroll_length, period = cfg.ppo.unroll_length, cfg.ppo.update_period(horizon)
    where = f"the episode length T = {horizon} of {cfg.env}"
    if horizon % unroll_length:
        raise ConfigError(f"ppo.unroll_length ({unroll_length}) must divide {where}")
    if horizon % period:
        raise ConfigError(f"the PPO update period unroll_length·unrolls_per_update ({period}) "
                          f"must divide {where} (unrolls_per_update 0 = one update per episode)")
    if method.finish_episode is not None:
        # SR's rewards need the sibling's final state: one update per episode, whatever
        # unrolls_per_update says (so one per-env config serves rerl_ppo and sr alike).
        period = horizon
    elif once_per_episode and period != horizon:
        raise ConfigError(f"ppo.episodic_values updates once per episode: ppo.unrolls_per_update "
                          f"must be 0 or {horizon // unroll_length}, got "
                          f"{cfg.ppo.unrolls_per_update}")
    if method.finish_episode is not None and cfg.sr.episode_gae:
        unroll_length = horizon  # SR: GAE over the whole episode (SRConfig.episode_gae)
    unrolls = cfg.num_envs * period // unroll_length
    if unrolls % cfg.ppo.num_minibatches:
        raise ConfigError(f"B·unrolls per update ({unrolls}) must be a multiple of "
                          f"ppo.num_minibatches ({cfg.ppo.num_minibatches})")
    return period


def _unrolls(obs, goals, anti_goals, raw_actions, log_probs, rewards, discounts, mask,
             episodic_values, episodic_mask, unroll_length: int) -> Unrolls:
    """Cut B envs' L steps into B·L/U unrolls of U steps (env-major): obs (B, L+1, O), goals and
    anti_goals (B, G), the rest (B, L, ...). Unroll k of env b keeps s_{kU} .. s_{(k+1)U}."""
    num_envs, length = rewards.shape
    n = length // unroll_length
    cut = lambda x: x.reshape((num_envs * n, unroll_length) + x.shape[2:])  # noqa: E731
    heads = obs[:, :length].reshape((num_envs, n, unroll_length) + obs.shape[2:])
    tails = obs[:, unroll_length::unroll_length][:, :, None]  # (B, n, 1, O)
    seq_obs = jnp.concatenate([heads, tails], axis=2).reshape(
        (num_envs * n, unroll_length + 1) + obs.shape[2:])
    return Unrolls(
        obs=seq_obs, goal=jnp.repeat(goals, n, axis=0), anti_goal=jnp.repeat(anti_goals, n, axis=0),
        raw_action=cut(raw_actions), log_prob=cut(log_probs), reward=cut(rewards),
        discount=cut(discounts), mask=cut(mask), episodic_value=cut(episodic_values),
        episodic_mask=cut(episodic_mask))


def _ppo_learner(shared: _Shared, name: str = "ppo") -> Learner:
    """PPO on unrolls of the current episode (docs/ALGORITHM.md §14)."""
    del name  # the one on-policy learner
    cfg, env, method, ctx = shared.cfg, shared.env, shared.method, shared.ctx
    if cfg.update_period:
        raise ConfigError("update_period is for off-policy learners; PPO updates every "
                          "ppo.unroll_length·ppo.unrolls_per_update steps")
    if cfg.n_step != 1:
        raise ConfigError("n_step is for off-policy learners; PPO's returns are GAE's "
                          "(hp.ppo.gae_lambda)")
    if cfg.replay_regions != "used":
        raise ConfigError("replay_regions is for off-policy learners; PPO learns from the "
                          "current episode, not from the memories")
    if cfg.rerl.after_goal != "stay":
        raise ConfigError("rerl.after_goal=target needs an off-policy learner (the stored "
                          "episode keeps g, which PPO's on-policy batch cannot)")
    horizon, num_envs = env.episode_length, cfg.num_envs
    obs_size, goal_size = env.observation_size, env.goal_size
    once_per_episode = method.finish_episode is not None or cfg.ppo.episodic_values
    period = _ppo_checks(cfg, method, horizon, once_per_episode)
    num_periods = horizon // period
    ppo_cfg = dataclasses.replace(
        cfg.ppo, policy_anti_goal=cfg.ppo.policy_anti_goal and method.policy_anti_goal)
    num_updates = num_periods * ppo_cfg.num_updates_per_batch * ppo_cfg.num_minibatches

    def init(key, hp):
        return ppo.init(key, obs_size, goal_size, env.action_size, ppo_cfg, hp)

    def value(learner, hp, obs, goals, anti_goals):
        """V(s, g, ḡ) on the memory's scale (the network's is × reward scaling)."""
        values = jax.vmap(ppo.value, in_axes=(None, 0, 0, 0))(
            learner, _flat(obs), _flat(goals), _flat(anti_goals))
        return (values / hp.ppo.reward_scaling).reshape(obs.shape[:-1])

    def acting(learner, hp, deterministic):
        def batched(obs, goals, anti_goals, key):
            keys = jax.random.split(key, obs.shape[0])
            out = jax.vmap(ppo.act, in_axes=(None, 0, 0, 0, 0, None, None))(
                learner, obs, goals, anti_goals, keys, hp, deterministic)
            return out.action, (out.raw_action, out.log_prob)
        return batched

    def policy(learner, hp, deterministic):
        return lambda *args: acting(learner, hp, deterministic)(*args)[0]

    # Steps per unroll the update sees; SR's whole-episode GAE takes one unroll of T per env.
    gae_length = (horizon if method.finish_episode is not None and cfg.sr.episode_gae
                  else ppo_cfg.unroll_length)

    # Envs that terminate: as the off-policy learners, the normaliser folds only the states
    # before the terminal. Before session 22 it folded every step, and on the free ant 84–90% of
    # the steps PPO collected were a flipped ant's after its terminal (CPU, B = 64).
    masked = env.terminate_when_unhealthy
    # An env that hits a terminal goes back to its start and goes on (brax's auto-reset), where
    # PPO updates in periods on an env that terminates (docs/ALGORITHM.md §14). Once-per-episode
    # labels (SR, episodic values) read one life per env: the episode the memory stores.
    restarts = masked and ppo_cfg.restart_on_terminal and not once_per_episode
    trained_goal_stats = ppo_cfg.goal_stats_from == "trained"

    def learn(learner, steps, final_obs, obs_live, achieved_live, goals, labels: EpisodeLabels,
              episodic, hp, key):
        """Normaliser update, then one PPO update on B envs' L steps (time-major `steps`).
        obs_live (B, L+1), achieved_live (B, L): the states the normaliser folds (None: all)."""
        obs = jnp.concatenate([steps.obs, final_obs[None]], axis=0).swapaxes(0, 1)

        def fold(learner):
            obs_flat, obs_mask = obs.reshape(-1, obs.shape[-1]), _flat_or_none(obs_live)
            if trained_goal_stats:  # the goals the update trains on (§14)
                return ppo.observe(learner, obs_flat,
                                   _goals_trained_on(method, goals, labels.anti_goals), obs_mask)
            return ppo.observe(learner, obs_flat,
                               steps.achieved.swapaxes(0, 1).reshape(-1, goal_size),
                               obs_mask, _flat_or_none(achieved_live))

        raw_actions, log_probs = (x.swapaxes(0, 1) for x in steps.extras)
        batch = _unrolls(obs, goals, labels.anti_goals, raw_actions, log_probs, labels.rewards,
                         labels.discounts, labels.mask, *episodic, gae_length)
        if ppo_cfg.normaliser_update == "before":  # brax's order
            return ppo.update(fold(learner), batch, hp.replace(gamma=labels.gamma), key)
        learner, metrics = ppo.update(learner, batch, hp.replace(gamma=labels.gamma), key)
        return fold(learner), metrics

    body_motion = jax.vmap(jax.vmap(env.body_motion))  # (B, L, O) -> (B, L, 2)

    def default_labels(achieved, actions, live, terminal, goals, anti_goals, hp, motion):
        """motion (B, L, 2): body_motion of each step's s_{t+1}, for the body-motion costs."""
        return ppo_step_labels(achieved, actions, live, terminal, goals, anti_goals, hp,
                               method.reward, ctx.threshold, cfg.terminal_value,
                               cfg.terminal_penalty, motion)

    def episode_in_periods(learner, env_state, proposal, rollout_key, update_key, hp):
        """Collect-and-update every `period` steps; returns the whole episode's steps."""
        goals, anti_goals = proposal.goals, proposal.anti_goals
        no_episodic = (jnp.zeros((num_envs, period)),) * 2
        restart = env_state if restarts else None

        def period_step(carry, keys):
            learner, state, latched = carry
            collect_key, learn_key = keys
            state0 = state
            state, steps = unroll(env, state, goals, anti_goals, acting(learner, hp, False),
                                  collect_key, period, restart=restart, latched=latched)
            achieved = jnp.concatenate(
                [jax.vmap(env.achieved_goal)(state0)[None], steps.achieved]).swapaxes(0, 1)
            if restarts:  # every step is taken in a live state; each restart is a terminal
                terminal = steps.restarted.swapaxes(0, 1)
                live, obs_live, achieved_live = jnp.ones_like(terminal), None, ~terminal
                extra = {"restarts": terminal.sum(axis=1).mean()}
            else:
                done = jnp.concatenate([latched[None], steps.done]).swapaxes(0, 1)
                live, terminal = mem.live_steps(done)
                obs_live, achieved_live = _live(done, masked), _live(done[:, 1:], masked)
                extra = {}
            next_obs = jnp.concatenate([steps.obs[1:], state.obs[None]]).swapaxes(0, 1)
            motion = body_motion(next_obs)  # (B, P, 2)
            labels = default_labels(achieved, steps.actions.swapaxes(0, 1), live, terminal, goals,
                                    anti_goals, hp, motion)
            extra["live_fraction"] = live.mean()  # the share of the period's steps PPO learns on
            # ‖a_t‖² over the batch's steps: how much torque the gait uses (hp.ppo.action_cost)
            action_sq = jnp.sum(jnp.square(steps.actions), axis=-1).swapaxes(0, 1)  # (B, P)
            extra["action_sq"] = jnp.sum(action_sq * live) / jnp.maximum(live.sum(), 1)
            # The torso's v_z² and ω_x² + ω_y² in the states the steps reach, terminals' aside:
            # how much the gait hops and tips (hp.ppo.hop_cost, tilt_cost).
            walked = live & ~terminal
            means = jnp.sum(motion * walked[..., None], axis=(0, 1)) / jnp.maximum(walked.sum(), 1)
            extra["hop_sq"], extra["tilt_sq"] = means[0], means[1]
            learner, metrics = learn(learner, steps, state.obs, obs_live, achieved_live, goals,
                                     labels, no_episodic, hp, learn_key)
            return (learner, state, steps.done[-1]), (steps, {**metrics, **extra})

        keys = (jax.random.split(rollout_key, num_periods), jax.random.split(update_key,
                                                                             num_periods))
        (learner, final_state, _), (steps, metrics) = jax.lax.scan(
            period_step, (learner, env_state, env_state.done), keys)
        steps = jax.tree.map(lambda x: x.reshape((horizon,) + x.shape[2:]), steps)
        # Restarts per env summed over the episode's periods; the update metrics their mean.
        return learner, final_state, steps, {
            k: v.sum() if k == "restarts" else v.mean() for k, v in metrics.items()}

    def episode(learner, memory, env_state, proposal, rollout_key, update_key, hp):
        goals, anti_goals = proposal.goals, proposal.anti_goals
        if not once_per_episode:
            learner, final_state, steps, metrics = episode_in_periods(
                learner, env_state, proposal, rollout_key, update_key, hp)
        else:
            final_state, steps = unroll(env, env_state, goals, anti_goals,
                                        acting(learner, hp, False), rollout_key, horizon)
        ep = episode_from_steps(env, env_state, final_state, steps, goals, anti_goals)
        traj = ep.trajectory
        if once_per_episode:
            labels = (method.finish_episode(ctx, traj, hp) if method.finish_episode
                      else default_labels(traj.achieved, traj.actions,
                                          *mem.live_steps(traj.done), goals, anti_goals, hp,
                                          body_motion(traj.obs[:, 1:])))
            traj = traj._replace(anti_goal=labels.anti_goals)
        traj = traj._replace(bootstrap_value=value(learner, hp, traj.obs[:, -1], traj.goal,
                                                   traj.anti_goal))
        # Where the insert writes each trajectory: its steps' Eq. 12 values are read back there.
        row, slot, _ = mem.plan_writes(memory.pointer, proposal.region_ids, shared.capacity)
        memory = shared.insert(memory, traj, proposal.region_ids, hp)
        if once_per_episode:
            if ppo_cfg.episodic_values and method.stores_episodes:
                written = row < shared.num_regions
                values = memory.values.at[row, slot].get(mode="clip")  # (B, T)
                episodic = (jnp.where(written[:, None], values, 0.0),
                            jnp.broadcast_to(written[:, None], values.shape).astype(jnp.float32))
            else:
                episodic = (jnp.zeros((num_envs, horizon)),) * 2
            learner, metrics = learn(learner, steps, final_state.obs, _live(traj.done, masked),
                                     _live(traj.done[:, 1:], masked), goals, labels, episodic,
                                     hp, update_key)
            metrics = {**metrics, **labels.metrics}
        return learner, memory, ep, metrics

    return Learner(init=init, value=value, policy=policy, episode=episode,
                   updates_per_iteration=num_updates, update_period=period,
                   samples_per_iteration=(num_periods * ppo_cfg.num_updates_per_batch
                                          * num_envs * period))


DRIVERS: dict[str, Callable[[_Shared, str], Learner]] = {
    "ddpg": lambda shared, name: _off_policy_learner(shared, OFF_POLICY_AGENTS[name]),
    "ppo": _ppo_learner,
}
"""Learner kind -> the driver that builds the trainer's `Learner` for a learner of that kind
(off-policy: any `OFF_POLICY_AGENTS` entry; on-policy: PPO)."""
